"""The long run of tests/test_fuzz_readers.py: N Hypothesis inputs per reader (CI runs 60), random
seeds, and a table of inputs tried and refused per reader.

    python benchmarks/fuzz_readers.py --examples 2000      # ~10-20 min on 2 cores
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--examples", type=int, default=2000, help="Hypothesis inputs per test (CI: 60).")
    parser.add_argument("--fixed-seed", action="store_true", help="Derandomised, as CI runs it.")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        report = Path(tmp) / "counts.json"
        env = {**os.environ, "LITEMATCH_FUZZ_EXAMPLES": str(args.examples), "LITEMATCH_FUZZ_REPORT": str(report),
               "PYTHONPATH": os.pathsep.join(filter(None, [str(REPO), os.environ.get("PYTHONPATH")]))}
        if not args.fixed_seed:
            env["LITEMATCH_FUZZ_RANDOM"] = "1"
        t0 = time.perf_counter()
        rc = subprocess.call([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
                              str(REPO / "tests" / "test_fuzz_readers.py")], cwd=REPO, env=env)
        counts = json.loads(report.read_text()) if report.is_file() else {"tried": {}, "refused": {}}
    print(f"\n{'reader':<36} {'inputs':>8} {'refused':>8}")
    for reader, n in sorted(counts["tried"].items()):
        print(f"{reader:<36} {n:>8} {counts['refused'].get(reader, 0):>8}")
    print(f"total {sum(counts['tried'].values())} inputs in {time.perf_counter() - t0:.0f} s; pytest exit code {rc} "
          "(0: no input raised anything but its reader's documented error, none hung, none left a file)")
    return rc


if __name__ == "__main__":
    sys.exit(main())
