#!/usr/bin/env bash
# The joint fine-tune (--stage 3, sub-bin read-out) of the shipped base on one CUDA
# GPU in bf16 for ~8 minutes, with the procedural pairs rendered by worker processes on the
# machine's cores. Run from the repo root; the checkpoint, trainer state and log land in $OUT.
#
#   OUT=$OUT bash scripts/train_gpu.sh                      # the device machine (PyTorch there)
#   PYTHON=.venv/bin/python DEVICE=cpu MINUTES=0.5 BATCH=1 CROP=64x128 WORKERS=1 OUT=runs/gpu-toy bash scripts/train_gpu.sh
#                                                              # the toy run that tests it on a CPU
# Extra arguments go to `litematch train` (e.g. --cvc-target twohot, --init runs/x/last.pt).
set -euo pipefail
PYTHON=${PYTHON:-python3}
OUT=${OUT:-runs/gpu}
MINUTES=${MINUTES:-8}
DEVICE=${DEVICE:-cuda}
BATCH=${BATCH:-16}
CROP=${CROP:-256x512}
WORKERS=${WORKERS:-$(( $(nproc) > 2 ? $(nproc) - 2 : 1 ))}
export PYTHONPATH=$PWD${PYTHONPATH:+:$PYTHONPATH} PYTHONUNBUFFERED=1
mkdir -p "$OUT"
[ -d runs/textures ] || "$PYTHON" -c "from litematch_sdk.data.textures import copy_skimage_textures as c; c('runs/textures')"
"$PYTHON" -c "import torch; print('torch', torch.__version__, 'device', '$DEVICE',
torch.cuda.get_device_name() if '$DEVICE'.startswith('cuda') else '')" | tee "$OUT/log.txt"
"$PYTHON" -m litematch_sdk.cli train --stage 3 --variant base --init base --readout subbin \
  --device "$DEVICE" --precision bf16 --batch "$BATCH" --crop "$CROP" --workers "$WORKERS" \
  --minutes "$MINUTES" --lr 2e-4 --textures runs/textures --val-every 200 --seed 21 --out "$OUT" "$@" \
  2>&1 | tee -a "$OUT/log.txt"
