#!/usr/bin/env bash
# One GPU call's worth of issue-3 measurement: simulator alone (scripted, and replaying the env's
# physics) vs full env at N worlds (same call),
# the per-piece split of a decision with torch.profiler tables, and, if BASE_SRC names another
# checkout's src/ folder, the full env of that code too (a before/after in the same call).
# Results land in $OUT (or ./gpu_out): tp.jsonl/.txt, prof.txt, trace.txt, tp_base.jsonl/.txt.
#   bash benchmarks/gpu_env_ratio.sh [N] [DECISIONS]
set -uo pipefail
n=${1:-8192}
decisions=${2:-180}
out=${OUT:-gpu_out}
mkdir -p "$out"
out=$(cd "$out" && pwd)
if [ -n "${BASE_SRC:-}" ]; then  # absolute before the cd below, and a real src/ folder
  [ -d "$BASE_SRC/forcegrip_rl" ] || { echo "$(basename "$0"): BASE_SRC=$BASE_SRC has no forcegrip_rl/ (give a checkout's src/)" >&2; exit 2; }
  BASE_SRC=$(cd "$BASE_SRC" && pwd)
fi
cd "$(dirname "$0")"
nvidia-smi --query-gpu=name,driver_version --format=csv,noheader | tee "$out/card.txt"
quiet() { grep -v '^Module ' | tee "$1"; }
python throughput.py --mode all --worlds "$n" --decisions "$decisions" --out "$out/tp.jsonl" 2>&1 | quiet "$out/tp.txt"
python profile_env.py --worlds "$n" --decisions 60 --trace "$out/trace.txt" 2>&1 | quiet "$out/prof.txt"
if [ -n "${BASE_SRC:-}" ]; then
  PYTHONPATH="$BASE_SRC:${PYTHONPATH:-}" python throughput.py --mode env --worlds "$n" --decisions "$decisions" \
    --out "$out/tp_base.jsonl" 2>&1 | quiet "$out/tp_base.txt"
fi
