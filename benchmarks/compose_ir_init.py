"""An IR stage-2 starting point: the stage-1 weights of one checkpoint with the stage-2 weights
(refinement module and IR head) of an IR checkpoint, so IR stage 2 continues instead of
training its head from scratch after stage 1 was trained further.

    python benchmarks/compose_ir_init.py --stage1 runs/s1/last.pt --ir litematch-ir-synth-v1.pt --out runs/ir_init.pt
    litematch train --stage 2 --variant ir --iters 4 --init runs/ir_init.pt ...

The written checkpoint's metadata is the stage-1 checkpoint's (its training provenance) plus a
`composed` note naming both sources.
"""
from __future__ import annotations

import argparse

from litematch_sdk.training.train import is_stage1_param
from litematch_sdk.weights import load_model, read_checkpoint, save_checkpoint


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--stage1", required=True, help="checkpoint whose stage-1 weights to take")
    ap.add_argument("--ir", required=True, help="IR checkpoint (or manifest name) whose stage-2 weights to take")
    ap.add_argument("--out", required=True)
    args = ap.parse_args()
    s1, _ = load_model(args.stage1)
    ir, info = load_model(args.ir, variant="ir")
    state = ir.state_dict()
    state.update({k: v for k, v in s1.state_dict().items() if is_stage1_param(k)})
    ir.load_state_dict(state)
    meta = read_checkpoint(args.stage1).meta
    meta["composed"] = f"stage-1 weights from {args.stage1}; refinement and IR head from {args.ir} ({info.sha256})"
    print(f"wrote {save_checkpoint(args.out, ir, meta=meta)}")


if __name__ == "__main__":
    main()
