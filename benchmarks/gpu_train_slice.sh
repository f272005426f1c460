#!/usr/bin/env bash
# One GPU call's worth of training: a slice of a recipe's run (RECIPE, default recipes/c1.toml: the paper's
# schedule, P1 1200, P2 400, to 2400 epochs; recipes/c2..c6, pr_off, el_off give Table 2's other runs;
# --max-minutes stops it cleanly with a checkpoint), then Table-2 metrics and
# the can squeeze on the latest checkpoint. Results land in $OUT (or ./gpu_out): log.csv, train.txt,
# eval/, and the latest checkpoint in 15 MB pieces (epoch_XXXXXX.pt.part.NN) so that it comes back
# through the device tool's 16 MiB-per-file limit.
# At most 8 files come back from a call: pieces, log.csv, train.txt, p1_gate.json and the four eval files.
#   [RECIPE=recipes/c4.toml] bash benchmarks/gpu_train_slice.sh [TRAIN_SECONDS] [RUN_DIR]
# Re-running with the same RUN_DIR resumes the run (exactly, from its last periodic checkpoint).
# A later session continues from the pieces: copy them (and log.csv) into an ignored folder, e.g.
# .device/c1ckpt/. New runs write slim checkpoints (run.checkpoint_optimizer=false, about 6 MB), small
# enough to ride with bundle half 2 (~47 MiB; 64 MiB per call): carry both, `cp -r .device/c1ckpt
# /tmp/c1ckpt`, then set CKPT_IN=/tmp/c1ckpt; the pieces are joined into RUN_DIR/checkpoints first.
# EXTRA (more --set overrides), EVAL_EPISODES (default 4096) and SQUEEZE_EPISODES (per level, default
# 64) serve small CPU trials of this script; EVAL=0 skips the evaluation (~100 s on an H200: a slice that
# another slice on the same machine continues); KEEP_CACHE=1 returns the Warp kernel cache (see the end),
# CACHE_IN=FILE unpacks one before the run.
# DEADLINE (epoch seconds): training and each evaluation are stopped by then (SIGTERM: training
# checkpoints and stops; the pieces are still returned), so that a caller's last steps still run.
# Exit status: that of training, else of the first evaluation that failed (2: no checkpoint to return;
# 124: an evaluation was stopped at the DEADLINE).
set -uo pipefail
secs=${1:-300}
recipe=${RECIPE:-recipes/c1.toml}
run=${2:-/tmp/runs/$(basename "$recipe" .toml)gpu}
out=${OUT:-gpu_out}
mkdir -p "$out/eval"
root=$(dirname "$run"); name=$(basename "$run")
# CACHE_IN: a Warp kernel cache packed by an earlier KEEP_CACHE=1 call (carried in an ignored folder),
# unpacked into $WARP_CACHE_PATH so that a fresh machine loads the compiled kernels instead of
# compiling them (~140 s); kernels whose source changed since are compiled as usual.
if [ -n "${CACHE_IN:-}" ]; then
  if [ -z "${WARP_CACHE_PATH:-}" ]; then
    echo "gpu_train_slice: CACHE_IN is set but WARP_CACHE_PATH is not: the cache is not used" >&2
  else
    mkdir -p "$WARP_CACHE_PATH" && tar -C "$WARP_CACHE_PATH" -xJf "$CACHE_IN" && echo "gpu_train_slice: Warp cache from $CACHE_IN"
  fi
fi
checkpoints() { ls "$run"/checkpoints/epoch_*.pt 2>/dev/null; }
if [ -n "${CKPT_IN:-}" ] && [ -z "$(checkpoints)" ]; then
  first=$(ls "$CKPT_IN"/epoch_*.pt.part.* 2>/dev/null | tail -1)  # the latest epoch's pieces
  if [ -z "$first" ]; then echo "gpu_train_slice: no epoch_*.pt.part.* in $CKPT_IN" >&2; exit 2; fi
  ckpt=$(basename "${first%.part.*}")
  mkdir -p "$run/checkpoints"
  cat "$CKPT_IN/$ckpt".part.* >"$run/checkpoints/$ckpt" || exit 2
  [ -f "$CKPT_IN/log.csv" ] && cp "$CKPT_IN/log.csv" "$run/log.csv"
  echo "gpu_train_slice: resuming from $ckpt (carried in $CKPT_IN)"
fi
# --max-minutes stops cleanly with a checkpoint before the slice's time is up (no lost epochs)
minutes=$(python -c "print($secs / 60)")
# bounded() CMD..: CMD, stopped at DEADLINE (when set; 124 without running it once past it)
bounded() {
  if [ -z "${DEADLINE:-}" ]; then "$@"; return; fi
  local s=$((DEADLINE - $(date +%s)))
  if [ "$s" -le 0 ]; then echo "gpu_train_slice: past the DEADLINE, not run: $*" >&2; return 124; fi
  timeout -k 10 "$s" "$@"
}
resume=$(checkpoints)
set -f  # EXTRA's words are --set overrides such as env.schedule=[200,100], never file patterns
# shellcheck disable=SC2086  # EXTRA is a list of words
if [ -n "$resume" ]; then
  bounded python -m forcegrip_rl.recipes.ppo --resume "$run" --max-minutes "$minutes" --wandb disabled \
    --set run.progress=false ${EXTRA:-} >"$out/train.txt" 2>&1
else
  bounded python -m forcegrip_rl.recipes.ppo "$recipe" --set "run.root='$root'" --set "run.name='$name'" \
    --max-minutes "$minutes" --set run.checkpoint_every=50 --set run.checkpoint_optimizer=false --wandb disabled \
    --set run.progress=false ${EXTRA:-} >"$out/train.txt" 2>&1
fi
rc=$?
set +f
[ "$rc" = 0 ] || { echo "gpu_train_slice: training exited with $rc (its output: train.txt)" >&2; tail -5 "$out/train.txt" >&2; }
[ -f "$run/p1_gate.json" ] && cp "$run/p1_gate.json" "$out/"
[ -f "$run/log.csv" ] && cp "$run/log.csv" "$out/log.csv"
latest=$(checkpoints | tail -1)
if [ -z "$latest" ]; then
  echo "gpu_train_slice: no checkpoint in $run/checkpoints: nothing to return or evaluate" >&2
  exit 2
fi
split -b 15000000 -d "$latest" "$out/$(basename "$latest").part."
episodes=${EVAL_EPISODES:-4096}
if [ "${EVAL:-1}" != 0 ]; then
  bounded python -m forcegrip_rl.recipes.evaluate --checkpoint "$run" --episodes "$episodes" --out "$out/eval" 2>&1 | grep -v '^Module' | tail -4
  e=${PIPESTATUS[0]}; [ "$rc" = 0 ] && rc=$e
  bounded python -m forcegrip_rl.recipes.evaluate --checkpoint "$run" --can-squeeze --levels 11 --episodes "${SQUEEZE_EPISODES:-64}" --out "$out/eval" 2>&1 | grep -v '^Module' | tail -4
  e=${PIPESTATUS[0]}; [ "$rc" = 0 ] && rc=$e
fi
# KEEP_CACHE=1: also return Warp's kernel cache ($WARP_CACHE_PATH) as one file if it fits the device
# tool's 16 MiB, so that a later fresh machine can skip the ~140 s cold compile (carry it in an
# ignored folder and unpack it into $WARP_CACHE_PATH before the run). H100 and H200 share sm_90.
if [ -n "${KEEP_CACHE:-}" ] && [ -n "${WARP_CACHE_PATH:-}" ] && [ -d "$WARP_CACHE_PATH" ]; then
  if tar -C "$WARP_CACHE_PATH" -I 'xz -T0 -4' -cf /tmp/warp_cache.tar.xz .; then
    size=$(stat -c %s /tmp/warp_cache.tar.xz)
    if [ "$size" -lt 16000000 ]; then
      # at most 8 files come back: the Table-2 markdown (its JSON holds the same) gives way if needed
      [ "$(find "$out" -type f | wc -l)" -ge 8 ] && rm -f "$out"/eval/table2_*.md
      mv /tmp/warp_cache.tar.xz "$out/"
    else
      echo "gpu_train_slice: Warp cache is $size bytes packed: not returned" >&2
    fi
  else
    echo "gpu_train_slice: packing the Warp cache failed: not returned" >&2
  fi
fi
ls "$out" "$out/eval"
exit "$rc"
