"""The DOFBOT's wrist camera calibrates itself: the hand-eye solver on synthetic projections with
servo repeatability and corner noise, its refusals, the simulator that hides the true hand-eye,
``armsm calibrate hand-eye`` end to end on it (scored against the hidden truth only after
calibrating), the file's round trip and validation, and ``armsm track --hand-eye``."""

from __future__ import annotations

import math

import numpy as np
import pytest
import yaml
from click.testing import CliRunner

import armsm.handeye
from armsm.grasp import locate
from armsm.handeye import HandEyeConfig, run_hand_eye
from armsm.trackconfig import sim_config
from calib.handeye import (
    HandEyeError,
    HandEyeView,
    hand_eye_error,
    load_hand_eye,
    plan_views,
    rotation_spread_deg,
    save_hand_eye,
    solve_hand_eye,
    tag_object_points,
)
from hal.camerainfo import CameraModel
from hal.dofbot.kinematics import DofbotKinematics, hand_eye_matrix
from hal.simtrack import CALIB_BLOCK, calibration_world, true_hand_eye

KIN = DofbotKinematics()
MODEL = CameraModel(np.array([[477.574, 0.0, 319.382], [0.0, 477.557, 238.641], [0.0, 0.0, 1.0]]),
                    np.zeros(5), 640, 480)
TAG_MM = CALIB_BLOCK["tag_mm"]
TAG = np.array([CALIB_BLOCK["x"], CALIB_BLOCK["y"], CALIB_BLOCK["size_mm"]])
TRUTH = true_hand_eye()
SEED = hand_eye_matrix()


def synthetic(views, truth=TRUTH, repeat_deg=0.03, px=0.2, seed=0, model=MODEL):
    """The tag's corners seen from each planned view through ``truth``, with the servos off by
    ``repeat_deg`` (hidden: the views report the commanded angles) and corner noise ``px``."""
    rng = np.random.default_rng(seed)
    obj = tag_object_points(TAG_MM) + TAG
    out = []
    for v in views:
        q = np.array(v.joints)
        q[:4] += rng.normal(0.0, repeat_deg, 4)
        cam = KIN.camera_matrix(q, truth)
        pc = (obj - cam[:3, 3]) @ cam[:3, :3]
        uv = model.project(pc) + rng.normal(0.0, px, (4, 2))
        out.append(HandEyeView(v.name, v.joints, uv))
    return out


@pytest.fixture(scope="module")
def planned():
    return plan_views(TAG, SEED, MODEL, tag_size_mm=TAG_MM, count=80)


# -- the maths -------------------------------------------------------------------------------
def test_planned_views_see_the_tag_turn_about_two_axes_and_are_reachable(planned):
    assert len(planned) == 80
    hands = [KIN.camera_matrix(v.joints, np.eye(4)) for v in planned]
    big, second = rotation_spread_deg(hands)
    assert second > 5.0 and big > second
    for v in planned:
        KIN.limits.check(v.joints[:5])
        cam = KIN.camera_matrix(v.joints, SEED)
        pc = (tag_object_points(TAG_MM) + TAG - cam[:3, 3]) @ cam[:3, :3]
        uv = MODEL.project(pc)
        assert pc[:, 2].min() > 100 and uv.min() > 0 and uv[:, 0].max() < 640 and \
            uv[:, 1].max() < 480


def test_exact_projections_give_the_truth(planned):
    res = solve_hand_eye(synthetic(planned, repeat_deg=0.0, px=0.0), MODEL, TAG_MM)
    dt, dr = hand_eye_error(res.hand_eye, TRUTH)
    assert dt < 1e-3 and dr < 1e-4 and res.rms_px < 1e-3
    tag = res.tag_in_arm
    assert np.allclose(tag[:3, 3], TAG, atol=1e-3) and abs(tag[2, 2] - 1.0) < 1e-9


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_noisy_views_give_the_truth_within_1_mm_and_0_2_deg(planned, seed):
    """Servo repeatability 0.03 deg (~0.2 mm at the gripping point) and 0.2 px corner noise."""
    res = solve_hand_eye(synthetic(planned, seed=seed), MODEL, TAG_MM, max_rms_px=2.0)
    dt, dr = hand_eye_error(res.hand_eye, TRUTH)
    assert dt < 1.0 and dr < 0.2, (dt, dr)
    before = hand_eye_error(SEED, TRUTH)
    assert before[0] > 5 and before[1] > 2.5  # the seed's numbers are far off
    assert 0 < res.sigma_t_mm < 2 and 0 < res.sigma_r_deg < 0.5


def test_a_distorted_camera_is_undistorted_before_solving(planned):
    model = CameraModel(MODEL.camera_matrix, np.array([-0.25, 0.08, 0.001, -0.001, 0.0]),
                        640, 480)
    res = solve_hand_eye(synthetic(planned, repeat_deg=0.0, px=0.0, model=model), model, TAG_MM)
    assert hand_eye_error(res.hand_eye, TRUTH)[0] < 1e-2
    wrong = solve_hand_eye(synthetic(planned, repeat_deg=0.0, px=0.0, model=model), MODEL,
                           TAG_MM, max_rms_px=math.inf)
    assert wrong.rms_px > 1.0  # the same corners read as undistorted do not fit


def test_outlier_views_are_left_out_and_named(planned):
    views = synthetic(planned, seed=4)
    for i in (5, 30):
        views[i].corners = views[i].corners + np.array([25.0, -18.0])  # a wrong joint read-back
    views[50].corners = None
    res = solve_hand_eye(views, MODEL, TAG_MM, max_rms_px=2.0)
    assert res.outliers == [planned[5].name, planned[30].name]
    assert res.not_seen == [planned[50].name]
    dt, dr = hand_eye_error(res.hand_eye, TRUTH)
    assert dt < 1.0 and dr < 0.2
    bad = {v.name: v for v in res.views}[planned[5].name]
    assert not bad.inlier and bad.rms_px > 10 and bad.rms_mm > 3


def test_rotation_about_one_axis_only_is_refused(planned):
    """Only the base turning (servos 2-4 fixed): every rotation is about the base's axis."""
    from calib.handeye import PlannedView

    q = planned[0].joints
    views = [PlannedView(f"v{i}", (q[0] + d, *q[1:])) for i, d in enumerate(range(-6, 7, 1))]
    with pytest.raises(HandEyeError, match="too little rotation diversity"):
        solve_hand_eye(synthetic(views), MODEL, TAG_MM)


def test_too_few_views_and_a_bad_fit_are_refused(planned):
    with pytest.raises(HandEyeError, match="seen in 5 of 80 views"):
        views = synthetic(planned)
        for v in views[5:]:
            v.corners = None
        solve_hand_eye(views, MODEL, TAG_MM)
    with pytest.raises(HandEyeError, match=r"px RMS, more than 0\.1 px"):
        solve_hand_eye(synthetic(planned), MODEL, TAG_MM, max_rms_px=0.1)
    with pytest.raises(HandEyeError, match="equidistant"):
        fish = CameraModel(MODEL.camera_matrix, np.zeros(4), 640, 480,
                           distortion_model="equidistant")
        solve_hand_eye(synthetic(planned), fish, TAG_MM)


# -- the file --------------------------------------------------------------------------------
def test_the_file_round_trips_and_bad_files_are_refused(planned, tmp_path):
    res = solve_hand_eye(synthetic(planned), MODEL, TAG_MM, max_rms_px=2.0)
    path = tmp_path / "he.yaml"
    save_hand_eye(path, res)
    back = load_hand_eye(path)
    assert np.abs(back - res.hand_eye).max() < 1e-5
    doc = yaml.safe_load(path.read_text())
    assert doc["fit"]["kept"] == 80 and doc["tag_in_arm"]["size_mm"] == TAG_MM

    def bad(change, match):
        d = yaml.safe_load(path.read_text())
        change(d)
        p = tmp_path / "bad.yaml"
        p.write_text(yaml.safe_dump(d))
        with pytest.raises(HandEyeError, match=match):
            load_hand_eye(p)

    bad(lambda d: d.update(kind="camera"), "kind is 'camera'")
    bad(lambda d: d.update(version=9), "version 9")
    bad(lambda d: d.pop("t_mm"), "no 't_mm'")
    bad(lambda d: d.update(rotation=[[1, 0, 0], [0, 1, 0], [0, 0, 2]]), "not a rotation")
    bad(lambda d: d.update(rotation=[[1, 0, 0], [0, 1, 0], [0, 0, -1]]), "not a rotation")
    bad(lambda d: d.update(t_mm=[0, 0, ".nan"]), "numbers|finite")
    bad(lambda d: d.update(t_mm=[0, 900, 0]), "more than 500 mm")
    bad(lambda d: d.update(rotation=[[1, 0], [0, 1]]), "3 x 3")
    (tmp_path / "x.yaml").write_text("{: [")
    with pytest.raises(HandEyeError, match="not YAML"):
        load_hand_eye(tmp_path / "x.yaml")
    with pytest.raises(HandEyeError, match="cannot read"):
        load_hand_eye(tmp_path / "none.yaml")


def test_track_locates_with_the_files_hand_eye_in_place_of_the_seeds(planned, tmp_path):
    """A tag seen through the true camera: the seed's numbers put it several mm off, the
    calibrated file's within a millimetre."""
    res = solve_hand_eye(synthetic(planned), MODEL, TAG_MM, max_rms_px=2.0)
    save_hand_eye(tmp_path / "he.yaml", res)
    seed_cfg = sim_config()
    cfg = seed_cfg.with_hand_eye(load_hand_eye(tmp_path / "he.yaml"))
    assert np.allclose(cfg.hand_eye(), res.hand_eye, atol=1e-5)
    assert np.allclose(seed_cfg.hand_eye(), SEED)
    errs_seed, errs_cal = [], []
    for v in planned[::8]:
        cam = KIN.camera_matrix(v.joints, TRUTH)
        pc = (TAG - cam[:3, 3]) @ cam[:3, :3]
        px = MODEL.project(pc[None])[0]
        for c, errs in ((seed_cfg, errs_seed), (cfg, errs_cal)):
            g = locate(c, KIN, v.joints, px, float(pc[2]))
            errs.append(math.dist(g.arm_mm, TAG))
    assert max(errs_cal) < 1.5 and min(errs_seed) > 4.0, (errs_cal, errs_seed)
    from armsm.track import TrackAndGrasp
    from hal.simtrack import TrackWorld

    w = TrackWorld()
    m = TrackAndGrasp(w.arm, cfg, clock=w.clock)
    assert np.allclose(m.wrist_camera.hand_eye, res.hand_eye, atol=1e-5)


def test_a_track_config_file_takes_a_hand_eye_rotation_and_refuses_one_that_is_not():
    from armsm.config import ConfigError, track_config_from_dict

    with pytest.raises(ConfigError, match="hand_eye_rotation"):
        sim_config(hand_eye_rotation=(1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 3.0))
    with pytest.raises(ConfigError, match="hand_eye_rotation"):
        track_config_from_dict({"hand_eye_rotation": [1, 0, 0, 0, 1, 0]}, "c.yaml", True)
    c = track_config_from_dict({"hand_eye_rotation": [1, 0, 0, 0, 0, 1, 0, -1, 0],
                                "hand_eye_t_mm": [1, 2, 3]}, "c.yaml", True)
    assert np.allclose(c.hand_eye(), hand_eye_matrix(-90.0, (1, 2, 3)))


# -- the simulator and the machine -----------------------------------------------------------
def test_the_calibration_world_hides_its_truth_and_lands_off_by_its_repeatability():
    w = calibration_world(1, repeat_sigma_deg=0.5)
    assert hand_eye_error(w.hand_eye, SEED)[0] > 5
    q = (90.0, 80.0, 30.0, 20.0, 90.0, 30.0)
    offs = []
    for _ in range(6):
        w.arm.move_joints(q)
        w.clock.advance(5.0)
        offs.append(np.subtract(w.true_angles(), w.arm.joints()))
        w.arm.move_joints((90.0, 90.0, 30.0, 20.0, 90.0, 30.0))
        w.clock.advance(5.0)
    offs = np.array(offs)
    assert np.allclose(w.arm.joints()[:4], (90.0, 90.0, 30.0, 20.0))  # read-back: commanded
    assert 0.1 < offs[:, :4].std() < 1.5 and np.all(offs[:, 4:] == 0)
    assert len({tuple(o) for o in offs}) == 6  # a fresh error at every arrival


def model_of(world) -> CameraModel:
    c = world.camera_model
    return CameraModel(np.array([[c.fx, 0.0, c.cx], [0.0, c.fy, c.cy], [0.0, 0.0, 1.0]]),
                       np.zeros(5), c.width, c.height)


@pytest.mark.slow
def test_the_machine_calibrates_on_rendered_frames():
    w = calibration_world(2)
    cfg = HandEyeConfig(model_of(w), TAG_MM, count=30, frames_per_view=1, settle_s=0.3)
    seen = []
    machine, result = run_hand_eye(w.arm, w.camera, cfg,
                                   on_view=lambda v, i, n: seen.append((v.name, i, n)))
    assert result.ok and machine.state == "done" and not machine.failure
    assert len(machine.views) == 30 and seen[-1][1:] == (30, 30)
    assert math.dist(machine.tag_xyz_mm, TAG) < 20  # located with the seed's numbers
    assert np.allclose(w.arm.joints()[:5], (90.0, 75.0, 20.0, 20.0, 90.0))  # back at start
    res = solve_hand_eye(machine.views, model_of(w), TAG_MM, max_rms_px=2.0)
    dt, dr = hand_eye_error(res.hand_eye, w.hand_eye)
    assert dt < 1.5 and dr < 0.3, (dt, dr)  # 30 views: a little looser than the 80 default


def test_no_tag_in_view_ends_with_a_reason_and_moves_nothing():
    from hal.simtrack import Block

    w = calibration_world(0, block=Block(x=400.0, y=-300.0))
    machine, result = run_hand_eye(w.arm, w.camera, HandEyeConfig(model_of(w), TAG_MM,
                                                                  locate_frames=3))
    assert machine.failure == "one calibration tag (exactly one) is not in view at the start " \
                              "posture"
    assert not machine.views and machine.state == "done"
    assert all(c.name != "move_joints" or c.args[:5] == (90.0, 75.0, 20.0, 20.0, 90.0)
               for c in w.arm.commands)


def test_ctrl_c_in_the_library_halts_the_arm_under_the_run_loop():
    w = calibration_world(0)

    def on_view(view, i, n):
        if i == 2:
            raise KeyboardInterrupt

    machine, run = run_hand_eye(w.arm, w.camera, HandEyeConfig(model_of(w), TAG_MM, count=10,
                                                               frames_per_view=1),
                                on_view=on_view)
    assert run.reason == "interrupted" and not run.ok and machine.state == "stopped"
    assert len(machine.views) == 2 and w.arm.commands[-1].name == "stop"


def test_an_unreachable_view_is_skipped_with_the_arms_reason():
    from calib.handeye import PlannedView

    w = calibration_world(0)
    views = [PlannedView("ok", (90.0, 80.0, 20.0, 20.0, 90.0, 30.0)),
             PlannedView("far", (90.0, 80.0, 200.0, 20.0, 90.0, 30.0))]
    skipped = []
    machine, run = run_hand_eye(w.arm, w.camera,
                                HandEyeConfig(model_of(w), TAG_MM, views=views,
                                              frames_per_view=1),
                                on_skip=lambda v, why: skipped.append(v.name))
    assert run.ok and skipped == ["far"] and machine.skipped[0][0] == "far"
    assert "servo 3" in machine.skipped[0][1]
    assert [v.name for v in machine.views] == ["ok"]
    assert not any(c.name == "move_joints" and c.args[2] == 200.0 for c in w.arm.commands)


# -- the command -----------------------------------------------------------------------------
def hand_eye_cli(*args):
    from cli.main import cli

    return CliRunner().invoke(cli, ["calibrate", "hand-eye", *map(str, args)])


@pytest.mark.slow
def test_cli_calibrates_on_the_simulator_and_track_reads_the_file(tmp_path):
    out = tmp_path / "handeye.yaml"
    r = hand_eye_cli("-o", out, "--views", 24, "--frames", 1, "--settle", 0.2,
                     "--sim-seed", 3)
    assert r.exit_code == 0, r.output
    assert f"wrote {out}" in r.stdout and "[24/24] view24" in r.stderr
    assert "views: 24 kept" in r.stdout
    x = load_hand_eye(out)
    dt, dr = hand_eye_error(x, true_hand_eye())
    assert dt < 2.0 and dr < 0.4, (dt, dr)  # 24 views, one frame each: the quick run
    from cli.main import cli

    t = CliRunner().invoke(cli, ["track", "--hand-eye", str(out), "--max-time", "20"])
    assert t.exit_code in (0, 6), t.output  # ran with the file (6: no grasp in time)
    (tmp_path / "bad.yaml").write_text("kind: nope\n")
    t = CliRunner().invoke(cli, ["track", "--hand-eye", str(tmp_path / "bad.yaml")])
    assert t.exit_code == 1 and "kind is 'nope'" in t.output and "Traceback" not in t.output


def test_cli_refusal_writes_nothing(tmp_path):
    out = tmp_path / "handeye.yaml"
    out.write_text("old\n")
    r = hand_eye_cli("-o", out, "--views", 10, "--frames", 1, "--max-rms-px", 0.01)
    assert r.exit_code == 1, r.output
    assert "more than 0.01 px" in r.output and "Traceback" not in r.output
    assert out.read_text() == "old\n"


def test_cli_usage_errors_move_nothing(tmp_path):
    r = hand_eye_cli("--hal", "fake://dofbot", "-o", tmp_path / "h.yaml")
    assert r.exit_code == 2 and "give both --hal and --camera" in r.output
    r = hand_eye_cli("--hal", "fake://dofbot", "--camera", "fake://", "-o", tmp_path / "h.yaml")
    assert r.exit_code == 2 and "--intrinsics and --tag-size" in r.output
    r = hand_eye_cli("-o", tmp_path / "h.yaml", "--views", 3)
    assert r.exit_code == 2
    r = hand_eye_cli("-o", tmp_path / "no" / "h.yaml")
    assert r.exit_code == 1 and "does not exist" in r.output
    assert not (tmp_path / "h.yaml").exists()


def test_a_magician_is_refused_before_anything_moves(tmp_path):
    k = tmp_path / "camera.yaml"
    from calib.files import save_camera

    save_camera(k, MODEL)
    from armsm.sim import SCENES
    from hal.simworld import existing_world, forget_worlds

    uri = f"sim://{SCENES / 'armcal.yaml'}"
    forget_worlds()
    try:
        r = hand_eye_cli("--hal", uri, "--camera", uri, "--intrinsics", k, "--tag-size", 40,
                         "-o", tmp_path / "h.yaml")
        assert r.exit_code == 1 and "needs a DOFBOT" in r.output, r.output
        assert not (tmp_path / "h.yaml").exists()
        world = existing_world(str(SCENES / "armcal.yaml"))
        assert world is None or not any(c.name.startswith("move") for c in world.arm.commands)
    finally:
        forget_worlds()


def test_cli_ctrl_c_halts_the_arm_and_writes_nothing(tmp_path, monkeypatch):
    import hal.simtrack

    worlds = []
    make = hal.simtrack.calibration_world

    def recording(*a, **k):
        worlds.append(make(*a, **k))
        return worlds[-1]

    monkeypatch.setattr(hal.simtrack, "calibration_world", recording)
    calls = []

    def interrupt(view):
        calls.append(view.name)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return view.name

    monkeypatch.setattr(armsm.handeye, "describe", interrupt)
    out = tmp_path / "h.yaml"
    r = hand_eye_cli("-o", out, "--views", 10, "--frames", 1)
    assert r.exit_code == 130, r.output
    assert "interrupted: the arm was halted" in r.stderr and not out.exists()
    assert worlds[0].arm.commands[-1].name == "stop"
