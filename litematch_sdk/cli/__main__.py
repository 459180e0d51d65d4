"""`python -m litematch_sdk.cli`, which torchrun launches:
``torchrun --nproc-per-node N -m litematch_sdk.cli train ...``."""
from . import main

main(prog_name="litematch")
