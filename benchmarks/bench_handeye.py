"""The DOFBOT's wrist camera calibrates itself (``armsm calibrate hand-eye``), scored against the
simulator's hidden hand-eye transform only after calibrating.

    python benchmarks/bench_handeye.py [--seeds 5] [--synthetic 40] [--views 80] [--frames 1]

(1) Rendered closed loop: ``hal.simtrack.calibration_world`` (a 40 mm tag on a 50 mm block 260
mm in front of the base; image noise sigma 3 grey levels, blur 0.5 px; servo repeatability 0.03
deg per servo, a fresh error at every posture, about 0.2 mm at the gripping point) with a
hidden true hand-eye: seed 0 the world's default (the seed's numbers turned by 2.7 deg and moved
by 5.4 mm), every other seed one drawn at random within +-3 deg (each axis) and +-5 mm of the
seed's numbers. The machine (``armsm.handeye``) finds the tag, plans ``--views`` views around it
with the seed's numbers, visits them (``--frames`` frames each, the real detector on rendered
images) and ``calib.handeye.solve_hand_eye`` solves; the error vs the truth is printed per seed
and as ranges, beside the seed's numbers' own error.
(2) Synthetic: the same planned views, the tag's corners projected exactly (no rendering) with
Gaussian corner noise 0.2 px, at servo repeatabilities 0, 0.03 and 0.06 deg, ``--synthetic``
runs each: the error's median and its worst.
Target (issue 13): DOFBOT hand-eye within 1 mm / 0.2 deg. Prints measured figures only.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from armsm.handeye import HandEyeConfig, run_hand_eye  # noqa: E402
from calib.handeye import (  # noqa: E402
    HandEyeView,
    hand_eye_error,
    plan_views,
    solve_hand_eye,
    tag_object_points,
)
from hal.camerainfo import CameraModel  # noqa: E402
from hal.dofbot.kinematics import DofbotKinematics, hand_eye_matrix  # noqa: E402
from hal.simtrack import (  # noqa: E402
    CALIB_BLOCK,
    SIM_TRUE_HAND_EYE_RPY_DEG,
    SIM_TRUE_HAND_EYE_T_MM,
    calibration_world,
    true_hand_eye,
)

TARGET_MM, TARGET_DEG = 1.0, 0.2


def truth_for(seed: int) -> np.ndarray:
    """Seed 0: the world's default hidden hand-eye; others: random near the seed's numbers."""
    if seed == 0:
        return true_hand_eye()
    rng = np.random.default_rng(1000 + seed)
    rpy = np.array([-90.0, 0.0, 0.0]) + rng.uniform(-3.0, 3.0, 3)
    t = np.array(hand_eye_matrix()[:3, 3]) + rng.uniform(-5.0, 5.0, 3)
    return true_hand_eye(tuple(rpy), tuple(t))


def model_of(world) -> CameraModel:
    c = world.camera_model
    return CameraModel(np.array([[c.fx, 0.0, c.cx], [0.0, c.fy, c.cy], [0.0, 0.0, 1.0]]),
                       np.zeros(5), c.width, c.height)


def span(values) -> str:
    return f"{min(values):.3f} .. {max(values):.3f} (median {float(np.median(values)):.3f})"


def rendered(seeds: int, views: int, frames: int) -> None:
    print(f"(1) rendered closed loop: {views} planned views, {frames} frames each, "
          f"repeatability 0.03 deg/servo, image noise 3")
    print("  seed  views  rms px  error mm  error deg   seed's numbers: mm    deg    s")
    errs_t, errs_r = [], []
    for seed in range(seeds):
        truth = truth_for(seed)
        world = calibration_world(seed, hand_eye=truth)
        model = model_of(world)
        t0 = time.perf_counter()
        cfg = HandEyeConfig(model, CALIB_BLOCK["tag_mm"], count=views, frames_per_view=frames)
        machine, result = run_hand_eye(world.arm, world.camera, cfg)
        if not result.ok or machine.failure:
            print(f"  {seed:4d}  run failed: {result.reason} {machine.failure}")
            continue
        res = solve_hand_eye(machine.views, model, CALIB_BLOCK["tag_mm"], kin=machine.kin,
                             max_rms_px=2.0)
        wall = time.perf_counter() - t0
        dt, dr = hand_eye_error(res.hand_eye, truth)
        st, sr = hand_eye_error(hand_eye_matrix(), truth)
        errs_t.append(dt)
        errs_r.append(dr)
        print(f"  {seed:4d}  {len(res.kept):2d}/{len(res.views):2d}  {res.rms_px:6.3f}  "
              f"{dt:8.3f}  {dr:9.3f}   {st:19.2f}  {sr:5.2f}  {wall:5.1f}")
    if errs_t:
        print(f"  translation error mm: {span(errs_t)}   target <= {TARGET_MM:g}")
        print(f"  rotation error deg:   {span(errs_r)}   target <= {TARGET_DEG:g}")
        ok = sum(t <= TARGET_MM and r <= TARGET_DEG for t, r in zip(errs_t, errs_r))
        print(f"  within both targets: {ok} of {len(errs_t)} seeds")


def synthetic(runs: int, views: int) -> None:
    print(f"(2) synthetic: {views} planned views, corner noise 0.2 px, {runs} runs each")
    kin = DofbotKinematics()
    model = CameraModel(np.array([[477.574, 0.0, 319.382], [0.0, 477.557, 238.641],
                                  [0.0, 0.0, 1.0]]), np.zeros(5), 640, 480)
    tag_mm = CALIB_BLOCK["tag_mm"]
    tag = np.array([CALIB_BLOCK["x"], CALIB_BLOCK["y"], CALIB_BLOCK["size_mm"]])
    planned = plan_views(tag, hand_eye_matrix(), model, tag_size_mm=tag_mm, count=views)
    obj = tag_object_points(tag_mm) + tag
    k = model.camera_matrix
    truth = true_hand_eye(SIM_TRUE_HAND_EYE_RPY_DEG, SIM_TRUE_HAND_EYE_T_MM)
    print("  repeat deg   error mm: median  worst   error deg: median  worst   solve ms")
    for sigma in (0.0, 0.03, 0.06):
        et, er, ms = [], [], []
        for run in range(runs):
            rng = np.random.default_rng(run)
            seen = []
            for v in planned:
                q = np.array(v.joints)
                q[:4] += rng.normal(0.0, sigma, 4)
                cam = kin.camera_matrix(q, truth)
                pc = (obj - cam[:3, 3]) @ cam[:3, :3]
                uv = pc[:, :2] / pc[:, 2:] * [k[0, 0], k[1, 1]] + [k[0, 2], k[1, 2]]
                seen.append(HandEyeView(v.name, v.joints, uv + rng.normal(0.0, 0.2, (4, 2))))
            t0 = time.perf_counter()
            res = solve_hand_eye(seen, model, tag_mm, max_rms_px=math.inf)
            ms.append(1000 * (time.perf_counter() - t0))
            dt, dr = hand_eye_error(res.hand_eye, truth)
            et.append(dt)
            er.append(dr)
        print(f"  {sigma:10.2f}   {np.median(et):15.3f}  {max(et):5.3f}   "
              f"{np.median(er):16.3f}  {max(er):5.3f}   {np.median(ms):8.0f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=5, help="rendered runs (seeds 0..N-1)")
    ap.add_argument("--synthetic", type=int, default=40, help="synthetic runs per noise level")
    ap.add_argument("--views", type=int, default=80, help="views planned")
    ap.add_argument("--frames", type=int, default=1, help="frames per view (rendered)")
    a = ap.parse_args()
    if a.seeds > 0:
        rendered(a.seeds, a.views, a.frames)
    if a.synthetic > 0:
        synthetic(a.synthetic, a.views)


if __name__ == "__main__":
    main()
