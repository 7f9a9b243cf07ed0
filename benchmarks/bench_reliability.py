"""Reliability of the command line over bad inputs: how many are refused cleanly.

    python benchmarks/bench_reliability.py [--sample N] [--truncations N]

Runs every case of ``tests/reliability_cases.py`` through ``armsm`` in-process (click's runner):
every field of every kind of file (table calibrations, projective and seed; camera files;
layouts; scenes; pick and track configurations) replaced by NaN, inf, a string, null, [], {},
-1, 0, true, 10**400 or [1, 2], and deleted; each file truncated at every line (half-way into
it); hand-made bad files (a rotation that is not one, ``mm_per_px: 0``, ``dilation: [0, 0]``, a
camera without its pose, 3 distortion coefficients, a scene without a camera or with ``fps: 0``,
config values of the wrong type); broken and too-short recordings; NaN, inf, overflow, garbage
and out-of-range values for every numeric option; and outputs that are inputs. A case is a
clean error when it exits with a documented non-zero code, with one error line on stderr and no
traceback, having written no output and changed no input; a fuzzed file may also be valid
(accepted). Prints the figures only.
"""

from __future__ import annotations

import argparse
import collections
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tests.reliability_cases import all_cases, make_base, run_case, tally  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sample", type=int, default=None,
                    help="at most this many field replacements per kind of file (default: all)")
    ap.add_argument("--truncations", type=int, default=None,
                    help="at most this many truncations per file (default: every line)")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        cases = all_cases(make_base(d / "base"), d / "cases", sample=args.sample,
                          truncations=args.truncations)
        t0 = time.perf_counter()
        outcomes = [run_case(c) for c in cases]
        elapsed = time.perf_counter() - t0
    by_kind: dict[str, list] = collections.defaultdict(list)
    for o in outcomes:
        by_kind[o.case.kind].append(o)
    print(f"{'kind':<16} {'cases':>6} {'clean':>6} {'valid':>6} {'traceb.':>7} {'lost':>5} "
          f"{'other':>6}")
    for kind, group in [*sorted(by_kind.items()), ("all", outcomes)]:
        f = tally(group)
        print(f"{kind:<16} {f['cases']:>6} {f['clean errors']:>6} "
              f"{f['accepted (valid fuzz)']:>6} {f['tracebacks']:>7} {f['files lost']:>5} "
              f"{f['other problems']:>6}")
    f = tally(outcomes)
    print(f"\n{f['cases']} cases ({f['must fail']} hand-made, all must fail) in {elapsed:.0f} s: "
          f"{f['clean errors']} clean errors, {f['accepted (valid fuzz)']} valid fuzzed files "
          f"accepted, {f['tracebacks']} tracebacks, {f['internal errors (exit 70)']} internal "
          f"errors, {f['files lost']} files lost, {f['other problems']} other problems")
    for o in [o for o in outcomes if o.problems()][:20]:
        print(f"  {o.case.kind} | {o.case.name} | {'; '.join(o.problems())}")


if __name__ == "__main__":
    main()
