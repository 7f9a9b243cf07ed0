"""Start-up figures: the wall time of short ``armsm`` commands against a bare interpreter that
imports click, what filterpy's import costs, and ``armsm pick --go``'s wall time against the
time its run loop takes (the ``wall_s`` of its ``RunResult``).

    python benchmarks/bench_startup.py [--rounds 15] [--pick-rounds 5] [--before DIR]

Every figure is a fresh process, timed from this script (spawn to exit). The processes are run
in rounds, each round every one once in a shuffled order, so that the load of a shared machine
falls on all of them alike; each command's ratio to ``import click`` is taken within its round.
Printed: median, min and max across the rounds, and the target beside each figure.

``pick --perception bus`` is the arm process of a cell (it plans from a camera process's
observations and tracks nothing), waiting 0.5 s of its clock for a camera that never comes.
``--before DIR`` runs the ``armsm`` processes a second time, in the same rounds, on another copy
of the source (``PYTHONPATH=DIR``: e.g. the code before a change, copied before it with
``git ls-files -z | tar --null -T - -cf - | tar -xf - -C DIR``). Prints measured figures only.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PY = sys.executable
ARMSM = str(Path(sys.executable).with_name("armsm"))
CLICK = "python -c 'import click'"

#: interpreters alone: (name, argv)
REFERENCE = [
    ("python -c pass", [PY, "-c", "pass"]),
    (CLICK, [PY, "-c", "import click"]),
    ("python -c 'import filterpy.kalman'", [PY, "-c", "import filterpy.kalman"]),
    ("python -c 'import scipy.stats'", [PY, "-c", "import scipy.stats"]),
]
#: commands that track nothing: (name, argv); target <= 2x ``import click``
QUICK = [
    ("armsm --help", [ARMSM, "--help"]),
    ("armsm arm --hal fake:// pose", [ARMSM, "arm", "--hal", "fake://", "pose"]),
    ("armsm graph pick", [ARMSM, "graph", "pick"]),
    ("armsm bus --help", [ARMSM, "bus", "--help"]),
    ("armsm sim --help", [ARMSM, "sim", "--help"]),
]
PICK = ("armsm pick --go", [ARMSM, "pick", "--go"])
#: the arm process of a cell (``--perception bus``: it tracks nothing), 0.5 s of waiting for a
#: camera process that never comes (exit 6: it gave up)
CELL_ARM = ("armsm pick --perception bus (0.5 s)",
            [ARMSM, "pick", "--bus", "inproc://bench", "--hal", "fake://", "--perception", "bus",
             "--max-time", "0.5"])


def timed(argv: list[str], tree: Path | None, codes: tuple[int, ...] = (0,)) -> tuple[float, str]:
    """Wall time (s) of one process (on the source in ``tree``, if given), and its stdout;
    an exit code not in ``codes`` stops the benchmark."""
    env = dict(os.environ)
    if tree is not None:
        env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(tree), env.get("PYTHONPATH")]))
    t0 = time.perf_counter()
    done = subprocess.run(argv, env=env, cwd=tree or ROOT, stdout=subprocess.PIPE,
                          stderr=subprocess.DEVNULL, text=True, check=False)
    wall = time.perf_counter() - t0
    if done.returncode not in codes:
        raise SystemExit(f"{' '.join(argv)} exited with {done.returncode}")
    return wall, done.stdout


def spread(values: list[float], scale: float = 1.0, fmt: str = "{:.0f}") -> str:
    """``median (min-max)`` of ``values`` times ``scale``."""
    m, lo, hi = (f(values) * scale for f in (statistics.median, min, max))
    return f"{fmt.format(m)} ({fmt.format(lo)}-{fmt.format(hi)})"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rounds", type=int, default=15, help="rounds of the short processes")
    ap.add_argument("--pick-rounds", type=int, default=5, help="rounds of the pick runs")
    ap.add_argument("--before", type=Path, help="also run the armsm processes on this source")
    ap.add_argument("--seed", type=int, default=1, help="seed of the shuffled order")
    args = ap.parse_args()
    rng = random.Random(args.seed)
    trees: list[tuple[str, Path | None]] = [("", None)]
    if args.before:
        trees.append((" [before]", args.before.resolve()))

    short = [(name, argv, None) for name, argv in REFERENCE]
    short += [(name + label, argv, tree) for label, tree in trees for name, argv in QUICK]
    for _, argv, tree in short if args.rounds else []:  # warm the page and bytecode caches
        timed(argv, tree)
    walls: dict[str, list[float]] = {name: [] for name, _, _ in short}
    ratios: dict[str, list[float]] = {name: [] for name, _, _ in short}
    for _ in range(args.rounds):
        order = list(short)
        rng.shuffle(order)
        this = {name: timed(argv, tree)[0] for name, argv, tree in order}
        for name, wall in this.items():
            walls[name].append(wall)
            ratios[name].append(wall / this[CLICK])

    runs = [(name + label, argv, tree) for name, argv in (PICK, CELL_ARM)
            for label, tree in trees]
    totals: dict[str, list[float]] = {name: [] for name, _, _ in runs}
    loops: dict[str, list[float]] = {name: [] for name, _, _ in runs}
    for _ in range(args.pick_rounds):
        order = list(runs)
        rng.shuffle(order)
        for name, argv, tree in order:
            wall, out = timed(argv, tree, (0, 6))
            totals[name].append(wall)
            loops[name].append(json.loads(out.strip().splitlines()[-1])["wall_s"])

    print(f"python {sys.version.split()[0]}, {os.cpu_count()} CPUs; {args.rounds} rounds "
          f"(pick: {args.pick_rounds}), interleaved; median (min-max) across the rounds"
          + (f"; [before]: {args.before}" if args.before else ""))
    if args.rounds:
        print()
        print(f"{'process':<46} {'wall ms':>18} {'x import click':>18}  target")
        for name, _, _ in short:
            goal = "<= 2.0x" if name.startswith("armsm") else ""
            print(f"{name:<46} {spread(walls[name], 1e3):>18} "
                  f"{spread(ratios[name], fmt='{:.2f}'):>18}  {goal}")
    if args.pick_rounds:
        print()
        print(f"{'run':<46} {'total s':>17} {'run loop s':>17} {'total - loop s':>17} "
              f"{'total / loop':>17}  target")
        for name, _, _ in runs:
            total, loop = totals[name], loops[name]
            print(f"{name:<46} {spread(total, fmt='{:.2f}'):>17} "
                  f"{spread(loop, fmt='{:.2f}'):>17} "
                  f"{spread([t - w for t, w in zip(total, loop)], fmt='{:.2f}'):>17} "
                  f"{spread([t / w for t, w in zip(total, loop)], fmt='{:.2f}'):>17}  "
                  f"{'<= 1.5x' if name == PICK[0] else ''}")


if __name__ == "__main__":
    main()
