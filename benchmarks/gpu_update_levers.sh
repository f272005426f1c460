#!/usr/bin/env bash
# The training-throughput issue's update levers, measured in one GPU call against the baseline:
# benchmarks/train_throughput.py at N worlds (default 8192) with TF32 + fused Adam (the training
# defaults), then per variant: bf16 autocast, a cheaper global-voxel encoder (half the conv channels),
# 2 minibatches of twice the size instead of 4, bf16 autocast of the global-voxel convolutions alone
# (gvsbf16, the model setting model.gvs_bf16 that training would use), torch.compile of the loss's
# forward passes (compile; needs the device's Triton and C compiler); each with a profile of one update (top 25 operators
# by device time). Only $OUT/levers.jsonl comes back (one line per finished variant: a call cut short
# keeps the lines written) and $OUT/levers_log.txt (every variant's output; its tail also to stdout). Exit status:
# non-zero if any variant failed.
# SYNTH=1 times the update alone on synthetic rollouts (train_throughput.py --synthetic: no env, so
# nothing to compile; for a fresh machine with little device time left).
# cl3d keeps the global-voxel convolutions channels-last (model.gvs_channels_last: no layout transposes),
# cl3dbf16 the same with gvs_bf16. im2col computes them as matrix products of their patches
# (model.gvs_im2col: no cuDNN convolution), im2colbf16 the same with gvs_bf16.
#   [EPOCHS=2] [SYNTH=1] bash benchmarks/gpu_update_levers.sh [N] [VARIANT ...]   (base bf16 gvs8 mb2 gvsbf16 compile cl3d cl3dbf16 im2col im2colbf16 gvsmlp)
set -uo pipefail
n=${1:-8192}
if ! [[ $n =~ ^[0-9]+$ ]]; then echo "gpu_update_levers: N must be a number of worlds, got '$n'" >&2; exit 2; fi
shift || true
variants=${*:-base im2col cl3d im2colbf16 gvsbf16 cl3dbf16}
for v in $variants; do
  case $v in base | bf16 | gvs8 | mb2 | gvsbf16 | compile | cl3d | cl3dbf16 | im2col | im2colbf16 | gvsmlp) ;; *) echo "gpu_update_levers: unknown variant '$v' (base, bf16, gvs8, mb2, gvsbf16, compile, cl3d, cl3dbf16, im2col, im2colbf16, gvsmlp)" >&2; exit 2 ;; esac
done
synth=()
[ "${SYNTH:-0}" = 1 ] && synth=(--synthetic)
out=${OUT:-gpu_out}
mkdir -p "$out"
failed=0
run() {
  python benchmarks/train_throughput.py "${synth[@]}" --worlds "$n" --epochs "${EPOCHS:-2}" --tf32 --fused-adam \
    --profile 25 "$@" --out "$out/levers.jsonl" || failed=1
}
for v in $variants; do
  case $v in
    base) run ;;
    bf16) run --bf16 ;;
    gvs8) run --model "gvs_channels=(8,16)" ;;
    mb2) run --minibatches 2 ;;
    gvsbf16) run --model gvs_bf16=True ;;
    gvsmlp) run --model gvs_encoder=mlp ;;
    compile) run --compile ;;
    cl3d) run --model gvs_channels_last=True ;;
    cl3dbf16) run --model gvs_channels_last=True --model gvs_bf16=True ;;
    im2col) run --model gvs_im2col=True ;;
    im2colbf16) run --model gvs_im2col=True --model gvs_bf16=True ;;
  esac
done >"$out/levers_log.txt" 2>&1
tail -c 1500 "$out/levers_log.txt"
exit $failed
