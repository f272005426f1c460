#!/usr/bin/env bash
# One GPU call's worth of issue-4 work: C1 training slice (checkpointing), then Table-2 metrics and
# the can squeeze on the latest checkpoint. Results land in $OUT (or ./gpu_out): log.csv, eval/.
#   bash benchmarks/gpu_c1.sh [TRAIN_SECONDS] [RUN_DIR]
# Re-running with the same RUN_DIR resumes the run (exactly, from its last periodic checkpoint).
set -uo pipefail
secs=${1:-300}
run=${2:-/tmp/runs/c1gpu}
out=${OUT:-gpu_out}
mkdir -p "$out/eval"
root=$(dirname "$run"); name=$(basename "$run")
if ls "$run"/checkpoints/epoch_*.pt >/dev/null 2>&1; then
  timeout "$secs" python -m forcegrip_rl.recipes.ppo --resume "$run" --wandb disabled --set run.progress=false >"$out/train.txt" 2>&1
else
  timeout "$secs" python -m forcegrip_rl.recipes.ppo recipes/c1.toml --set "run.root='$root'" --set "run.name='$name'" \
    --set "env.schedule=[30,15]" --set run.epochs=300 --set run.checkpoint_every=10 --wandb disabled \
    --set run.progress=false >"$out/train.txt" 2>&1
fi
cp "$run/log.csv" "$out/log.csv"
python -m forcegrip_rl.recipes.evaluate --checkpoint "$run" --episodes 4096 --out "$out/eval" 2>&1 | grep -v '^Module' | tail -4
python -m forcegrip_rl.recipes.evaluate --checkpoint "$run" --can-squeeze --levels 11 --episodes 64 --out "$out/eval" 2>&1 | grep -v '^Module' | tail -4
ls "$out" "$out/eval"
