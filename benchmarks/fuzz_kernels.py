"""A long run of the kernels' property test (tests/test_kernels_properties.py).

    python benchmarks/fuzz_kernels.py --examples 20000 [--seed 1] [--release]

Every scheme x aux x kernel dtype, C or F order, tiny shapes, ties, NaN and infinities,
open or closed, in the bounds-checked build (MTISO_BOUNDSCHECK=1, cached apart) unless
``--release``. Prints the failing case and exits 1 on the first failure.
"""

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

TESTS = Path(__file__).resolve().parent.parent / "tests"


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--examples", type=int, default=2000)
    parser.add_argument("--seed", type=int, default=None, help="hypothesis seed (default: random)")
    parser.add_argument("--release", action="store_true",
                        help="the release build, not bounds-checked")
    args = parser.parse_args()
    if not args.release and os.environ.get("MTISO_BOUNDSCHECK") != "1":
        env = dict(os.environ, MTISO_BOUNDSCHECK="1")  # numba reads its flags at import: re-run
        sys.exit(subprocess.call([sys.executable, __file__, *sys.argv[1:]], env=env))

    sys.path.insert(0, str(TESTS))
    from hypothesis import HealthCheck, given, seed, settings

    from test_kernels_properties import ISSUE_11, cases, check_extraction

    check_extraction(*ISSUE_11)

    @settings(max_examples=args.examples, deadline=None, database=None,
              suppress_health_check=list(HealthCheck))
    @given(cases())
    def run(case):
        check_extraction(*case)

    if args.seed is not None:
        run = seed(args.seed)(run)
    build = "release" if args.release else "bounds-checked"
    start = time.perf_counter()
    run()
    print(f"{args.examples} examples passed ({build} build) in {time.perf_counter() - start:.1f} s")


if __name__ == "__main__":
    main()
