"""The closed-loop simulator's per-frame cost beside the machine step it feeds.

    python benchmarks/bench_simworld.py [--runs 5]

One pick-and-place cycle on the bundled seed scene per run (``hal.simworld``, the fake
Magician, a ``ManualClock``): each frame's ``WorldCamera.read()`` (the world's state taken for
the frame; its image and ground truth are made only when looked at, as the machines look only
while perceiving) and the ``PickAndPlace.step`` after it, timed apart, split by whether the arm
holds a brick (the frames that must place the held brick under the tool). Beside them, the same
reads with the frame's scene made at once (what a read cost before frames were lazy), and, for
scale, making one frame's ground truth and rendering one image. Medians per run; ranges over
interleaved runs. Prints measured figures only.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from armsm.pick import PickAndPlace  # noqa: E402
from armsm.sim import BUNDLED_SCENE, calibrate_world  # noqa: E402
from hal.simworld import world_from_file  # noqa: E402


def one_cycle(eager: bool) -> dict[str, list[float]]:
    """Per-frame times (s) of one cycle: ``read``/``step`` while holding a brick or not."""
    world = world_from_file(BUNDLED_SCENE)
    m = PickAndPlace(world.arm, calibrate_world(world), clock=world.clock)
    m.semaphore("green")
    out: dict[str, list[float]] = {}
    while m.steps < 20000 and not m.cycles:
        t0 = time.perf_counter()
        frame = world.camera.read()
        if eager:
            _ = frame.scene  # the scene made at once, as every read did before
        t1 = time.perf_counter()
        if m.state == "perceiving":
            _ = frame.image
        held = "holding" if world.arm.held is not None else "empty"
        t2 = time.perf_counter()
        m.step(frame)
        t3 = time.perf_counter()
        if m.state.startswith("executing"):
            out.setdefault(f"read {held}", []).append(t1 - t0)
            out.setdefault(f"step {held}", []).append(t3 - t2)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=5)
    args = ap.parse_args()
    res: dict[str, list[float]] = {}
    for r in range(args.runs):
        for eager in (False, True) if r % 2 == 0 else (True, False):
            for k, v in one_cycle(eager).items():
                if eager and k.startswith("read"):
                    res.setdefault(k + " (scene made at once)", []).append(statistics.median(v))
                elif not eager:
                    res.setdefault(k, []).append(statistics.median(v))
    world = world_from_file(BUNDLED_SCENE)
    truth, image = [], []
    for _ in range(args.runs):
        f = world.camera.read()
        t0 = time.perf_counter()
        _ = f.truth
        t1 = time.perf_counter()
        _ = f.image
        image.append(time.perf_counter() - t1)
        truth.append(t1 - t0)
    res["ground truth of a frame (on access)"] = truth
    res[f"rendering a {world.camera_model.width}x{world.camera_model.height} frame "
        "(on access)"] = image
    print(f"simulator per-frame cost while executing, median per run, range over {args.runs} "
          "interleaved runs:")
    order = ["read empty", "step empty", "read holding", "step holding",
             "read empty (scene made at once)", "read holding (scene made at once)"]
    for k in order + [k for k in res if k not in order]:
        if k in res:
            v = sorted(res[k])
            print(f"  {k:44s} {v[0] * 1e6:9.1f} - {v[-1] * 1e6:9.1f} us")


if __name__ == "__main__":
    main()
