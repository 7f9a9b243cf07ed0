"""The arm calibrates the camera: the solver on synthetic projections, the simulator that hides
the truth (end-effector tag, arm repeatability), and ``armsm calibrate arm`` in the closed loop,
scored against the simulator's truth only after calibrating; then ``armsm pick`` on the result."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import yaml
from click.testing import CliRunner

import armsm.armcal
from armsm.armcal import ArmCalConfig, run_arm_calibration
from armsm.sim import SCENES, bricks_on_their_tags
from calib.armcal import (
    ArmCalibrationError,
    EffectorOffset,
    PlannedPose,
    PoseSample,
    calibrate_with_arm,
    check_arm_calibration,
    effector_tag_corners,
    identify_effector_tag,
    locate_table_tags,
    plan_poses,
    solve_camera,
)
from calib.files import CameraModel, save_camera
from calib.table import ProjectiveCalibration, load_table
from hal.fake import FakeArm
from hal.simworld import EffectorTag, existing_world, forget_worlds, world_from_file
from vision.render import PinholeCamera, overhead_pose
from vision.tags import tag_corners

SCENE = SCENES / "armcal.yaml"
OFFSET = EffectorOffset(22.0, 3.0, 4.0, 90.0)  # as in armcal.yaml (used only to score)
#: the poses of the closed-loop tests: 3 x 3 points, two heights, two wrist angles (36 poses)
QUICK = ArmCalConfig(grid=(3, 3), wrist_deg=(-60.0, 60.0))
QUICK_ARGS = ["--grid", "3x3", "--angles", "-60,60"]
DROP = {"red": 3, "black": 2, "white": 1}


def rotation_error_deg(r_a: np.ndarray, r_b: np.ndarray) -> float:
    c = (np.trace(np.asarray(r_a).T @ np.asarray(r_b)) - 1.0) / 2.0
    return math.degrees(math.acos(max(-1.0, min(1.0, c))))


def model_of(cam: PinholeCamera) -> CameraModel:
    """The intrinsics a user would have from ``armsm calibrate camera`` (no pose)."""
    return CameraModel(cam.K, np.asarray(cam.dist, float), cam.width, cam.height)


# ---------------------------------------------------------------------------------------------
# The solver on synthetic projections
# ---------------------------------------------------------------------------------------------
def synthetic(tilt: float = 15.0, seed: int = 0):
    arm = FakeArm()
    plan = [p for p in plan_poses(grid=(3, 3), wrist_deg=(-60, 0, 60))
            if arm.kin.reachable(*p.target)]
    r, t = overhead_pose((230, 0, -60), 620, tilt_deg=tilt, tilt_axis_deg=160, roll_deg=7)
    cam = PinholeCamera(610, 605, 322.0, 241.0, 640, 480,
                        dist=(-0.12, 0.03, 0.001, -0.0005, 0.0)).with_pose(r, t)
    return np.array([p.target for p in plan]), cam, np.random.default_rng(seed)


def test_solver_recovers_camera_and_offset_from_exact_projections():
    poses, cam, _ = synthetic()
    uv = cam.project(effector_tag_corners(poses, OFFSET, 30.0).reshape(-1, 3)).reshape(-1, 4, 2)
    sol = solve_camera(poses, uv, model_of(cam), 30.0, dz_mm=OFFSET.dz_mm)
    assert np.linalg.norm(sol.t_wc - cam.t_wc) < 1e-6
    assert rotation_error_deg(sol.R_wc, cam.R_wc) < 1e-6
    o = sol.offset
    assert (o.dx_mm, o.dy_mm, o.yaw_deg) == pytest.approx((22.0, 3.0, 90.0), abs=1e-6)
    assert sol.inliers.all() and np.max(sol.residual_px) < 1e-6
    assert np.max(sol.error_mm) < 1e-6


def test_solver_with_arm_and_pixel_noise_and_outliers():
    poses, cam, rng = synthetic(tilt=20.0, seed=3)
    physical = poses.copy()
    v = rng.normal(size=(len(poses), 3))  # the Magician's 0.2 mm, uniform in the ball
    physical[:, :3] += v / np.linalg.norm(v, axis=1, keepdims=True) * 0.2 * rng.random(
        (len(poses), 1)) ** (1 / 3)
    uv = cam.project(effector_tag_corners(physical, OFFSET, 30.0).reshape(-1, 3))
    uv = uv.reshape(-1, 4, 2) + rng.normal(0.0, 0.1, (len(poses), 4, 2))
    bad = [3, 17, 30]
    uv[bad[0]] += 12.0  # a mis-detection, a bumped card, a wrong corner
    uv[bad[1], :, 0] -= 6.0
    uv[bad[2], 2] += (25.0, -10.0)
    sol = solve_camera(poses, uv, model_of(cam), 30.0, dz_mm=OFFSET.dz_mm)
    assert sorted(np.flatnonzero(~sol.inliers).tolist()) == bad
    assert np.linalg.norm(sol.t_wc - cam.t_wc) < 1.0
    assert rotation_error_deg(sol.R_wc, cam.R_wc) < 0.1
    assert abs(sol.offset.dx_mm - 22.0) < 0.1 and abs(sol.offset.dy_mm - 3.0) < 0.1
    assert abs(sol.offset.yaw_deg - 90.0) < 0.2
    assert np.max(sol.error_mm[sol.inliers]) < 0.6  # the arm's 0.2 mm plus the pixel noise


def test_the_tag_height_is_not_seen_by_the_camera():
    """Camera height and the tag's height on the end effector trade one for one: a ``dz`` 2 mm
    off gives the same image fit, the camera 2 mm off — so dz is given, not solved."""
    poses, cam, _ = synthetic()
    uv = cam.project(effector_tag_corners(poses, OFFSET, 30.0).reshape(-1, 3)).reshape(-1, 4, 2)
    sol = solve_camera(poses, uv, model_of(cam), 30.0, dz_mm=OFFSET.dz_mm + 2.0)
    assert np.max(sol.residual_px) < 1e-6
    assert sol.t_wc - cam.t_wc == pytest.approx([0.0, 0.0, 2.0], abs=1e-6)


def test_one_wrist_angle_cannot_tell_the_offset_from_the_camera():
    poses, cam, _ = synthetic()
    poses = np.unique(poses[:, :3], axis=0)
    poses = np.hstack([poses, np.zeros((len(poses), 1))])  # r = 0 everywhere
    uv = cam.project(effector_tag_corners(poses, OFFSET, 30.0).reshape(-1, 3)).reshape(-1, 4, 2)
    table = cam.project(tag_corners(300, 50, 10, 30, -60))
    samples = [PoseSample(f"P{i}", tuple(poses[i]), {9: uv[i], 1: table})
               for i in range(len(poses))]
    res = calibrate_with_arm(samples, model_of(cam), (640, 480), tag_id=9, tag_dz_mm=4.0,
                             table_z_touch_mm=-60.0)
    assert len(res.kept) == len(samples) >= 8
    with pytest.raises(ArmCalibrationError, match="wrist angles r span 0 degrees"):
        check_arm_calibration(res, 1.0)


def test_table_tags_are_located_on_the_touched_plane():
    _, cam, rng = synthetic()
    truth = {1: (270.0, 100.0, 5.0), 2: (290.0, 0.0, -30.0), 5: (160.0, -120.0, 120.0)}
    obs = {tid: [cam.project(tag_corners(x, y, yaw, 25.0, -60.0))
                 + rng.normal(0, 0.05, (4, 2)) for _ in range(5)]
           for tid, (x, y, yaw) in truth.items()}
    obs[7] = obs[1][:2]  # seen in 2 frames only: left out
    fit = locate_table_tags(obs, model_of(cam), cam.R_wc, cam.t_wc, 25.0, table_z_mm=-60.0)
    assert [t.id for t in fit.tags] == [1, 2, 5] and fit.table_z_mm == -60.0
    for t in fit.tags:
        x, y, yaw = truth[t.id]
        assert math.hypot(t.x_mm - x, t.y_mm - y) < 0.1 and abs(t.yaw_deg - yaw) < 0.3


def test_plan_poses_cover_the_grid_at_every_height_and_wrist_angle():
    plan = plan_poses((180, 280, -120, 120), (3, 2), (0, 50), (-60, 0, 60))
    assert len(plan) == 3 * 2 * 2 * 3
    assert {p.z for p in plan} == {0.0, 50.0} and len({p.name for p in plan}) == len(plan)
    for p in plan:
        j4 = p.r - math.degrees(math.atan2(p.y, p.x))
        assert min(abs(j4 - a) for a in (-60, 0, 60)) < 1e-9
    for a, b in zip(plan, plan[1:]):  # neighbours: rows back and forth, heights in turn
        assert sum(u != v for u, v in zip(a.target[:3], b.target[:3])) <= 1, (a, b)


def test_the_effector_tag_is_the_one_that_moves():
    fixed = np.array([[10, 10], [20, 10], [20, 20], [10, 20]], float)
    samples = [PoseSample(f"P{i}", (200, 0, 0, 0), {3: fixed, 9: fixed + 40 * i})
               for i in range(4)]
    assert identify_effector_tag(samples) == 9
    with pytest.raises(ArmCalibrationError, match="give --tag-id"):
        identify_effector_tag([PoseSample("P1", (200, 0, 0, 0), {3: fixed})])


# ---------------------------------------------------------------------------------------------
# The simulator hides the truth
# ---------------------------------------------------------------------------------------------
def test_sim_arm_misses_its_targets_by_its_repeatability_and_reports_the_targets():
    world = world_from_file(SCENE)
    arm, rng = world.arm, np.random.default_rng(5)
    misses = []
    for _ in range(25):
        target = (rng.uniform(180, 270), rng.uniform(-100, 100), rng.uniform(0, 50),
                  rng.uniform(-60, 60))
        arm.wait(arm.move_to(*target))
        p = arm.pose()
        assert (p.x, p.y, p.z, p.r) == pytest.approx(target, abs=1e-9)  # what it says
        misses.append(math.dist(arm.tool_pose()[:3], target[:3]))  # where it is
    assert max(misses) <= 0.2 + 1e-9 and np.median(misses) > 0.05
    card = world.camera.read().truth["tags"][-1]
    x, y, z, yaw = EffectorTag(9, 30.0, (22.0, 3.0, 4.0), 90.0).pose_at(*arm.tool_pose())
    assert card["id"] == 9 and card["world"] == pytest.approx([x, y, z], abs=1e-9)
    assert card["yaw_deg"] == pytest.approx(yaw)
    world.detach_effector_tag()
    assert 9 not in [t["id"] for t in world.camera.read().truth["tags"]]


def test_a_bad_effector_tag_in_a_scene_is_one_clear_error(tmp_path):
    import hal
    from hal.errors import UriError

    doc = yaml.safe_load(SCENE.read_text())
    doc["effector_tag"] = {"size_mm": 30, "offset_mm": [1, 2]}
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump(doc))
    with pytest.raises(UriError, match="effector_tag must be a mapping with an 'id'"):
        hal.open_arm(f"sim://{bad}")
    doc["effector_tag"] = {"id": 9, "offset_mm": [1, 2]}
    bad.write_text(yaml.safe_dump(doc))
    with pytest.raises(UriError, match=r"offset_mm must be \[dx, dy, dz\]"):
        world_from_file(bad)


def test_nothing_visited_is_nothing_to_calibrate_from():
    _, cam, _ = synthetic()
    with pytest.raises(ArmCalibrationError, match="no pose was visited"):
        calibrate_with_arm([], model_of(cam), (640, 480))


def test_scenes_without_the_new_keys_are_unchanged():
    world = world_from_file(SCENES / "table.yaml")
    assert world.effector_tag is None and world.repeatability_mm == 0.0
    arm = world.arm
    arm.wait(arm.move_to(230, 40, 10, 15))
    assert arm.tool_pose() == pytest.approx(tuple(arm.kin.forward(arm.joints())), abs=1e-12)


# ---------------------------------------------------------------------------------------------
# The closed loop
# ---------------------------------------------------------------------------------------------
def write_intrinsics(path: Path, scene: Path) -> Path:
    save_camera(path, model_of(world_from_file(scene).camera_model))
    return path


def calibrate_cli(*args):
    from cli.main import cli

    return CliRunner().invoke(cli, ["calibrate", "arm", *map(str, args)])


@pytest.mark.slow
def test_cli_calibrates_with_the_arm_and_pick_places_the_bricks(tmp_path):
    forget_worlds()
    try:
        k = write_intrinsics(tmp_path / "camera.yaml", SCENE)
        out = tmp_path / "table.yaml"
        uri = f"sim://{SCENE}"
        # the touch: the tool point resting on the table, read 0.2 mm off
        r = calibrate_cli("--hal", uri, "--camera", uri, "--intrinsics", k, "-o", out,
                          "--tag-dz", 4, "--table-z", -59.8, *QUICK_ARGS)
        assert r.exit_code == 0, r.output + r.stderr
        progress = [x for x in r.stderr.splitlines() if x.startswith("[")]
        assert len(progress) == 36 and progress[-1].startswith("[36/36] P36 at (")
        assert all(x.endswith(", 9") for x in progress)  # the tag that moved was always seen
        assert f"wrote {out}" in r.stdout and "P01:" in r.stdout
        world = existing_world(str(SCENE))  # scored only now
        cal = load_table(out)
        assert isinstance(cal, ProjectiveCalibration) and cal.maps_heights
        assert np.linalg.norm(cal.t_wc - world.camera_model.t_wc) < 1.0
        assert rotation_error_deg(cal.R_wc, world.camera_model.R_wc) < 0.1
        report = yaml.safe_load(out.read_text())["arm_calibration"]
        dx, dy, dz = report["effector_tag"]["offset_mm"]
        assert abs(dx - 22.0) < 0.1 and abs(dy - 3.0) < 0.1 and dz == 4.0
        assert abs(report["effector_tag"]["yaw_deg"] - 90.0) < 0.2
        assert report["not_seen"] == [] and len(report["poses"]) == 36
        truth = {t.id: t for t in world.scene.tags}
        assert sorted(cal.layout.tags) == sorted(truth)
        for t in cal.layout.tags.values():
            assert math.hypot(t.x_mm - truth[t.id].x_mm, t.y_mm - truth[t.id].y_mm) < 1.0
        assert abs(cal.table_z_mm - world.scene.table_z_mm) < 0.5
        world.detach_effector_tag()  # the person takes the card off the gripper
        from cli.main import cli

        p = CliRunner().invoke(cli, ["pick", "--hal", uri, "--camera", uri, "--table", out,
                                     "--go"])
        assert p.exit_code == 0, p.output + p.stderr
        assert bricks_on_their_tags(world, DROP, tol_mm=3.0) == 3
    finally:
        forget_worlds()


@pytest.mark.slow
def test_closed_loop_at_20_degrees_tilt(tmp_path):
    doc = yaml.safe_load(SCENE.read_text())
    doc["camera"]["pose"]["overhead"].update(tilt_deg=20.0, tilt_axis_deg=180.0)
    doc["seed"] = 4
    scene = tmp_path / "tilted.yaml"
    scene.write_text(yaml.safe_dump(doc))
    world = world_from_file(scene)
    cm = world.camera_model
    intrinsics = CameraModel(cm.K, np.asarray(cm.dist, float), cm.width, cm.height)
    machine, run = run_arm_calibration(world.arm, world.camera, QUICK)
    assert run.ok and len(machine.samples) == 36 and not machine.skipped
    res = calibrate_with_arm(machine.samples, intrinsics, machine.image_size, tag_dz_mm=4.0,
                             table_z_touch_mm=-60.2)
    check_arm_calibration(res, 1.0)
    cal = res.calibration
    assert res.tag_id == 9 and res.not_seen == [] and res.outliers == []
    assert np.linalg.norm(cal.t_wc - cm.t_wc) < 1.0
    assert rotation_error_deg(cal.R_wc, cm.R_wc) < 0.1
    o = res.camera.offset
    assert abs(o.dx_mm - 22.0) < 0.1 and abs(o.dy_mm - 3.0) < 0.1 and abs(o.yaw_deg - 90) < 0.2
    for t in res.table.tags:
        g = next(g for g in world.scene.tags if g.id == t.id)
        assert math.hypot(t.x_mm - g.x_mm, t.y_mm - g.y_mm) < 1.0
    # without the touch, the tags' sizes disagree on the table height at this tilt: refused
    no_touch = calibrate_with_arm(machine.samples, intrinsics, machine.image_size,
                                  tag_dz_mm=4.0)
    with pytest.raises(ArmCalibrationError, match="touch the table"):
        check_arm_calibration(no_touch, 1.0)


@pytest.mark.slow
def test_refused_above_the_residual_bound_writes_nothing(tmp_path):
    forget_worlds()
    try:
        k = write_intrinsics(tmp_path / "camera.yaml", SCENE)
        out = tmp_path / "table.yaml"
        out.write_text("the old calibration\n")
        uri = f"sim://{SCENE}"
        r = calibrate_cli("--hal", uri, "--camera", uri, "--intrinsics", k, "-o", out,
                          "--table-z", -60, "--grid", "2x2", "--max-residual-mm", 0.05)
        assert r.exit_code == 1, r.output
        (line,) = [x for x in r.stderr.splitlines() if x.startswith("armsm:")]
        assert "refused: residual" in line and "exceeds 0.05 mm" in line
        assert out.read_text() == "the old calibration\n"
        assert sorted(tmp_path.iterdir()) == sorted([tmp_path / "camera.yaml", out])
    finally:
        forget_worlds()


def test_bad_bounds_are_refused_before_the_arm_moves(tmp_path):
    forget_worlds()
    k = write_intrinsics(tmp_path / "camera.yaml", SCENE)
    uri = f"sim://{SCENE}"
    for bad in (["--max-residual-mm", "nan"], ["--max-residual-mm", "-1"],
                ["--heights", "0"], ["--table-z", "inf"]):
        r = calibrate_cli("--hal", uri, "--camera", uri, "--intrinsics", k, "-o",
                          tmp_path / "t.yaml", *bad)
        assert r.exit_code == 2, (bad, r.output)
        assert existing_world(str(SCENE)) is None  # nothing was opened
    assert not (tmp_path / "t.yaml").exists()


def test_ctrl_c_stops_the_arm_and_writes_nothing(tmp_path, monkeypatch):
    forget_worlds()
    try:
        k = write_intrinsics(tmp_path / "camera.yaml", SCENE)
        out = tmp_path / "table.yaml"
        uri = f"sim://{SCENE}"
        seen = []

        def interrupt(sample, tag_id):
            seen.append(sample.name)
            if len(seen) == 2:
                raise KeyboardInterrupt
            return sample.name

        monkeypatch.setattr(armsm.armcal, "describe", interrupt)
        r = calibrate_cli("--hal", uri, "--camera", uri, "--intrinsics", k, "-o", out)
        assert r.exit_code == 130, r.output
        assert "interrupted: the arm was halted" in r.stderr
        assert not out.exists()
        names = [c.name for c in existing_world(str(SCENE)).arm.commands]
        assert names.count("move_to") == 2 and names[-1] == "stop"
    finally:
        forget_worlds()


def test_ctrl_c_in_the_library_halts_the_arm_under_the_run_loop():
    world = world_from_file(SCENE)

    def on_pose(sample, i, n):
        if i == 3:
            raise KeyboardInterrupt

    machine, run = run_arm_calibration(world.arm, world.camera, QUICK, on_pose=on_pose)
    assert run.reason == "interrupted" and not run.ok and machine.state == "stopped"
    assert len(machine.samples) == 3 and world.arm.commands[-1].name == "stop"


def test_an_unreachable_pose_is_skipped_before_anything_is_sent():
    world = world_from_file(SCENE)
    poses = [PlannedPose("A", 200, 0, 0, 0), PlannedPose("FAR", 400, 0, 0, 0),
             PlannedPose("B", 230, 50, 40, 30), PlannedPose("LOW", 20, 0, -150, 0)]
    machine, run = run_arm_calibration(world.arm, world.camera, ArmCalConfig(poses=poses))
    assert run.ok, run
    assert [name for name, _ in machine.skipped] == ["FAR", "LOW"]
    assert "too far" in machine.skipped[0][1]
    assert [s.name for s in machine.samples] == ["A", "B"]
    moves = [c.args[:4] for c in world.arm.commands if c.name == "move_to"]
    assert moves[:2] == [(200, 0, 0, 0), (230, 50, 40, 30)] and len(moves) == 3  # + back
    assert {c.name for c in world.arm.commands} <= {"pose", "move_to"}
    assert [s["name"] for s in run.skipped] == ["FAR", "LOW"]


def test_the_bundled_scene_and_its_intrinsics_agree():
    from calib.files import load_camera

    shipped = load_camera(SCENES / "armcal.camera.yaml")
    cm = world_from_file(SCENE).camera_model
    assert np.allclose(shipped.camera_matrix, cm.K) and np.allclose(shipped.distortion, cm.dist)
    assert (shipped.width, shipped.height) == (cm.width, cm.height)
