"""The in-memory ``fake://`` arm: command record, motion timing, faults."""

from __future__ import annotations

import math

import pytest

import hal
from hal.clock import ManualClock
from hal.errors import AlarmError, ArmError, NotRespondingError, UnreachableError, UriError
from hal.fake import FakeArm


@pytest.fixture
def arm() -> FakeArm:
    return hal.open_arm("fake://?speed=100&linear=100", clock=ManualClock())


def test_records_commands_and_reaches_target(arm):
    m = arm.move_to(200, 50, 20, 15)
    arm.wait(m)
    pose = arm.pose()
    assert (pose.x, pose.y, pose.z, pose.r) == pytest.approx((200, 50, 20, 15))
    names = [c.name for c in arm.commands]
    assert names[0] == "move_to" and arm.commands[0].args == (200.0, 50.0, 20.0, 15.0, "movj")


def test_motion_time_follows_distance_and_speed(arm):
    clock = arm.clock
    j0 = arm.pose().joints
    m = arm.move_to(150, 150, 0)
    j1 = arm.check_target(150, 150, 0)
    expected = max(abs(a - b) for a, b in zip(j0, j1)) / 100.0
    assert m.expected_s == pytest.approx(expected)
    clock.advance(expected * 0.5)
    assert not arm.is_done(m)
    mid = arm.pose()
    assert 0 < mid.joints[0] < 45  # half-way in joint space
    clock.advance(expected * 0.5 + 1e-9)
    assert arm.is_done(m)


def test_moves_run_one_after_another(arm):
    a = arm.move_to(150, -150, 0)
    b = arm.move_to(150, 150, 0)
    arm.clock.advance(a.expected_s + 1e-6)
    assert arm.is_done(a) and not arm.is_done(b)
    arm.clock.advance(b.expected_s)
    assert arm.is_done(b)


def test_movl_takes_distance_over_linear_speed(arm):
    start = arm.pose()
    m = arm.move_to(start.x, start.y + 100, start.z, mode="movl")
    assert m.expected_s >= 1.0 - 1e-9  # 100 mm at 100 mm/s


def test_unreachable_refused_and_not_recorded(arm):
    with pytest.raises(UnreachableError, match="too far"):
        arm.move_to(400, 0, 0)
    with pytest.raises(UnreachableError, match="finite"):
        arm.move_to(200, math.inf, 0)
    assert not any(c.name == "move_to" for c in arm.commands)


def test_scheduled_alarm_stops_motion(arm):
    m = arm.move_to(150, 150, 0)
    arm.schedule_alarm(0x11, after_s=m.expected_s / 2)
    with pytest.raises(AlarmError, match="no inverse-kinematics solution"):
        arm.wait(m)
    assert [a.code for a in arm.alarms()] == [0x11]
    stopped_at = arm.pose().joints
    arm.clock.advance(10)
    assert arm.pose().joints == stopped_at  # it does not move on while alarmed
    with pytest.raises(AlarmError):
        arm.move_to(200, 0, 50)
    arm.clear_alarms()
    with pytest.raises(ArmError, match="cancelled"):
        arm.is_done(m)
    arm.wait(arm.move_to(200, 0, 50))


def test_disconnect(arm):
    m = arm.move_to(150, 150, 0)
    arm.disconnect()
    with pytest.raises(NotRespondingError):
        arm.is_done(m)
    with pytest.raises(NotRespondingError):
        arm.pose()


def test_gripper_suction_state(arm):
    arm.wait(arm.gripper("close"))
    assert arm.gripper_state == "close"
    arm.wait(arm.suction(True))
    assert arm.suction_on
    arm.wait(arm.suction(False))
    assert not arm.suction_on
    with pytest.raises(ValueError, match="gripper action"):
        arm.gripper("squeeze")


def test_stop_cancels_pending(arm):
    a = arm.move_to(150, -150, 0)
    arm.clock.advance(a.expected_s + 1e-6)
    b = arm.move_to(150, 150, 0)
    arm.stop()
    assert arm.is_done(a)
    with pytest.raises(ArmError, match="cancelled"):
        arm.is_done(b)


def test_wait_times_out_with_manual_clock(arm):
    m = arm.move_to(150, 150, 0)
    with pytest.raises(hal.MotionTimeout, match="did not finish"):
        arm.wait(m, timeout=m.expected_s / 10)


@pytest.mark.parametrize("uri", ["fake://?speed=0", "fake://?bogus=1", "fake://dofbot",
                                 "fake://?speed=abc"])
def test_bad_fake_uris(uri):
    with pytest.raises((UriError, ArmError)):
        hal.open_arm(uri)


@pytest.mark.parametrize("uri, model, kin", [
    ("fake://", "fake-magician", "MagicianKinematics"),
    ("fake://?model=magician", "fake-magician", "MagicianKinematics"),
    ("fake://?model=dofbot", "fake-dofbot", "DofbotKinematics"),
])
def test_the_fake_says_which_arm_it_fakes(uri, model, kin):
    arm = hal.open_arm(uri)
    info = arm.info()
    assert arm.model == info.model == model
    assert type(arm.kin).__name__ == kin
    assert ("queue" in info.capabilities) == (model == "fake-magician")  # the DOFBOT retargets
    assert ("gripper-angle" in info.capabilities) == (model == "fake-dofbot")
