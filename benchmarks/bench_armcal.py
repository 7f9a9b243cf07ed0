"""The arm calibrates the camera (``armsm calibrate arm``) on the closed-loop simulator, scored
against the simulator's truth only after calibrating.

    python benchmarks/bench_armcal.py [--seeds 5] [--tables 100] [--table-poses 3x2x2]

The scene is the bundled ``armsm/scenes/armcal.yaml`` (the seed's table: 5 tags of 30 mm, the
camera 600 mm above it, f = 600 px, 640x480, image noise sigma 2, blur 0.6 px; a 30 mm tag on
the end effector at (22, 3, 4) mm, yaw 90 deg; the arm's repeatability 0.2 mm), with the camera
tilted 0/10/20 degrees (towards -x) and each seed drawing new image noise and arm errors.

(1) Camera pose and tag offset vs truth at each tilt, over ``--seeds`` runs of the default pose
set (4 x 3 points, heights 0 and 50 mm, wrist -60/0/60 deg: 72 poses); the tag's height dz and
the table touch given exactly (images cannot tell dz; see ``calib.armcal``); beside them, how
far from the table each table tag's own height (from its size alone) is: the reason for the
touch. (2) Tags located with those calibrations: the 5 layout tags the arm made, and 15 more
test tags (random yaw within +-20 deg) on a grid, rendered through the same camera and located
from their detected centres (``pixel_to_table``). (3) Pick and place on ``--tables`` random
tables (camera tilt uniform in 0-``--max-tilt`` deg, default 10: beyond ~16 deg the pick
machine's brick blobs take in the bricks' sides and it skips or misplaces bricks with any
layout, the exact one included; drop tags 1-3 moved up to +-15 mm and turned up to +-20 deg;
tags 0 and 4 moved up to +-15 mm; bricks at random places and yaws): the arm calibrates
(``--table-poses`` NXxNYxANGLES at heights 0 and 50 mm; dz given 0.5 mm off at most, the touch
0.3 mm off at most), the card is taken off, ``armsm pick``'s machine runs one cycle; the share
of bricks that end within 3 mm of their drop tag — beside the same tables calibrated from one
image (``calibrate_table``) with a ruler-measured layout whose tags are off by up to +-2 mm in x
and y, and with the exact layout. Targets (issue 13) printed
beside the figures. Prints measured figures only.
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402
import yaml  # noqa: E402

from armsm.armcal import ArmCalConfig, run_arm_calibration  # noqa: E402
from armsm.pick import PickAndPlace  # noqa: E402
from armsm.run import run as run_loop  # noqa: E402
from armsm.sim import SCENES, bricks_on_their_tags  # noqa: E402
from calib.armcal import calibrate_with_arm, check_arm_calibration  # noqa: E402
from calib.files import CameraModel  # noqa: E402
from calib.table import Layout, LayoutTag, calibrate_table  # noqa: E402
from hal.simworld import world_from_file  # noqa: E402
from vision.detect import DetectorConfig, TagDetector  # noqa: E402
from vision.render import Scene, Tag, render  # noqa: E402

SCENE = SCENES / "armcal.yaml"
DROP = {"red": 3, "black": 2, "white": 1}
GRID = [(x, y) for x in (190, 235, 280) for y in (-100, -50, 0, 50, 100)]
DZ = 4.0  # the card's tag face above the tool point, as armcal.yaml has it


def scene_file(tmp: Path, name: str, tilt: float, seed: int, tags=None, bricks=None) -> Path:
    doc = yaml.safe_load(SCENE.read_text())
    doc["camera"]["pose"]["overhead"].update(tilt_deg=float(tilt), tilt_axis_deg=180.0)
    doc["seed"] = int(seed)
    if tags is not None:
        doc["tags"] = tags
    if bricks is not None:
        doc["bricks"] = bricks
    path = tmp / f"{name}.yaml"
    path.write_text(yaml.safe_dump(doc))
    return path


def intrinsics(world) -> CameraModel:
    cm = world.camera_model
    return CameraModel(cm.K, np.asarray(cm.dist, float), cm.width, cm.height)


def rotation_error_deg(a: np.ndarray, b: np.ndarray) -> float:
    c = (np.trace(np.asarray(a).T @ np.asarray(b)) - 1.0) / 2.0
    return math.degrees(math.acos(max(-1.0, min(1.0, c))))


def arm_calibrate(world, config: ArmCalConfig, dz: float, touch: float):
    machine, result = run_arm_calibration(world.arm, world.camera, config)
    if not result.ok:
        raise RuntimeError(f"the calibration run did not finish: {result.reason}")
    res = calibrate_with_arm(machine.samples, intrinsics(world), machine.image_size,
                             tag_dz_mm=dz, table_z_touch_mm=touch)
    check_arm_calibration(res, 1.0)
    return res


def test_tag_errors(world, cal, rng, det) -> list[float]:
    """Errors (mm) of 15 test tags on the table located with ``cal`` (rendered through the
    world's camera, detected, ``pixel_to_table``)."""
    tags = [Tag(20 + i, x, y, float(rng.uniform(-20, 20)), 30.0) for i, (x, y) in
            enumerate(GRID)]
    img, truth, _ = render(Scene(tags=tags, table_z_mm=world.scene.table_z_mm),
                           world.camera_model, world.effects, supersample=world.supersample,
                           rng=rng)
    where = {g["id"]: g["world"] for g in truth["tags"]}
    out = []
    for d in det.detect(img):
        if d.id in where:
            (x, y), = cal.pixel_to_table([d.center])
            out.append(math.hypot(x - where[d.id][0], y - where[d.id][1]))
    if len(out) < len(GRID):
        print(f"  ({len(GRID) - len(out)} test tags not detected)")
    return out


def accuracy(tmp: Path, seeds: int) -> None:
    det = TagDetector(ArmCalConfig().detector)
    print(f"(1) camera pose and tag offset vs truth, {seeds} runs per tilt, 72 poses each "
          "(targets: position <= 1 mm, rotation <= 0.1 deg):")
    print(f"{'tilt':>5} | {'position mm':>13} | {'rotation deg':>15} | {'offset dx,dy mm':>15} | "
          f"{'offset yaw deg':>14} | {'pose rms mm':>11} | {'table z from sizes':>18} | "
          f"{'wall s':>6}")
    located = {}
    for tilt in (0.0, 10.0, 20.0):
        pos, rot, off, yaw, rms, wall, lay, test, own = [], [], [], [], [], [], [], [], []
        for seed in range(seeds):
            world = world_from_file(scene_file(tmp, f"acc{tilt:.0f}_{seed}", tilt, 100 + seed))
            t0 = time.perf_counter()
            res = arm_calibrate(world, ArmCalConfig(), DZ, world.scene.table_z_mm)
            wall.append(time.perf_counter() - t0)
            cal, cm = res.calibration, world.camera_model
            pos.append(float(np.linalg.norm(cal.t_wc - cm.t_wc)))
            rot.append(rotation_error_deg(cal.R_wc, cm.R_wc))
            o = res.camera.offset
            off.append(math.hypot(o.dx_mm - 22.0, o.dy_mm - 3.0))
            yaw.append(abs(o.yaw_deg - 90.0))
            rms.append(res.rms_mm)
            own += [t.own_z_mm - world.scene.table_z_mm for t in res.table.tags]
            truth = {t.id: t for t in world.scene.tags}
            lay += [math.hypot(t.x_mm - truth[t.id].x_mm, t.y_mm - truth[t.id].y_mm)
                    for t in res.table.tags]
            test += test_tag_errors(world, cal, np.random.default_rng(seed), det)
        located[tilt] = (lay, test)
        print(f"{tilt:5.0f} | {min(pos):5.2f} - {max(pos):5.2f} | {min(rot):6.3f} - {max(rot):6.3f}"
              f" | {min(off):5.3f} - {max(off):5.3f} | {min(yaw):5.3f} - {max(yaw):5.3f} | "
              f"{min(rms):4.2f} - {max(rms):4.2f} | {min(own):+7.1f} - {max(own):+5.1f} | "
              f"{np.mean(wall):6.1f}")
    print("(2) tags located with the arm-made calibrations, mean / max mm "
          "(targets: mean <= 0.5, max <= 1.5):")
    for tilt, (lay, test) in located.items():
        print(f"  tilt {tilt:2.0f}: the 5 layout tags it made {np.mean(lay):5.2f} / "
              f"{np.max(lay):5.2f} ({len(lay)} tags); 15 test tags {np.mean(test):5.2f} / "
              f"{np.max(test):5.2f} ({len(test)} tags)")


def random_table(rng: np.random.Generator) -> tuple[list[dict], list[dict]]:
    doc = yaml.safe_load(SCENE.read_text())
    tags = []
    for t in doc["tags"]:
        tags.append({**t, "x_mm": t["x_mm"] + float(rng.uniform(-15, 15)),
                     "y_mm": t["y_mm"] + float(rng.uniform(-15, 15)),
                     "yaw_deg": float(rng.uniform(-20, 20)) if t["id"] in (1, 2, 3) else 0.0})
    bricks: list[dict] = []
    for color in ("red", "white", "black"):
        while True:
            x, y = rng.uniform(165, 245), rng.uniform(-70, 70)
            if all(math.hypot(x - b["x_mm"], y - b["y_mm"]) > 45 for b in bricks) and all(
                    math.hypot(x - t["x_mm"], y - t["y_mm"]) > 55 for t in tags):
                break
        bricks.append({"color": color, "x_mm": float(x), "y_mm": float(y),
                       "yaw_deg": float(rng.uniform(0, 180))})
    return tags, bricks


def pick_errors(world, table) -> tuple[list[float], int]:
    m = PickAndPlace(world.arm, table, clock=world.clock)
    m.semaphore("green")
    run_loop(m, world.camera, until="cycle", max_time=20000 / world.fps)
    tags = {t.id: t for t in world.scene.tags}
    errors = [math.hypot(b.x_mm - tags[DROP[b.color]].x_mm, b.y_mm - tags[DROP[b.color]].y_mm)
              for b in world.scene.bricks]
    return errors, bricks_on_their_tags(world, DROP, 3.0)


def one_table(k: int, tmp: str, grid: tuple[int, int], angles: tuple[float, ...],
              max_tilt: float) -> dict:
    """Table ``k`` of (3): its bricks' errors with the arm-made, the ruler-measured and the
    exact layout, and the arm calibration's wall time (or why it was refused)."""
    det = TagDetector(DetectorConfig(quad_decimate=1.0))
    rng = np.random.default_rng(1000 + k)
    tilt = float(rng.uniform(0, max_tilt))
    tags, bricks = random_table(rng)
    path = scene_file(Path(tmp), f"table{k}", tilt, 1000 + k, tags, bricks)
    out: dict = {"tilt": tilt}
    world = world_from_file(path)
    t1 = time.perf_counter()
    try:
        res = arm_calibrate(world, ArmCalConfig(grid=grid, wrist_deg=angles),
                            DZ + float(rng.uniform(-0.5, 0.5)),
                            world.scene.table_z_mm + float(rng.uniform(-0.3, 0.3)))
    except Exception as exc:  # a refusal is a result: counted, the bricks not placed
        out["refused"] = f"table {k}: {exc}"
        out["arm"] = ([math.inf] * 3, 0)
    else:
        out["cal_s"] = time.perf_counter() - t1
        world.detach_effector_tag()  # the person takes the card off
        out["arm"] = pick_errors(world, res.calibration)
    lay = Layout({t["id"]: LayoutTag(t["id"], t["x_mm"] + float(rng.uniform(-2, 2)),
                                     t["y_mm"] + float(rng.uniform(-2, 2)), t["yaw_deg"],
                                     t["size_mm"]) for t in tags}, table_z_mm=-60.0)
    for name, layout in (("ruler", lay), ("exact", None)):
        world = world_from_file(path)
        world.detach_effector_tag()
        if layout is None:  # the truth, as ``armsm.sim.calibrate_world`` takes it
            layout = Layout({t["id"]: LayoutTag(t["id"], t["x_mm"], t["y_mm"], t["yaw_deg"],
                                                t["size_mm"]) for t in tags}, table_z_mm=-60.0)
        frame = world.camera.read()
        cal = calibrate_table(det.detect(frame.image), layout, frame.size,
                              camera=intrinsics(world), max_residual_mm=math.inf)
        out[name] = pick_errors(world, cal)
    return out


def picking(tmp: Path, tables: int, grid: tuple[int, int], angles: tuple[float, ...],
            jobs: int, max_tilt: float) -> None:
    t0 = time.perf_counter()
    args = [(k, str(tmp), grid, angles, max_tilt) for k in range(tables)]
    if jobs > 1:
        from multiprocessing import get_context

        with get_context("fork").Pool(jobs) as pool:
            results = pool.starmap(one_table, args)
    else:
        results = [one_table(*a) for a in args]
    wall = time.perf_counter() - t0
    n = 3 * tables
    poses = grid[0] * grid[1] * 2 * len(angles)
    cal_wall = [r["cal_s"] for r in results if "cal_s" in r]
    print(f"(3) pick and place on {tables} random tables (camera tilt 0-{max_tilt:g} deg), {n} "
          f"bricks ({wall:.0f} s wall, "
          f"{jobs} process(es); each arm calibration {poses} poses, "
          f"{np.mean(cal_wall) if cal_wall else math.nan:.1f} s wall) "
          "[target: >= 99 % within 3 mm]:")
    for name, what in (("arm", "layout made by the arm (nobody measured it)"),
                       ("ruler", "ruler-measured layout, tags off by up to +-2 mm"),
                       ("exact", "exact layout (the simulator's truth), for reference")):
        errs = [e for r in results for e in r[name][0]]
        ok = sum(r[name][1] for r in results)
        fin = [e for e in errs if math.isfinite(e)]
        print(f"  {what}: {ok}/{n} = {100 * ok / n:.1f} % within 3 mm; placement error mean "
              f"{np.mean(fin):.2f} mm, max {np.max(fin):.2f} mm")
    refused = [r["refused"] for r in results if "refused" in r]
    print(f"  arm calibrations refused: {len(refused)}")
    for line in refused:
        print(f"    {line}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=5, help="runs per tilt in (1) and (2)")
    ap.add_argument("--tables", type=int, default=100, help="random tables in (3)")
    ap.add_argument("--jobs", type=int, default=1, help="processes for (3)")
    ap.add_argument("--max-tilt", type=float, default=10.0, help="camera tilt range of (3), deg")
    ap.add_argument("--table-poses", default="3x2x2",
                    help="the arm calibration of (3): NXxNYxANGLES (angles -60 and 60; 3: also 0)")
    args = ap.parse_args()
    nx, ny, na = (int(v) for v in args.table_poses.split("x"))
    angles = {1: (0.0,), 2: (-60.0, 60.0), 3: (-60.0, 0.0, 60.0)}[na]
    with tempfile.TemporaryDirectory() as tmp:
        if args.seeds > 0:
            accuracy(Path(tmp), args.seeds)
        if args.tables > 0:
            picking(Path(tmp), args.tables, (nx, ny), angles, args.jobs, args.max_tilt)


if __name__ == "__main__":
    main()
