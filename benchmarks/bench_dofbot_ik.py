"""DOFBOT IK figures: solve time (median, p99) over random reachable targets, for the default
policy (the pitch closest to straight down) and for a requested pitch; FK time; the worst
round-trip error |FK(IK(p)) - p|.

    python benchmarks/bench_dofbot_ik.py [--n 5000] [--seed 1]

Targets are FK of uniformly random servo angles inside the limits (servo 5 at 90) above the
table plane z = 0 mm, so every one is reachable; "front" repeats it for targets on the arm's
front side (y > 0) with z <= 150 mm, where grasps happen. Each target is solved ``--repeat``
times and the fastest counts (``--repeat 1``: single-shot wall time, which on a loaded machine
puts scheduler preemptions into the p99). Prints measured figures only.
"""

from __future__ import annotations

import argparse
import math
import random
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from hal.dofbot.kinematics import DofbotKinematics  # noqa: E402


def targets(kin: DofbotKinematics, n: int, seed: int, front: bool) -> list:
    rng = random.Random(seed)
    out = []
    while len(out) < n:
        p = kin.forward([rng.uniform(0.0, 180.0) for _ in range(4)] + [90.0])
        if p.z < 0 or (front and (p.y <= 0 or p.z > 150)):
            continue
        out.append(p)
    return out


def timed(fn, items, repeat: int) -> tuple[list[float], float]:
    """Per target the fastest of ``repeat`` solves (filters out preemption on a busy machine)."""
    times, worst = [], 0.0
    for p in items:
        best = math.inf
        for _ in range(repeat):
            t0 = time.perf_counter()
            sol = fn(p)
            best = min(best, time.perf_counter() - t0)
        times.append(best)
        q = fn.kin.forward(sol.servos)
        worst = max(worst, math.dist((q.x, q.y, q.z), (p.x, p.y, p.z)))
    return times, worst


def report(name: str, times: list[float], worst: float) -> None:
    s = sorted(times)
    p99 = s[min(len(s) - 1, int(0.99 * len(s)))]
    print(f"{name:<34} n={len(s):<6} median {statistics.median(s) * 1e6:8.1f} us   "
          f"p99 {p99 * 1e6:8.1f} us   max |FK(IK(p)) - p| {worst:.2e} mm")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=5000)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--repeat", type=int, default=3,
                    help="solves per target, the fastest counts (1: single-shot wall time)")
    args = ap.parse_args()
    kin = DofbotKinematics()

    def free(p):
        return kin.inverse(p.x, p.y, p.z)

    def given(p):
        return kin.inverse(p.x, p.y, p.z, pitch=p.pitch)

    free.kin = given.kin = kin  # type: ignore[attr-defined]
    for front in (False, True):
        items = targets(kin, args.n, args.seed, front)
        where = "front, z <= 150" if front else "whole workspace"
        for _ in range(50):  # warm-up
            free(items[0])
        report(f"IK closest-to-down ({where})", *timed(free, items, args.repeat))
        report(f"IK requested pitch ({where})", *timed(given, items, args.repeat))
    t0 = time.perf_counter()
    for _ in range(args.n):
        kin.forward((100.0, 60.0, 40.0, 30.0, 90.0))
    print(f"{'FK':<34} n={args.n:<6} mean   {(time.perf_counter() - t0) / args.n * 1e6:8.1f} us")


if __name__ == "__main__":
    main()
