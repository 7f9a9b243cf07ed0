"""The track-and-grasp machine replayed on small recordings (made here, once per session, from the
track simulator's wrist camera held still at the recognition posture) with the fake DOFBOT: the
exact sequence of states and arm commands for a good scene and for each fault."""

from __future__ import annotations

import dataclasses
import io
import json
import math

import numpy as np
import pytest

import hal
from armsm.config import ConfigError
from armsm.core import EventLog
from armsm.grasp import Grasp, Refusal, locate, validate_grasp
from armsm.joints import JointHistory
from armsm.servo import JointMapping, Pid, PidGains, wrist_from_corners
from armsm.track import TrackAndGrasp
from armsm.trackconfig import SIM_FOLLOW, TrackConfig, sim_config
from armsm.visualservo import ImageJacobian
from armsm.wristcam import WristCamera
from hal.camera import Camera, CameraFrame, record
from hal.clock import ManualClock
from hal.dofbot.fake import FakeDofbot
from hal.dofbot.kinematics import DofbotKinematics, ServoLimits
from hal.simtrack import Block, TrackWorld

FPS = 30.0


def _centre_block(table_z=0.0, size=40.0):
    """Block (x, y) whose tag centre is seen at pixel (320, 240) from the recognition posture."""
    w = TrackWorld(Block(), table_z_mm=table_z)
    cfg = sim_config()
    m = w.arm.kin.camera_matrix(SIM_FOLLOW, w.hand_eye)
    fx, fy, cx, cy = cfg.camera
    d = m[:3, :3] @ np.array([(320 - cx) / fx, (240 - cy) / fy, 1.0])
    o = m[:3, 3]
    lam = (table_z + size - o[2]) / d[2]
    p = o + lam * d
    return float(p[0]), float(p[1])


class _ZeroDepth(Camera):
    def __init__(self, cam):
        self.cam = cam

    def read(self):
        f = self.cam.read()
        return CameraFrame(f.image, f.timestamp, f.index, np.zeros_like(f.depth), None)


def _record(path, frames, block, table_z=0.0, motion=None, zero_depth=False):
    w = TrackWorld(block, table_z_mm=table_z)
    if motion:
        w.move_block(*motion)
    cam = _ZeroDepth(w.camera) if zero_depth else w.camera
    record(cam, path, frames)
    return str(path)


@pytest.fixture(scope="module")
def rec(tmp_path_factory):
    base = tmp_path_factory.mktemp("track")
    x, y = _centre_block()
    fx, fy = _centre_block(table_z=-150.0)
    return {
        "good": _record(base / "good", 12, Block(x=x, y=y)),
        "empty": _record(base / "empty", 4, Block(x=400.0, y=600.0)),
        "nodepth": _record(base / "nodepth", 12, Block(x=x, y=y), zero_depth=True),
        "far": _record(base / "far", 12, Block(x=fx, y=fy), table_z=-150.0),
        "xy": (x, y),
    }


@pytest.fixture(scope="module")
def slow_rec(tmp_path_factory):
    """A tag sliding at 5 mm/s (60 frames, looped)."""
    x, y = _centre_block()
    return _record(tmp_path_factory.mktemp("track") / "slow", 60, Block(x=x - 5.0, y=y),
                   motion=(5.0, 0.0))


class Rig:
    """The machine on the fake DOFBOT fed by a looping recording, on one manual clock (the
    frames' timestamps are the clock's)."""

    def __init__(self, recording, arm=None, config=None, sink=None):
        self.clock = ManualClock()
        self.arm = arm or hal.open_arm("fake://?model=dofbot", clock=self.clock)
        self.arm.clock = self.clock
        self.use(recording)
        self.m = TrackAndGrasp(self.arm, config or sim_config(), clock=self.clock,
                               log=EventLog(sink))
        self.camera_on = True

    def use(self, recording):
        self.camera = hal.open_camera(f"recorded://{recording}?loop=1")

    def run(self, until=lambda m: False, max_s=30.0):
        end = self.clock.now() + max_s
        while self.clock.now() < end:
            self.clock.advance(1 / FPS)
            f = None
            if self.camera_on:
                f = dataclasses.replace(self.camera.read(), timestamp=self.clock.now())
            self.m.step(f)
            if until(self.m):
                return
        raise AssertionError(f"still in {self.m.state} after {max_s} s")

    def commands(self):
        return [(c.name, *c.args) for c in self.arm.commands
                if c.name not in ("pose", "alarms", "info")]

    def states(self):
        return self.m.log.states()


GRASP_STATES = ["grasping_orient", "grasping_approach", "grasping_close", "grasping_lift",
                "placing_carry", "placing_release", "placing_retreat"]
LOOK = ["idle", "returning", "searching", "tracking", "settling", "validating"]


@pytest.mark.slow
def test_good_scene_exact_states_and_commands(rec):
    rig = Rig(rec["good"])
    rig.m.go()
    rig.run(lambda m: m.placed and m.state == "searching")
    assert rig.states() == LOOK + GRASP_STATES + ["returning", "searching"]
    s = rig.m.grasp_servos
    w = rig.m.wrist
    follow = tuple(SIM_FOLLOW)
    place = (130.0, 55.0, 34.0, 16.0, 90.0)
    expected = [
        ("move_joints", *follow),
        ("buzzer", 1.0),
        ("move_joints", *follow[:4], w, 30.0),                    # orient the wrist, open
        ("move_joints", *s),                                      # approach
        ("gripper", 125.0),                                       # close
        ("move_joints", s[0], 120.0, *s[2:5], 125.0),             # lift (servo 2 = 120)
        ("move_joints", *place, 125.0),                           # carry
        ("gripper", 90.0),                                        # release
        ("move_joints", place[0], 90.0, *place[2:5], 90.0),       # retreat (servo 2 = 90)
        ("move_joints", *follow),                                 # back to recognition
    ]
    assert rig.commands() == expected
    x, y = rec["xy"]
    tx, ty, tz = rig.m.target.target_mm
    assert math.hypot(tx - x, ty - y) < 1.0 and abs(tz - 20.0) < 1.0  # block middle
    assert s[5] == 30.0 and s[3] <= 90.0
    grasp = [e for e in rig.m.log.events if e.kind == "decision" and e.trigger == "grasp"]
    assert len(grasp) == 1 and rig.m.summary()["grasps"] == 1 and rig.m.summary()["placed"] == 1
    buzz_t = next(c.t for c in rig.arm.commands if c.name == "buzzer")
    assert buzz_t == grasp[0].t  # the buzzer sounds on the decision
    assert rig.m.cycles == 1  # back at the recognition posture after placing the tag


def test_nothing_happens_until_go(rec):
    rig = Rig(rec["good"])
    for _ in range(30):
        rig.clock.advance(1 / FPS)
        rig.m.step(dataclasses.replace(rig.camera.read(), timestamp=rig.clock.now()))
    assert rig.m.state == "idle" and rig.commands() == []


def test_alarm_mid_move_faults_then_returns(rec):
    rig = Rig(rec["good"])
    rig.m.go()
    rig.run(lambda m: m.state == "grasping_approach")
    rig.arm.schedule_alarm(7, after_s=0.2)
    rig.run(lambda m: m.state == "idle")
    assert rig.states()[-4:] == ["grasping_approach", "fault", "returning", "idle"]
    assert "AlarmError" in rig.m.fault_reason
    names = [c[0] for c in rig.commands()]
    assert names[-4:] == ["move_joints", "stop", "clear_alarms", "move_joints"]
    assert rig.commands()[-1] == ("move_joints", *SIM_FOLLOW)
    assert rig.arm.alarms() == []
    assert rig.m.cycles == 1  # at rest after the fault: the cycle ended there


def test_tag_lost_while_settling_goes_searching(rec):
    rig = Rig(rec["good"])
    rig.m.go()
    rig.run(lambda m: m.state == "settling")
    rig.use(rec["empty"])
    rig.run(lambda m: m.state == "searching" and m.steps > 10)
    assert rig.states() == LOOK[:5] + ["searching"]
    (reason,) = rig.m.log.reasons("lost")
    assert reason.startswith("tag lost: not seen for") and "while settling" in reason
    assert [c[0] for c in rig.commands()] == ["move_joints"]  # no grasp started
    t_lost = rig.m.log.events[-1].t
    t_gone = next(e.t for e in rig.m.log.events if e.dst == "settling")
    assert t_lost - t_gone == pytest.approx(0.5, abs=3 / FPS)  # tag_lost_s


def test_zero_depth_refuses_and_goes_back_to_tracking(rec):
    rig = Rig(rec["nodepth"])
    rig.m.go()
    rig.run(lambda m: m.log.reasons("refuse"))
    assert rig.states() == LOOK + ["tracking"]
    (reason,) = rig.m.log.reasons("refuse")
    assert reason.startswith("no valid depth under the tag")
    assert [c[0] for c in rig.commands()] == ["move_joints"]  # no buzzer, no grasp
    # held off for retry_s: no second refusal within it
    t0 = rig.clock.now()
    rig.run(lambda m: m.clock.now() - t0 > 1.5)
    assert len(rig.m.log.reasons("refuse")) == 1
    assert rig.m.summary()["refusals"][0]["what"] == "no-depth"


def test_too_far_is_refused(rec):
    rig = Rig(rec["far"])
    rig.m.go()
    rig.run(lambda m: m.log.reasons("refuse"))
    assert rig.states() == LOOK + ["tracking"]
    (reason,) = rig.m.log.reasons("refuse")
    assert reason.startswith("too far or too close: ") and "between 180 and 300 mm" in reason
    dist = next(e.data["distance_mm"] for e in rig.m.log.events
                if e.trigger == "too-far-or-too-close")
    assert dist > 300
    assert "buzzer" not in [c[0] for c in rig.commands()]


def test_out_of_reach_target_is_refused(rec):
    clock = ManualClock()
    arm = FakeDofbot(clock=clock, kin=DofbotKinematics(limits=ServoLimits(s2=(60.0, 180.0))))
    rig = Rig(rec["good"], arm=arm)
    rig.m.go()
    rig.run(lambda m: m.log.reasons("refuse"))
    assert rig.states() == LOOK + ["tracking"]
    (reason,) = rig.m.log.reasons("refuse")
    assert reason.startswith("unreachable: ") and "servo 2" in reason
    assert [c[0] for c in rig.commands()] == ["move_joints"]


def test_camera_that_stops(rec):
    rig = Rig(rec["good"])
    rig.m.go()
    rig.run(lambda m: m.state == "tracking")
    rig.camera_on = False
    rig.run(lambda m: m.state == "idle")
    assert rig.states() == LOOK[:4] + ["fault", "returning", "idle"]
    assert rig.m.fault_reason.startswith("camera stopped: no frame for")
    assert [c[0] for c in rig.commands()] == ["move_joints", "stop", "move_joints"]


@pytest.mark.slow
def test_slowly_moving_tag_never_grasped(slow_rec):
    rig = Rig(slow_rec)
    rig.m.go()
    t0 = rig.clock.now()
    rig.run(lambda m: m.clock.now() - t0 > 6.0)
    assert rig.m.grasps == 0
    assert not any(e.trigger == "grasp" for e in rig.m.log.events)
    assert "buzzer" not in [c[0] for c in rig.commands()]
    assert "tracking" in rig.states()


def test_arm_that_stops_answering_ends_stopped(rec):
    rig = Rig(rec["good"])
    rig.m.go()
    rig.run(lambda m: m.state == "grasping_approach")
    rig.arm.disconnect()
    rig.run(lambda m: m.state == "stopped", max_s=2)
    assert "NotRespondingError" in rig.m.log.events[-1].reason


@pytest.mark.slow
def test_motion_timeout_is_a_fault(rec):
    rig = Rig(rec["good"], config=sim_config(motion_margin_s=0.5))
    rig.m.go()
    rig.run(lambda m: m.state == "grasping_approach")
    started, expected_s = rig.m.motion.started, rig.m.motion.expected_s  # the approach's
    rig.arm.stall()
    rig.run(lambda m: m.log.reasons("fault"))
    (reason,) = rig.m.log.reasons("fault")
    assert reason.startswith("timeout: grasping_approach (joints) did not finish")
    fault_t = next(e.t for e in rig.m.log.events if e.trigger == "fault")
    assert abs(fault_t - (started + expected_s + 0.5)) <= 2 / FPS  # expected time + margin
    rig.run(lambda m: m.state == "stopped")  # still stalled: returning cannot finish either
    assert rig.m.log.reasons("stop")[-1].startswith(
        "recovery failed: timeout: returning (joints) did not finish")
    assert rig.m.cycles == 0


def test_stop_event_log_and_listeners(rec):
    sink = io.StringIO()
    rig = Rig(rec["good"], sink=sink)
    seen, decided = [], []
    rig.m.on_transition(lambda e: seen.append(e.dst))
    rig.m.on_decision(lambda e: decided.append(e.trigger))
    rig.m.go()
    rig.run(lambda m: m.state == "grasping_close")
    rig.m.stop("operator")
    assert rig.m.state == "stopped" and rig.commands()[-1] == ("stop",)
    assert seen[-1] == "stopped" and decided == ["grasp"]
    lines = [json.loads(x) for x in sink.getvalue().splitlines()]
    g = next(x for x in lines if x["kind"] == "decision")
    assert set(g["data"]) >= {"target_mm", "depth_mm", "distance_mm", "servos", "pixel"}
    rig.m.go()
    assert rig.m.state == "stopped"


# -- pure parts ---------------------------------------------------------------------------------
def test_pid_integrates_clamps_and_filters():
    g = PidGains(kp=0.0, ki=1.0, kd=0.0, out_limit=5.0, filter_s=0.0)
    p = Pid(g)
    for _ in range(100):
        out = p.update(10.0, 0.1)
    assert out == 5.0 and p.integral == pytest.approx(5.0)  # anti-windup: held at the limit
    assert p.update(-10.0, 0.1) < 5.0  # unwinds at once
    f = Pid(PidGains(kp=1.0, ki=0.0, kd=0.0, filter_s=0.1))
    assert f.update(10.0, 0.1) == pytest.approx(5.0)  # first-order filter, a = dt/(tau+dt)
    d = Pid(PidGains(kp=0.25, ki=0.0, kd=0.0, deadband_px=2.0, filter_s=0.0))
    assert d.update(1.5, 0.03) == 0.0 and d.update(4.0, 0.03) == 1.0
    vendor = PidGains.per_frame(0.25, 0.1, 0.05, 30.0)
    assert vendor.ki == pytest.approx(3.0) and vendor.kd == pytest.approx(0.05 / 30)
    with pytest.raises(ValueError):
        Pid(g).update(1.0, 0.0)


def test_joint_mapping_couples_servos_2_to_4():
    m = JointMapping(sign_x=1.0, sign_y=1.0)
    assert m.increments(10.0, 45.0) == pytest.approx((1.0, 4.5, 1.0, 1.5))
    j = m.joints((90, 150, 12, 20, 90, 30), 0.0, -2000.0)
    assert j == (90.0, 0.0, 0.0, 0.0, 90.0, 30.0)  # clamped to the servo ranges


def test_wrist_from_corners_seed_rule():
    c = (100.0, 100.0)
    assert wrist_from_corners([(110.0, 110.0)] * 4, c) == pytest.approx(90.0)  # a = 45 -> 90
    assert wrist_from_corners([(90.0, 110.0)] * 4, c) == pytest.approx(180.0 - 90.0)  # 135 -> 90
    assert wrist_from_corners([(110.0, 100.0)] * 4, c) == pytest.approx(0.0)


def test_locate_round_trip():
    cfg = TrackConfig.from_preset(offset_mm=(0.0, 0.0, 0.0), z_gain=0.0)
    kin = DofbotKinematics()
    t = locate(cfg, kin, SIM_FOLLOW, (cfg.camera[2], cfg.camera[3]), 150.0)
    from hal.dofbot.kinematics import hand_eye_matrix

    cam = kin.camera_matrix(SIM_FOLLOW, hand_eye_matrix())
    assert np.allclose(t.arm_mm, cam[:3, 3] + 150.0 * cam[:3, 2])
    pre = TrackConfig.from_preset()
    t2 = locate(pre, kin, SIM_FOLLOW, (320.0, 240.0), 150.0)
    assert t2.target_mm[0] == pytest.approx(t2.arm_mm[0] - 11.0)


def test_fake_dofbot_reads_back_where_the_servos_are():
    clock = ManualClock()
    arm = FakeDofbot(clock=clock, start=SIM_FOLLOW, speed_dps=90.0)
    arm.move_joints((100.0, *SIM_FOLLOW[1:]))  # 10 deg: 0.111 s
    clock.advance(0.05)
    assert arm.joints()[0] == pytest.approx(90.0 + 10.0 * 0.05 / (10.0 / 90.0))
    assert arm.planned()[0] == 100.0 and arm.pose().joints == arm.joints()
    clock.advance(1.0)
    assert arm.joints()[0] == 100.0
    assert "joints" not in [c.name for c in arm.commands]


def test_fit_motion_bounds_and_change_test():
    from armsm.stillness import fit_motion

    cfg = sim_config()
    rng = np.random.default_rng(0)
    t = np.arange(10) / FPS
    axis = np.array([0.0, math.cos(math.radians(65)), -math.sin(math.radians(65))])
    base = np.array([0.0, 240.0, 40.0])
    noise = rng.normal(0.0, 0.02, (10, 3))
    still = fit_motion(cfg, t, base + noise, axis)
    assert still.still(cfg) and still.lateral_ucb < cfg.still_mm_s
    assert np.allclose(still.point, base, atol=0.05)
    for v in (2.0, 5.0):  # mm/s across the view: never "still"
        moving = fit_motion(cfg, t, base + noise + np.outer(t, (v, 0.0, 0.0)), axis)
        assert not moving.still(cfg) and moving.lateral == pytest.approx(v, abs=0.1)
    creep = base + noise
    creep[-3:, 0] += 2.9 * (np.arange(1, 4) / FPS)  # a 2.9 mm/s creep, 3 frames old
    c = fit_motion(cfg, t, creep, axis)
    assert not c.recent_ok and not c.still(cfg)
    assert fit_motion(cfg, t[:5], (base + noise)[:5], axis) is None  # too few frames


def _lstsq_line(t, p):
    """Reference line fit (numpy): velocity (3,), the point at the last time, residuals."""
    a = np.column_stack([np.ones_like(t), t - t[-1]])
    coef, *_ = np.linalg.lstsq(a, p, rcond=None)
    return coef[1], coef[0], p - a @ coef


def test_fit_motion_matches_a_least_squares_reference():
    from armsm.stillness import fit_motion

    cfg = sim_config()
    rng = np.random.default_rng(3)
    axis = np.array([0.0, math.cos(math.radians(65)), -math.sin(math.radians(65))])
    for _ in range(50):
        t = 100.0 + np.arange(10) / FPS + rng.normal(0.0, 1e-3, 10)
        p = np.array([5.0, 240.0, 40.0]) + np.outer(t - t[0], rng.normal(0.0, 3.0, 3)) \
            + rng.normal(0.0, rng.choice([0.01, 0.3]), (10, 3))
        mo = fit_motion(cfg, t, p, axis)
        vel, point, res = _lstsq_line(t, p)
        assert np.allclose(mo.velocity, vel, atol=1e-9) and np.allclose(mo.point, point, atol=1e-9)
        v_ax = float(vel @ axis)
        assert mo.lateral == pytest.approx(np.linalg.norm(vel - v_ax * axis), abs=1e-9)
        ss_ax = float(np.sum((res @ axis) ** 2))
        sd = math.sqrt(float(np.sum((t - t.mean()) ** 2)))
        s_ax = max(cfg.depth_sigma_floor_mm, math.sqrt(ss_ax / 8))
        assert mo.axial_sigma == pytest.approx(s_ax / sd, rel=1e-9)


def test_running_window_sums_stay_exact_over_a_long_track():
    """The stillness window's running sums (updated as frames come and go, rebuilt now and
    then) equal sums taken afresh, after minutes of a tag drifting far from where it began."""
    from armsm.stillness import Window

    rng = np.random.default_rng(4)
    w = Window()
    t = 0.0
    for k in range(20000):  # 11 min at 30 fps; the tag moves ~10 m
        t += 1.0 / FPS
        if rng.random() < 0.1:
            continue  # a frame without depth
        w.add(t, (15.0 * t + rng.normal(0, 0.1), 240.0 - 3.0 * t, 40.0 + rng.normal(0, 0.3)))
        w.drop_before(t - 0.3 - 1e-6)
        if k % 997 == 0 or k > 19990:
            fresh = w.tail(len(w))  # the sums taken afresh over the whole window
            assert len(w) == w.sums[0] and np.allclose(w.sums, fresh, rtol=1e-9, atol=1e-9)
    assert w[0][0] >= t - 0.3 - 1e-6 and len(w) >= 5


def test_jacobian_is_reused_only_near_where_it_was_taken():
    """The image Jacobian's camera poses are reused while every joint stays within
    ``jacobian_reuse_deg`` of where they were taken: then it is within 3 % (norm) of a fresh one;
    beyond, it is taken afresh (equal to ``armsm.servo.image_jacobian``); with 0, always."""
    from armsm.servo import image_jacobian

    cfg = sim_config()
    cam = WristCamera(DofbotKinematics(), cfg.hand_eye_rx_deg, cfg.hand_eye_t_mm, cfg.camera)
    jac = ImageJacobian(cam, cfg.mapping, cfg.jacobian_reuse_deg)
    p = locate(cfg, cam.kin, SIM_FOLLOW, (330.0, 250.0), 160.0).arm_mm
    assert cam.project(p, cam.pose(SIM_FOLLOW)) == pytest.approx((330.0, 250.0), abs=1e-9)

    def jac_at(j, q):
        pose = cam.pose(q)
        return np.array(j.at(p, q, pose, cam.project(p, pose)))

    def fresh(q):
        return np.array(image_jacobian(lambda j: cam.project(p, cam.pose(j)), q, cfg.mapping))

    q0 = tuple(SIM_FOLLOW)
    assert jac.taken_at is None
    assert np.allclose(jac_at(jac, q0), fresh(q0), rtol=1e-12) and jac.taken_at == q0
    near = (q0[0] + 0.4, q0[1] - 0.4, q0[2] + 0.3, q0[3] - 0.2, *q0[4:])
    j_near = jac_at(jac, near)
    assert jac.taken_at == q0  # reused
    assert not np.allclose(j_near, fresh(near), rtol=1e-9)
    assert np.linalg.norm(j_near - fresh(near)) < 0.03 * np.linalg.norm(fresh(near))
    far = (q0[0] + 0.6, *q0[1:])
    assert np.allclose(jac_at(jac, far), fresh(far), rtol=1e-12) and jac.taken_at == far
    every = ImageJacobian(cam, cfg.mapping, 0.0)
    jac_at(every, q0)
    assert np.allclose(jac_at(every, near), fresh(near), rtol=1e-12) and every.taken_at == near


def test_a_depth_step_at_rest_is_still_but_motion_along_the_view_is_not():
    """Depth comes in 1 mm steps: a still tag whose depth is read one step lower halfway
    through the window (the arm settling moves the camera a fraction of a mm) is still; a tag
    moving 12 mm/s along the view is not; without the step allowance (``depth_step_mm=0``)
    the step alone would block the decision (the slope one step makes is ~4 mm/s)."""
    from armsm.stillness import fit_motion

    cfg = sim_config()
    rng = np.random.default_rng(5)
    t = np.arange(10) / FPS
    axis = np.array([0.0, math.cos(math.radians(65)), -math.sin(math.radians(65))])
    lateral = rng.normal(0.0, 0.02, (10, 3))
    lateral -= np.outer(lateral @ axis, axis)
    base = np.array([0.0, 240.0, 40.0]) + lateral
    step = np.where(np.arange(10) >= 5, -1.0, 0.0)
    stepped = base + np.outer(step, axis)
    mo = fit_motion(cfg, t, stepped, axis)
    assert mo.axial > 3.0 and mo.still(cfg), mo.describe()
    plain = dataclasses.replace(cfg, depth_step_mm=0.0)
    assert not fit_motion(plain, t, stepped, axis).still(plain)
    moving = base + np.outer(np.round(12.0 * t + 0.3), axis)
    for c in (cfg, plain):
        assert not fit_motion(c, t, moving, axis).still(c)


def test_joints_are_interpolated_to_the_frame_time():
    """The joint read-backs are logged with their clock time and the joints for a frame are
    interpolated to its timestamp (the fake's servos move linearly, so that is exact, and so is
    the camera pose there); a frame older than the log, or not older than the newest
    read-back, has none (the machine then takes the newest read-back); ``keep_s`` 0 logs
    nothing."""
    target = (100.0, 80.0, *SIM_FOLLOW[2:])  # 10 deg at 90 deg/s: 0.111 s, linear

    def joints_at(t):
        clock = ManualClock()
        arm = FakeDofbot(clock=clock, start=SIM_FOLLOW, speed_dps=90.0)
        arm.move_joints(target)
        clock.advance(t)
        return arm.joints()

    history = JointHistory(sim_config().joint_history_s)
    t = 0.0
    for _ in range(4):
        history.add(t, joints_at(t))
        t += 1 / FPS
    newest = t - 1 / FPS
    history.add(newest, joints_at(newest))  # read again at the same instant: replaced
    assert len(history) == 4
    t_frame = newest - 0.05  # exposed 50 ms before the newest read-back, between two others
    q = history.at(t_frame)
    assert q == pytest.approx(joints_at(t_frame), abs=1e-9)
    assert q[0] < history.entries[-1][1][0] - 1.0  # the arm moved on meanwhile
    cfg = sim_config()
    cam = WristCamera(DofbotKinematics(), cfg.hand_eye_rx_deg, cfg.hand_eye_t_mm, cfg.camera)
    assert cam.pose(q)[1] == pytest.approx(cam.pose(joints_at(t_frame))[1], abs=1e-9)
    assert history.at(-5.0) is None  # older than the log (or a camera on another clock)
    assert history.at(newest) is None and history.at(newest + 1.0) is None  # not older
    history.add(newest + 1.0, joints_at(1.0))  # read-backs older than keep_s are dropped
    assert len(history) == 1 and history.at(newest + 0.5) is None
    off = JointHistory(0.0)
    off.add(0.0, SIM_FOLLOW)
    off.add(1 / FPS, SIM_FOLLOW)
    assert len(off) == 0 and off.at(0.02) is None


def test_grasp_validation_refuses_with_reasons_and_caps_servo_4():
    """``validate_grasp``: no depth, outside the distance gate, and out of reach are refusals
    naming what failed; a valid grasp takes the fitted point, servo 4 capped, the wrist from
    the corners (``wrist="seed"``) or ``servo5`` (``"fixed"``)."""
    from types import SimpleNamespace

    from hal.errors import UnreachableError

    cfg = sim_config()
    here = locate(cfg, DofbotKinematics(), SIM_FOLLOW, (320.0, 240.0), 150.0)
    depth = SimpleNamespace(valid=True, n_valid=40, mm=150.0)
    corners = ([(330.0, 250.0)] * 4, (320.0, 240.0))  # corner 0 at 45 deg: wrist 90
    asked = []

    def ik(x, y, z, pitch):
        asked.append((x, y, z, pitch))
        return (90.0, 60.0, 30.0, 120.0, 90.0)

    g = validate_grasp(cfg, depth, here, None, corners, ik)
    assert isinstance(g, Grasp) and g.target.arm_mm == pytest.approx(here.arm_mm)
    assert g.servos == (90.0, 60.0, 30.0, cfg.servo4_cap, g.wrist, cfg.gripper_open)
    assert g.wrist == pytest.approx(90.0) and asked == [(*g.target.target_mm, 0.0)]
    fitted = SimpleNamespace(point=(here.arm_mm[0] + 2.0, *here.arm_mm[1:]))
    g = validate_grasp(cfg, depth, here, fitted, corners, ik)
    assert g.target.arm_mm[0] == pytest.approx(here.arm_mm[0] + 2.0)  # the fitted point
    fixed = dataclasses.replace(cfg, wrist="fixed", servo5=70.0)
    assert validate_grasp(fixed, depth, here, None, corners, ik).wrist == 70.0
    no = validate_grasp(cfg, SimpleNamespace(valid=False, n_valid=3), None, None, None, ik)
    assert isinstance(no, Refusal) and no.what == "no-depth" and "(3 valid pixels)" in no.reason
    assert validate_grasp(cfg, None, None, None, None, ik).reason.endswith("(0 valid pixels)")
    near = dataclasses.replace(cfg, distance_mm=(here.distance_mm + 1.0, 400.0))
    r = validate_grasp(near, depth, here, None, corners, ik)
    assert r.what == "too-far-or-too-close" and r.target is not None

    def unreachable(*target):
        raise UnreachableError("servo 2 below its range", limit="servo 2")

    r = validate_grasp(cfg, depth, here, None, corners, unreachable)
    assert r.what == "unreachable" and r.reason.startswith("unreachable: servo 2")


def test_track_config_errors_are_configuration_errors():
    """A configuration that cannot work is a ``ConfigError`` (a ``ValueError``, so the command
    line prints one line) naming the field."""
    for bad, name in (({"servo": "magic"}, "servo"), ({"wrist": "left"}, "wrist"),
                      ({"distance_mm": (300.0, 180.0)}, "distance_mm"),
                      ({"settle_s": 0.0}, "settle_s")):
        with pytest.raises(ConfigError, match=name):
            sim_config(**bad)
    assert issubclass(ConfigError, ValueError)
