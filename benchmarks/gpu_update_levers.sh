#!/usr/bin/env bash
# The training-throughput issue's update levers, measured in one GPU call against the baseline:
# benchmarks/train_throughput.py at N worlds (default 8192) with TF32 + fused Adam (the kept levers),
# then the same plus bf16 autocast, then with a cheaper global-voxel encoder (half the conv channels),
# each with a profile of one update (top 25 operators by device time). Writes $OUT/levers.jsonl and
# $OUT/levers_log.txt.
#   bash benchmarks/gpu_update_levers.sh [N]
set -uo pipefail
n=${1:-8192}
out=${OUT:-gpu_out}
mkdir -p "$out"
run() { python benchmarks/train_throughput.py --worlds "$n" --epochs 2 --tf32 --fused-adam --profile 25 "$@" --out "$out/levers.jsonl"; }
{
  run
  run --bf16
  run --model "gvs_channels=(8,16)"
} >"$out/levers_log.txt" 2>&1
tail -c 2000 "$out/levers_log.txt"
