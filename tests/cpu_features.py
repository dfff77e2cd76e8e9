"""Which CPU features the numeric code runs with, and which to hide to look like a lesser CPU.

    python -m tests.cpu_features                 # one line: CPU model, flags, numpy / torch / oneDNN dispatch
    python -m tests.cpu_features --above-avx2    # numpy's dispatch groups above AVX2 this CPU has
    python -m tests.cpu_features --require-hidden "X86_V3"   # exit 1 if numpy still uses one of them

.ci/run uses these for its second pass (NPY_DISABLE_CPU_FEATURES); numpy ignores a name it does
not know without a word, so the pass checks that what it hid is hidden.
"""

from __future__ import annotations

import argparse
import sys

from tests.golden import machine_line, numpy_simd

# numpy 2.4's x86 dispatch groups, lowest first: X86_V2 is the baseline, X86_V3 is AVX2 (+FMA, BMI),
# the rest are AVX-512 families.
AVX2_AND_BELOW = ("X86_V2", "X86_V3")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--above-avx2", action="store_true", help="print numpy's groups above AVX2 in use here")
    ap.add_argument("--require-hidden", metavar="NAMES", help="fail if numpy still uses one of these groups")
    args = ap.parse_args(argv)
    used = numpy_simd()["used"]
    if args.above_avx2:
        print(" ".join(g for g in used if g not in AVX2_AND_BELOW))
        return 0
    print(machine_line())
    if args.require_hidden is not None:
        still = [g for g in args.require_hidden.split() if g in used]
        if still:
            print(f"error: numpy still dispatches {still} although NPY_DISABLE_CPU_FEATURES hides them")
            return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
