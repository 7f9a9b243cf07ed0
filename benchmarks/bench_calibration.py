"""Table calibration accuracy: the seed method vs the projective method on rendered scenes.

    python benchmarks/bench_calibration.py [--scenes 5]

640x480, f = 600 px, camera 650 mm above the table looking at its centre, tilted 0/10/20 degrees
about the arm's y axis (image axes stay aligned with the arm's, as the seed's setup requires),
with and without lens distortion (k1 = -0.25, k2 = 0.08, p1 = 0.001, p2 = -0.001). Layout: tags
0 (origin) and 4 (reference, x = 150, y = -150) as in the seed, plus two more known tags; 15 test
tags (30 mm, random yaw within +-20 deg) on a grid are located from their detected centres and
compared with the renderer's exact positions. Detector: quad_decimate 1.0, refine_edges on,
image noise sigma 2 grey levels. "projective + K" is given the true intrinsics (distortion
corrected); plain "projective" and "seed" see raw pixels. Prints measured figures only.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from calib.files import CameraModel  # noqa: E402
from calib.table import calibrate_table, layout_from_dict  # noqa: E402
from vision.detect import DetectorConfig, TagDetector  # noqa: E402
from vision.render import Effects, PinholeCamera, Scene, Tag, overhead_pose, render  # noqa: E402

LAYOUT = layout_from_dict({
    "tag_size_mm": 30, "origin": 0, "reference": 4, "table_z_mm": -60,
    "tags": [{"id": 0, "x_mm": 150, "y_mm": 150}, {"id": 4, "x_mm": 150, "y_mm": -150},
             {"id": 1, "x_mm": 330, "y_mm": 150}, {"id": 2, "x_mm": 330, "y_mm": -150}],
})
DIST = (-0.25, 0.08, 0.001, -0.001, 0.0)
GRID = [(x, y) for x in (190, 245, 300) for y in (-100, -50, 0, 50, 100)]


def errors(tilt: float, dist: tuple, method: str, with_k: bool, scenes: int,
           det: TagDetector) -> list[float]:
    out = []
    for seed in range(scenes):
        rng = np.random.default_rng(seed)
        r, t = overhead_pose((240, 0, -60), 650, tilt_deg=tilt, tilt_axis_deg=180)
        cam = PinholeCamera(600, 600, 319.5, 239.5, 640, 480, dist=dist).with_pose(r, t)
        tags = [Tag(i, g.x_mm, g.y_mm, g.yaw_deg, g.size_mm) for i, g in LAYOUT.tags.items()]
        tags += [Tag(10 + k, x, y, float(rng.uniform(-20, 20)), 30.0)
                 for k, (x, y) in enumerate(GRID)]
        img, truth, _ = render(Scene(tags=tags, table_z_mm=-60), cam, Effects(noise_sigma=2),
                               rng=rng)
        dets = det.detect(img)
        model = CameraModel(cam.K, np.asarray(dist, float), 640, 480) if with_k else None
        cal = calibrate_table(dets, LAYOUT, (640, 480), method=method, camera=model,
                              max_residual_mm=math.inf)
        world = {g["id"]: g["world"] for g in truth["tags"]}
        for d in dets:
            if d.id >= 10:
                (x, y), = cal.pixel_to_table([d.center])
                out.append(math.hypot(x - world[d.id][0], y - world[d.id][1]))
        missing = len(GRID) - sum(1 for d in dets if d.id >= 10)
        if missing:
            print(f"  (tilt {tilt}, seed {seed}: {missing} test tags not detected)")
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", type=int, default=5, help="rendered scenes per condition")
    args = ap.parse_args()
    det = TagDetector(DetectorConfig(quad_decimate=1.0))
    print(f"localisation error of 15 test tags x {args.scenes} scenes, mm (mean / max)")
    print(f"{'tilt':>5} {'distortion':>10} | {'seed':>13} | {'projective':>13} | "
          f"{'projective + K':>14}")
    for tilt in (0.0, 10.0, 20.0):
        for dist, name in (((0, 0, 0, 0, 0), "none"), (DIST, "k1 -0.25")):
            cells = []
            for method, with_k in (("seed", False), ("projective", False), ("projective", True)):
                e = errors(tilt, dist, method, with_k, args.scenes, det)
                cells.append(f"{np.mean(e):5.2f} / {np.max(e):5.2f}")
            print(f"{tilt:5.0f} {name:>10} | {cells[0]:>13} | {cells[1]:>13} | {cells[2]:>14}")


if __name__ == "__main__":
    main()
