#!/usr/bin/env bash
# Base and IR(4) timed on one CUDA GPU at 384x1248 — torch in f32 / f16 / bf16, and
# onnxruntime's CUDA provider where onnxruntime-gpu is installed (TensorRT is onnxruntime's
# `providers=["tensorrt"]` in the SDK; `litematch bench` times the CUDA provider). Each row is a
# `litematch bench` JSON under $OUT; a combination the machine lacks is logged and skipped, so one
# run brings back whatever the machine can do. Run from the repo root:
#
#   OUT=$OUT bash benchmarks/gpu_bench.sh                                   # the device machine
#   PYTHON=.venv/bin/python DEVICE=cpu SIZE=64x128 RUNS=2 OUT=runs/gpu-bench-toy bash benchmarks/gpu_bench.sh
#                                                                           # the toy run that tests it on a CPU
set -uo pipefail
PYTHON=${PYTHON:-python3}
OUT=${OUT:-runs/gpu-bench}
DEVICE=${DEVICE:-cuda}
SIZE=${SIZE:-384x1248}
RUNS=${RUNS:-20}
export PYTHONPATH=$PWD${PYTHONPATH:+:$PYTHONPATH} PYTHONUNBUFFERED=1
mkdir -p "$OUT"
log="$OUT/log.txt"
"$PYTHON" -c "import torch; print('torch', torch.__version__, torch.cuda.get_device_name() if torch.cuda.is_available() else 'no CUDA')" | tee "$log"
bench() {   # NAME ARGS...: one `litematch bench` row set, kept or logged as skipped
    local name=$1; shift
    if "$PYTHON" -m litematch_sdk.cli bench --device "$DEVICE" --size "$SIZE" --warmup 3 --runs "$RUNS" \
        --allow-load --json "$OUT/$name.json" "$@" >> "$log" 2>&1; then
        echo "ok      $name" | tee -a "$log"
    else
        echo "skipped $name (see log.txt)" | tee -a "$log"
    fi
}
for variant in "base" "ir --iters 4"; do
    tag=${variant%% *}
    for precision in f32 f16 bf16; do
        # shellcheck disable=SC2086  # $variant is two words for ir
        bench "$tag-torch-$precision" --variant $variant --backend torch --precision "$precision"
    done
    # shellcheck disable=SC2086
    bench "$tag-onnxruntime-f32" --variant $variant --backend onnxruntime --precision f32
done
