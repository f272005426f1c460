#!/usr/bin/env bash
# One device call of the GPU plan (benchmarks/chains/README.md), its stages in order of value, each
# given what is left of the call's time, everything it writes gathered so that it comes back through
# the device tool's 8-file limit.
#   first: cuda_graph_check.py (the CUDA-graph path against plain launches, with a noise floor: confirms the
#          odd-substeps fix of 2026-12-21), Table 2 of the shipped policy over 100,000 episodes, then a slice of
#          the chain (CHAIN below) with its evaluation (gpu_train_slice.sh), from the pieces committed in
#          benchmarks/chains/$CHAIN (none: a new chain).
#   next:  (a later call on the same warm machine) the chain's next slice, resumed from /tmp/runs.
# The loop's split, the update levers, the solver cap under a learned grasp and the loop from a trained
# agent were measured on 2026-12-21 (RESULTS.md); their commands are in RESULTS.md's rows.
# Before `first`: `. .device/p2/gpu-env.sh`, the Warp cache unpacked into $WARP_CACHE_PATH. Before
# `next`: `export PYTHONPATH=/tmp/gpu-site:$PWD/src WARP_CACHE_PATH=/tmp/wc`.
# CALL_S (default 570): the seconds this call may use, under the tool's 600 s limit, counted from
# CALL_T0 (epoch seconds; default: this script's start) - set CALL_T0=$(date +%s) first in the device
# command so that unpacking the bundle and the cache counts too. EVAL_S (default
# 150): kept for the slice's evaluation. What comes back in $OUT: the checkpoint pieces
# (epoch_*.pt.part.*), the Warp cache (first only), and results.tar (log.csv, train.txt, eval/,
# the graph check's table, call.txt: each stage's seconds and the count of compiled kernels).
# GRAPH_CHECK=0 skips the graph check. SLICE_EXTRA (more --set overrides for the slice), EVAL_EPISODES, SQUEEZE_EPISODES and BIG_EVAL_EPISODES
# serve a small CPU trial of this script (the graph check needs CUDA and says so). The graph check's whole output is kept in
# $OUT/cuda_graph_check.log (inside results.tar).
#   [CHAIN=c1_gvsmlp] bash benchmarks/gpu_call.sh first|next
set -uo pipefail
stage=${1:-}
case $stage in first | next) ;; *) echo "gpu_call: the stage is 'first' or 'next', got '$stage'" >&2; exit 2 ;; esac
out=${OUT:-gpu_out}
mkdir -p "$out"
call_s=${CALL_S:-570}
eval_s=${EVAL_S:-150}
# CHAIN (default c1 since 2026-12-21: RESULTS.md, "The c1_stiff chain", why; c1_gvsmlp: its twin with the MLP
# global-voxel encoder, for the same-seed learning curve): which chain the slices continue,
# recipes/$CHAIN.toml into /tmp/runs/$CHAIN from the pieces in benchmarks/chains/$CHAIN; the c1 chain's
# checkpoint is kept once, as policies/c1.pt (the shipped policy, epoch 419), until a slice returns newer pieces
chain_name=${CHAIN:-c1}
recipe=recipes/$chain_name.toml
run=/tmp/runs/$chain_name
chain=$PWD/benchmarks/chains/$chain_name
[ -f "$recipe" ] || { echo "gpu_call: CHAIN=$chain_name has no $recipe" >&2; exit 2; }
t0=${CALL_T0:-$(date +%s)}
left() { echo $((call_s - ($(date +%s) - t0))); }
cubins() { find "${WARP_CACHE_PATH:-/nonexistent}" -name '*.cubin' 2>/dev/null | wc -l; }
note() { echo "$*" | tee -a "$out/call.txt"; }
# the code that ran: the device's copy of the working tree may carry stale git metadata (2026-12-21 it
# printed the previous session's commit), so also a hash of the sources, which `bash
# benchmarks/source_hash.sh` here gives for a commit's tree
note "gpu_call $stage: $(date -u +%FT%TZ), commit $(git rev-parse --short HEAD 2>/dev/null) (git metadata), sources $(bash benchmarks/source_hash.sh), $(nvidia-smi -L 2>/dev/null | head -1)"
if [ "$stage" = first ]; then
  # the CUDA-graph path against plain launches, with the plain-vs-plain floor (RESULTS.md "The CUDA-graph
  # step path": the odd-substep graphs were wrong on 2026-12-21, fixed since; expected: every row within the floor)
  # (GRAPH_CHECK=0 skips it: a call short of device time keeps the evaluation)
  if [ "${GRAPH_CHECK:-1}" != 0 ]; then
    s=$(date +%s)
    timeout 150 python benchmarks/cuda_graph_check.py >"$out/cuda_graph_check.log" 2>&1
    rc=$?
    grep '^|' "$out/cuda_graph_check.log"
    note "cuda_graph_check: rc $rc, $(($(date +%s) - s)) s"
  fi
  # issue 13's evaluation at scale: the shipped policy's Table 2 over BIG_EVAL_EPISODES (default 100,000)
  # whole-task episodes, at most 8192 envs side by side (13 episodes each, ~1,200 decisions); 0 skips it
  big=${BIG_EVAL_EPISODES:-100000}
  if [ "$big" -gt 0 ]; then
    s=$(date +%s)
    timeout 200 python -m forcegrip_rl.recipes.evaluate --checkpoint policies/c1.pt --episodes "$big" \
      --num-envs $((big < 8192 ? big : 8192)) --out "$out/eval_big" --no-progress >"$out/eval_big.log" 2>&1
    rc=$?
    tail -2 "$out/eval_big.log"
    note "Table 2 of policies/c1.pt over $big episodes: rc $rc, $(($(date +%s) - s)) s"
  fi
fi
train_s=$(($(left) - eval_s))
if [ "$train_s" -ge 90 ]; then
  s=$(date +%s)
  [ "$stage" = first ] && keep=1 || keep=
  # the chain's committed pieces (a later session on a fresh machine) continue it; none: a new chain
  ckpt_in=
  if ls "$chain"/epoch_*.pt.part.* >/dev/null 2>&1; then
    ckpt_in=$chain
  elif [ "$chain_name" = c1 ]; then
    # the piece's name carries the checkpoint's epoch (gpu_train_slice.sh names the joined file after it)
    epoch=$(python -c "import torch; print(torch.load('policies/c1.pt', map_location='cpu', weights_only=False)['epoch'])")
    ckpt_in=/tmp/chain_c1 && mkdir -p $ckpt_in && cp policies/c1.pt "$(printf '%s/epoch_%06d.pt.part.00' $ckpt_in "$epoch")" &&
      { [ ! -f "$chain/log.csv" ] || cp "$chain/log.csv" $ckpt_in/; }
  fi
  # DEADLINE: the slice's steps end before the packing below, which must run before the tool's limit
  CKPT_IN=$ckpt_in RECIPE=$recipe KEEP_CACHE=$keep EVAL_EPISODES=${EVAL_EPISODES:-2048} DEADLINE=$((t0 + call_s - 15)) \
    EXTRA="--set env.schedule=[200,100] --set run.epochs=600 ${SLICE_EXTRA:-}" \
    bash benchmarks/gpu_train_slice.sh "$train_s" "$run" 2>&1 | tail -6
  rc=${PIPESTATUS[0]}
  note "slice ($train_s s of training asked): rc $rc, $(($(date +%s) - s)) s, cubins $(cubins)"
else
  note "slice: skipped, $train_s s left for training"
fi
# one file for everything small, so that the pieces and the cache come back beside it
small=$(cd "$out" && find . -type f ! -name '*.pt.part.*' ! -name 'warp_cache.tar.xz' ! -name results.tar)
if [ -n "$small" ]; then
  # shellcheck disable=SC2086  # one relative path per word, none with spaces
  (cd "$out" && tar -cf results.tar $small && rm -f $small && find . -type d -empty -delete)
fi
ls -la "$out"
