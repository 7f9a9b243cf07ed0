"""DofbotArm over the emulated I2C bus on a ManualClock: move times, completion by read-back
(arrives, stuck servo, silent servo, gripper on an object), stop, buzzer, torque, refusals."""

from __future__ import annotations

import math

import pytest

from hal.arm import Motion
from hal.clock import ManualClock
from hal.dofbot.bus import I2CBus
from hal.dofbot.driver import DofbotArm, DofbotConfig
from hal.dofbot.emulator import EmulatedSMBus
from hal.dofbot.kinematics import DofbotKinematics
from hal.dofbot.preset import DOFBOT_PRO_TRACK, DofbotTrackPreset
from hal.errors import (
    ArmError,
    MotionTimeout,
    NotRespondingError,
    NotSupportedError,
    UnreachableError,
)

DETECT = (90, 120, 0, 0, 90, 30)


@pytest.fixture
def rig():
    """(clock, board, arm): one ManualClock for the driver and the emulated board."""
    clock = ManualClock()
    smbus = EmulatedSMBus(clock=clock)
    arm = DofbotArm(I2CBus(smbus), clock=clock)
    return clock, smbus.board, arm


def _writes(board, since=0):
    return [e for e in board.trace[since:] if e.op.startswith("write")]


def test_connect_reads_every_servo_and_pose_is_fk(rig):
    _, board, arm = rig
    assert [e.reg for e in board.trace if e.op == "read_word"] == [0x31, 0x32, 0x33, 0x34, 0x35,
                                                                     0x36]
    p = arm.pose()
    assert (p.x, p.y, p.z) == pytest.approx((-0.6, -2.15, 456.35), abs=0.01)
    assert p.joints == pytest.approx((90, 90, 90, 90, 90, 90), abs=0.06)
    assert p.r == pytest.approx(0.0, abs=0.06)  # wrist roll = servo 5 - 90
    assert arm.info().model == "dofbot" and arm.info().firmware == "0.4"
    assert arm.alarms() == [] and "suction" not in arm.capabilities


def test_move_time_comes_from_the_largest_travel_and_the_speed(rig):
    clock, board, arm = rig
    n = len(board.trace)
    m = arm.move_joints(DETECT)  # largest travel 90 deg (servos 3, 4) at 90 deg/s -> 1000 ms
    assert m.expected_s == pytest.approx(1.0)
    assert [(e.reg, e.data) for e in _writes(board, n)][0] == (0x1E, (0x03, 0xE8))
    m2 = arm.move_joints((90, 120, 0, 0, 90, 31))  # 1 deg of travel: the 100 ms minimum
    assert m2.expected_s == pytest.approx(0.1)


def test_is_done_is_non_blocking_and_silent_until_the_expected_end(rig):
    clock, board, arm = rig
    m = arm.move_joints(DETECT)
    n = len(board.trace)
    t = clock.now()
    clock.advance(0.5)
    assert arm.is_done(m) is False
    assert len(board.trace) == n and clock.now() == t + 0.5  # no read, no time spent
    clock.advance(0.5)
    assert arm.is_done(m) is True  # one read-back of each moving servo
    reads = [e.reg for e in board.trace[n:] if e.op == "read_word"]
    assert reads == [0x31, 0x32, 0x33, 0x34, 0x35, 0x36]  # arm servos + the moving gripper
    assert arm.is_done(m) is True and len(board.trace) == n + 12  # done stays done, no reads


def test_wait_sleeps_on_the_clock_and_the_arm_arrives(rig):
    clock, board, arm = rig
    t0 = clock.now()
    arm.wait(arm.move_joints(DETECT))
    assert clock.now() - t0 == pytest.approx(1.0 + 6 * 0.003, abs=1e-6)
    assert board.angles() == pytest.approx(DETECT, abs=0.1)


def test_stuck_servo_raises_motion_timeout_naming_it(rig):
    clock, board, arm = rig
    board.stuck.add(3)
    m = arm.move_joints(DETECT)
    with pytest.raises(MotionTimeout) as info:
        arm.wait(m)
    msg = str(info.value)
    assert "servo 3 reads 90.0 deg, commanded 0.0 deg" in msg
    assert "servo 4" not in msg and "joints (motion" in msg
    assert clock.now() == pytest.approx(m.started + 1.0 + 1.5, abs=0.05)  # arrival timeout


def test_silent_servo_is_named_too(rig):
    _, board, arm = rig
    board.silent.add(2)
    with pytest.raises(MotionTimeout, match="servo 2 did not answer the read-back"):
        arm.wait(arm.move_joints(DETECT))


def test_wait_timeout_names_the_late_servos(rig):
    _, board, arm = rig
    board.stuck.add(4)
    with pytest.raises(MotionTimeout, match=r"within the 1.2 s timeout: servo 4 reads 90.0"):
        arm.wait(arm.move_joints(DETECT), timeout=1.2)


def test_gripper_angles_and_a_close_that_stops_on_an_object(rig):
    clock, board, arm = rig
    arm.wait(arm.gripper("open"))
    assert board.angle(6) == pytest.approx(30.0, abs=0.1)
    board.block(6, 100.0)  # the jaws meet the object at 100 deg
    m = arm.gripper("close")
    arm.wait(m)
    assert board.angle(6) == pytest.approx(100.0, abs=0.1)
    assert m.kind == "grip-close" and m.target == (125.0,)
    arm.wait(arm.gripper("off"))  # release: 90
    assert board.angle(6) == pytest.approx(90.0, abs=0.1)
    # an arm move keeps the gripper where it is and does not wait for it
    arm.wait(arm.move_joints(DETECT[:5]))
    assert board.servos[6].target_raw == pytest.approx(2000)  # 90 deg, unchanged


def test_gripper_that_never_moves_is_a_timeout_not_a_grasp(rig):
    _, board, arm = rig
    board.stuck.add(6)
    with pytest.raises(MotionTimeout, match="servo 6 reads 90.0 deg, commanded 125.0"):
        arm.wait(arm.gripper("close"))


def test_gripper_angles_are_configurable():
    clock = ManualClock()
    smbus = EmulatedSMBus(clock=clock)
    arm = DofbotArm(I2CBus(smbus), DofbotConfig(gripper_grasp=140.0), clock=clock)
    arm.wait(arm.gripper("close"))
    assert smbus.board.angle(6) == pytest.approx(140.0, abs=0.1)
    with pytest.raises(UnreachableError, match="servo 6"):
        DofbotConfig(gripper_open=-5)


def test_move_to_in_mm_reaches_the_point(rig):
    _, board, arm = rig
    m = arm.move_to(0.0, 200.0, 50.0, 10.0)
    assert m.kind == "move" and m.target == (0.0, 200.0, 50.0, 10.0)
    arm.wait(m)
    p = arm.pose()
    assert math.dist((p.x, p.y, p.z), (0.0, 200.0, 50.0)) < 1.5  # raw quantisation: ~0.08 deg
    assert p.r == pytest.approx(10.0, abs=0.1)
    joints = arm.check_target(0.0, 200.0, 50.0, 10.0, pitch=60.0)
    assert DofbotKinematics().forward(joints).pitch == pytest.approx(60.0)
    with pytest.raises(UnreachableError, match="pitch 45.0 deg: servo 3 would be"):
        arm.check_target(0.0, 200.0, 50.0, pitch=45.0)


def test_refusals_send_nothing(rig):
    _, board, arm = rig
    n = len(board.trace)
    with pytest.raises(UnreachableError, match="too far"):
        arm.move_to(0, 400, 100)
    with pytest.raises(UnreachableError, match="servo 2 angle -1 deg is below its range"):
        arm.move_joints((90, -1, 90, 90, 90, 90))
    with pytest.raises(UnreachableError, match="servo 5 angle 271 deg is above its range 0..270"):
        arm.move_joints((90, 90, 90, 90, 271))
    with pytest.raises(UnreachableError, match="5 or 6 servo angles"):
        arm.move_joints((90, 90, 90))
    with pytest.raises(UnreachableError, match="finite"):
        arm.move_to(0, math.nan, 100)
    with pytest.raises(NotSupportedError, match="movj"):
        arm.move_to(0, 200, 50, mode="movl")
    with pytest.raises(ValueError, match="gripper action"):
        arm.gripper("squeeze")
    assert board.trace[n:] == []


def test_no_suction_cup(rig):
    _, _, arm = rig
    with pytest.raises(NotSupportedError, match="no suction cup"):
        arm.suction(True)


def test_buzzer_torque_rgb_registers(rig):
    clock, board, arm = rig
    arm.buzzer(1.0)
    arm.buzzer(0)
    arm.buzzer_on()
    with pytest.raises(ValueError, match="at most 5 s"):
        arm.buzzer(6)
    assert [c for _, c in board.log.buzzer] == [10, 0, 0xFF]
    arm.torque(False)
    assert board.torque is False
    arm.torque(True)
    n = len(board.trace)
    arm.move_joints(DETECT)  # after a torque change the start of the travel is read again
    assert [e.reg for e in board.trace[n:] if e.op == "read_word"] == [0x31, 0x32, 0x33, 0x34,
                                                                      0x35, 0x36]
    arm.rgb(1, 2, 3)
    assert board.rgb == (1, 2, 3)


def test_stop_holds_where_the_servos_are_and_cancels(rig):
    clock, board, arm = rig
    done = arm.move_joints((90, 100, 90, 90, 90, 90))
    arm.wait(done)
    m = arm.move_joints(DETECT)
    clock.advance(0.5)
    arm.stop()
    clock.advance(1.0)
    held = board.angles()
    assert held[2] == pytest.approx(45.0, abs=2.5)  # about half way from 90 to 0
    clock.advance(2.0)
    assert board.angles() == held  # it stays there
    with pytest.raises(ArmError, match="cancelled by stop"):
        arm.is_done(m)
    assert arm.is_done(done) is True  # finished before the stop
    with pytest.raises(ArmError, match="unknown"):
        arm.is_done(Motion("joints", 999, (), 0.0, 0.0, arm._epoch))


def test_home_and_the_seed_postures(rig):
    _, board, arm = rig
    for posture in (DOFBOT_PRO_TRACK.follow, DOFBOT_PRO_TRACK.detect, DOFBOT_PRO_TRACK.place):
        arm.wait(arm.move_joints(posture))
        assert board.angles() == pytest.approx(posture, abs=0.1)
    arm.wait(arm.home())
    assert board.angles() == pytest.approx((90,) * 6, abs=0.1)


def test_board_not_answering(rig):
    _, board, arm = rig
    board.responding = False
    with pytest.raises(NotRespondingError, match="I2C address 0x15"):
        arm.pose()
    board.responding = True
    board.silent.update({1, 2, 3, 4, 5, 6})
    with pytest.raises(NotRespondingError, match="no servo answered"):
        arm.connect()
    with pytest.raises(NotRespondingError, match="servo 1 did not answer"):
        arm.pose()


def test_the_bus_follows_the_arm_clock():
    smbus = EmulatedSMBus(clock=ManualClock())
    arm = DofbotArm(I2CBus(smbus), connect=False)
    clock = smbus.board.clock
    arm.clock = clock  # as hal.open_arm(uri, clock=...) does
    assert arm.bus.clock is clock
    arm.connect()
    assert clock.now() == pytest.approx(6 * 0.003)


def test_preset_numbers_and_as_dict():
    p = DofbotTrackPreset()
    d = p.as_dict()
    assert d["camera"]["fx"] == 477.574 and d["camera"]["cy"] == 238.641
    assert d["hand_eye"]["t_mm"] == [0.0, -90.0, 50.0] and d["hand_eye"]["rx_deg"] == -90.0
    assert d["grasp"]["distance_mm"] == [180.0, 300.0]
    assert d["follow"] == [90.0, 150.0, 12.0, 20.0, 90.0, 30.0]
    assert d["place"] == [130.0, 55.0, 34.0, 16.0, 90.0, 125.0]
    assert (d["gripper_open"], d["gripper_grasp"], d["gripper_release"]) == (30.0, 125.0, 90.0)
    assert d["detector"]["quad_decimate"] == 2.0 and d["detector"]["tag_size_mm"] == 25.0
    assert p.camera.matrix()[0, 2] == 319.382
    he = p.hand_eye.matrix()
    assert he[:3, 3].tolist() == [0.0, -90.0, 50.0] and he[1, 2] == pytest.approx(1.0)
    with pytest.raises(AttributeError):
        p.follow = (0,)  # frozen
