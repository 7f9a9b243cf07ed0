"""Locating a frame's tags and bricks with a table calibration: one mapping call per frame
against one per point.

    python benchmarks/bench_locate.py [--runs 5] [--frames 200]

The bundled seed scene's projective calibration (camera pose and intrinsics: each call
undistorts with OpenCV and intersects the viewing rays with the plane). A frame holds T tags
(centre + 4 corners each) and B bricks (centre + 4 box corners each); ``calib.locate``'s
``locate_tracks`` and ``locate_bricks`` (what ``armsm.perceive`` runs per frame) map all of a
kind's pixels in one ``pixel_to_table`` call, beside mapping each centre, corner set and box
with its own call as they did before (``pixel_to_table`` per centre, ``yaw_deg`` per tag, one
call per box). Time per frame and per point mapped; ranges over interleaved runs. Prints
measured figures only.
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import time
from pathlib import Path
from types import SimpleNamespace

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from armsm.sim import BUNDLED_SCENE, calibrate_world  # noqa: E402
from calib.locate import Located, locate_bricks, locate_tracks  # noqa: E402
from hal.simworld import world_from_file  # noqa: E402

BRICK_MM = 15.0


def frame_objects(tags: int, bricks: int, seed: int = 0):
    rng = np.random.default_rng(seed)

    def square(c, half):
        a = rng.uniform(0, 2 * math.pi)
        return np.array([(c[0] + half * math.cos(a + q * math.pi / 2),
                          c[1] + half * math.sin(a + q * math.pi / 2)) for q in range(4)])

    centres = rng.uniform((80, 60), (560, 420), (tags + bricks, 2))
    t = [SimpleNamespace(id=i, center=tuple(centres[i])) for i in range(tags)]
    corners = {i: square(centres[i], 12.0) for i in range(tags)}
    b = [SimpleNamespace(color="red", center=tuple(c), box=square(c, 20.0))
         for c in centres[tags:]]
    return t, corners, b


def one_call_per_point(cal, tracks, corners, bricks) -> list[Located]:
    """The way ``calib.locate`` mapped before: a call per centre, per tag's corners, per box."""
    out = []
    for t in tracks:
        (x, y), = cal.pixel_to_table([t.center])
        out.append(Located("tag", float(x), float(y), cal.table_z_mm,
                           cal.yaw_deg(corners[t.id]), *t.center, id=t.id))
    for b in bricks:
        (x, y), = cal.pixel_to_table([b.center], BRICK_MM)
        box = cal.pixel_to_table(b.box, BRICK_MM)
        e1, e2 = box[1] - box[0], box[2] - box[1]
        n1, n2 = float(np.hypot(*e1)), float(np.hypot(*e2))
        edge = e1 if n1 >= n2 else e2
        out.append(Located("brick", float(x), float(y), cal.table_z_mm + BRICK_MM,
                           math.degrees(math.atan2(edge[1], edge[0])) % 180.0, *b.center,
                           color=b.color, length_mm=max(n1, n2), width_mm=min(n1, n2)))
    return out


def batched(cal, tracks, corners, bricks) -> list[Located]:
    return locate_tracks(cal, tracks, corners) + locate_bricks(cal, bricks, BRICK_MM)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--frames", type=int, default=200, help="frames timed per run and size")
    args = ap.parse_args()
    cal = calibrate_world(world_from_file(BUNDLED_SCENE))
    sizes = [(3, 3), (6, 3), (20, 10)]
    res: dict[tuple, list[float]] = {}
    worst = 0.0
    for r in range(args.runs):
        for tags, bricks in sizes:
            objs = frame_objects(tags, bricks, seed=r)
            a, b = one_call_per_point(cal, *objs), batched(cal, *objs)
            worst = max([worst] + [max(abs(p.x_mm - q.x_mm), abs(p.y_mm - q.y_mm))
                                   for p, q in zip(a, b, strict=True)])
            ways = [("per point", one_call_per_point), ("batched", batched)]
            for name, fn in ways if r % 2 == 0 else ways[::-1]:
                times = []
                for _ in range(args.frames):
                    t0 = time.perf_counter()
                    fn(cal, *objs)
                    times.append(time.perf_counter() - t0)
                res.setdefault((tags, bricks, name), []).append(statistics.median(times))
    print(f"locating one frame (projective calibration with the camera pose), median of "
          f"{args.frames} frames per run, range over {args.runs} interleaved runs:")
    for tags, bricks in sizes:
        points = 5 * (tags + bricks)
        for name in ("per point", "batched"):
            v = sorted(res[(tags, bricks, name)])
            print(f"  {tags:2d} tags + {bricks:2d} bricks ({points:3d} points) {name:9s} "
                  f"{v[0] * 1e3:7.3f} - {v[-1] * 1e3:7.3f} ms per frame, "
                  f"{v[0] / points * 1e6:6.1f} - {v[-1] / points * 1e6:6.1f} us per point")
    print(f"  largest difference between the two: {worst:.1e} mm")


if __name__ == "__main__":
    main()
