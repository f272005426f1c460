#!/usr/bin/env bash
# One GPU call of the grip-physics measurement: simulator alone (scripted), full env and the replay of
# the env's physics at N worlds for this code and, if BASE_SRC names an older checkout's src/ folder,
# for that code too (same call: the before/after of the object gap, contact weights and spawn
# clearance), then the full-closure stability check (non-finite worlds, overflows, contacts per world)
# at N worlds per object set. Results in $OUT (or ./gpu_out): tp.jsonl, tp_base.jsonl, grip.jsonl,
# train.jsonl, meta.txt (card, driver, commit) and log.txt (every step's output): six files, as the
# device tool returns at most eight.
#   [BASE_SRC=.base/src] [TRAIN=1] bash benchmarks/gpu_grip_physics.sh [N] [DECISIONS]
# With TRAIN=1 it also runs train_throughput.py at N (baseline, then --tf32 --fused-adam): train.jsonl.
set -uo pipefail
n=${1:-8192}
decisions=${2:-120}
out=${OUT:-gpu_out}
mkdir -p "$out"
out=$(cd "$out" && pwd)
if [ -n "${BASE_SRC:-}" ]; then  # absolute before the cd below, and a real src/ folder
  [ -d "$BASE_SRC/forcegrip_rl" ] || { echo "$(basename "$0"): BASE_SRC=$BASE_SRC has no forcegrip_rl/ (give a checkout's src/)" >&2; exit 2; }
  BASE_SRC=$(cd "$BASE_SRC" && pwd)
fi
cd "$(dirname "$0")"
{ nvidia-smi --query-gpu=name,driver_version --format=csv,noheader; git -C .. rev-parse --short HEAD 2>/dev/null; } \
  | tee "$out/meta.txt"
quiet() { grep -v '^Module ' | tee -a "$out/log.txt"; }
timeout 200 python throughput.py --mode all --worlds "$n" --decisions "$decisions" --out "$out/tp.jsonl" 2>&1 | quiet
if [ -n "${BASE_SRC:-}" ]; then
  PYTHONPATH="$BASE_SRC:${PYTHONPATH:-}" timeout 200 python throughput.py --mode all --worlds "$n" --decisions "$decisions" \
    --out "$out/tp_base.jsonl" 2>&1 | quiet
fi
timeout 120 python grip_range.py --device cuda --worlds "$n" --tests ceiling --objects training can --out "$out/grip.jsonl" 2>&1 \
  | quiet
# the training loop (issue: training throughput): baseline, then TF32 + fused Adam, same call
if [ -n "${TRAIN:-}" ]; then
  timeout 240 python train_throughput.py --worlds "$n" --epochs 2 --out "$out/train.jsonl" 2>&1 | quiet
  timeout 150 python train_throughput.py --worlds "$n" --epochs 2 --tf32 --fused-adam --out "$out/train.jsonl" 2>&1 \
    | quiet
fi
