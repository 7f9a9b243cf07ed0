"""One contract for every arm backend, as pyserial runs one suite against any port URL.

Each backend is opened with ``hal.open_arm(uri)`` against its simulator (the fakes in memory,
the Dobot device simulator over a real pty and loopback UDP, the DOFBOT register-level emulator
on an emulated I2C bus and over a real pty, the closed-loop ``sim://`` world), on one virtual
clock shared by the driver and the device, so motions take no real time. The tests are the same
for all of them; where arms differ they ask the arm (``info().capabilities``, the kinematic
model ``kin``) rather than the backend's name. A ``Rig`` adds what only a test harness can do:
count what reached the device, read the gripper from the device's side and raise an alarm in
the simulator (where the device has alarms at all).
"""

from __future__ import annotations

import math
import sys
import types
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import pytest

import hal
from hal.arm import Motion
from hal.clock import ManualClock
from hal.dobot.kinematics import MagicianKinematics
from hal.dobot.simulator import DobotDevice, PtyServer, UdpServer
from hal.dofbot import bus as dofbot_bus
from hal.dofbot.emulator import DofbotBoard, EmulatedSMBus, SerialPeer
from hal.dofbot.kinematics import DofbotKinematics
from hal.errors import (
    NOT_EXECUTED,
    AlarmError,
    ArmError,
    MotionError,
    MotionTimeout,
    NotSupportedError,
    UnreachableError,
)

SCENE = Path(__file__).resolve().parents[1] / "armsm" / "scenes" / "table.yaml"
FAST_DOBOT = "timeout=0.05&retries=12"
OPTIONAL = ("gripper", "gripper-angle", "suction", "buzzer", "home", "movl", "jump")
FAR = (1000.0, 1000.0, 1000.0, 0.0)  # out of every arm's reach, in any of their frames


@dataclass(frozen=True)
class Family:
    """Targets for the arms of one kinematic model (``type(arm.kin)``), in that model's frame:
    ``reach`` and ``other`` (x, y, z, r: mm, deg) are reachable from the start, ``joints`` a
    joint target (deg) and ``far_joints`` one far enough from the start that the move takes
    most of a second (for stop, timeouts and alarms)."""

    reach: tuple[float, ...]
    other: tuple[float, ...]
    joints: tuple[float, ...]
    far_joints: tuple[float, ...]


FAMILIES = {
    # x forward, y left, z up (mm); joints J1..J4
    MagicianKinematics: Family(reach=(200.0, 60.0, 30.0, 10.0), other=(170.0, -90.0, 10.0, -20.0),
                               joints=(20.0, 30.0, 40.0, 10.0), far_joints=(80.0, 40.0, 40.0, 0.0)),
    # the DOFBOT frame (+y the arm's front); the six servo angles, servo 6 the gripper
    DofbotKinematics: Family(reach=(0.0, 150.0, 100.0, 0.0), other=(50.0, 180.0, 80.0, 10.0),
                             joints=(90.0, 120.0, 30.0, 20.0, 90.0, 30.0),
                             far_joints=(170.0, 60.0, 30.0, 30.0, 150.0, 90.0)),
}


class SyncedClock(ManualClock):
    """A ManualClock that, before it moves on, lets the device catch up with what was sent
    (``sync``). The DOFBOT-SE emulator reads the pty on its own thread and servo writes get no
    answer, so without this a move written just before the clock jumps could start late; on a
    real board handling a frame takes no time on the arm's clock."""

    def __init__(self) -> None:
        super().__init__()
        self.sync: Callable[[], object] | None = None

    def advance(self, seconds: float) -> None:
        if self.sync is not None:
            self.sync()
        super().advance(seconds)


@dataclass
class Rig:
    """An opened arm and what the test harness knows about its device.

    ``sent()``: how many commands/requests have reached the device so far; ``tol_mm`` /
    ``tol_deg``: how close a finished move ends to its target (read-back quantisation);
    ``gripper()``: the gripper as the device has it (a state or the servo angle), or None;
    ``raise_alarm()``: raises an alarm in the device and returns a word its name contains, or
    None where the device has no alarms."""

    arm: hal.Arm
    clock: ManualClock
    sent: Callable[[], int]
    tol_mm: float
    tol_deg: float
    gripper: Callable[[], object] | None = None
    raise_alarm: Callable[[], str] | None = None
    cleanups: list[Callable[[], object]] = field(default_factory=list)

    @property
    def family(self) -> Family:
        return FAMILIES[type(self.arm.kin)]


def _fake(uri: str) -> Rig:
    arm = hal.open_arm(uri)  # virtual time by default (realtime=0)
    return Rig(arm, arm.clock, lambda: len(arm.commands), 1e-6, 1e-6)


def _fake_magician() -> Rig:
    rig = _fake("fake://")
    rig.gripper = lambda: rig.arm.gripper_state

    def alarm() -> str:
        rig.arm.schedule_alarm(0x44)
        return "J3 positive limit"

    rig.raise_alarm = alarm
    return rig


def _fake_dofbot() -> Rig:
    rig = _fake("fake://?model=dofbot")
    rig.gripper = lambda: rig.arm.angles()[5]

    def alarm() -> str:
        rig.arm.schedule_alarm(7)
        return "alarm 7"

    rig.raise_alarm = alarm
    return rig


def _dobot(server: type) -> Rig:
    clock = ManualClock()
    device = DobotDevice(clock=clock)
    srv = server(device).start()
    if server is PtyServer:
        uri = f"dobot+serial://{srv.port}?{FAST_DOBOT}"
    else:
        uri = f"dobot+udp://127.0.0.1:{srv.address[1]}?{FAST_DOBOT}"
    try:
        arm = hal.open_arm(uri, clock=clock)
    except BaseException:
        srv.close()
        raise

    def alarm() -> str:
        device.raise_alarm(0x44)
        return "J3 positive limit"

    return Rig(arm, clock, lambda: device.log.requests, 0.01, 0.01,
               gripper=lambda: device.gripper, raise_alarm=alarm, cleanups=[srv.close])


def _dofbot_i2c(monkeypatch) -> Rig:
    clock = ManualClock()
    board = DofbotBoard(clock)
    # smbus2.SMBus(path) is what dofbot+i2c:// opens; the emulated bus has its interface
    monkeypatch.setitem(sys.modules, "smbus2",
                        types.SimpleNamespace(SMBus=lambda device: EmulatedSMBus(board)))
    arm = hal.open_arm("dofbot+i2c:///dev/i2c-7", clock=clock)
    return Rig(arm, clock, lambda: len(board.trace), 1.0, 0.5, gripper=lambda: board.angle(6))


def _dofbot_serial() -> Rig:
    clock = SyncedClock()
    board = DofbotBoard(clock)
    peer = SerialPeer(board).start()
    try:
        arm = hal.open_arm(peer.uri + "?timeout=0.2", clock=clock)
    except BaseException:
        peer.close()
        raise
    clock.sync = arm.bus.version  # an answered request: every earlier frame was handled

    def sent() -> int:
        clock.sync()
        return sum(1 for e in board.trace
                   if e.op == "request" and e.reg != dofbot_bus.REG_VERSION)

    return Rig(arm, clock, sent, 1.0, 0.5, gripper=lambda: board.angle(6),
               cleanups=[peer.close])


def _sim() -> Rig:
    from hal.simworld import forget_worlds

    forget_worlds()  # a fresh world, whatever ran before
    arm = hal.open_arm(f"sim://{SCENE}")

    def alarm() -> str:
        arm.schedule_alarm(0x11)
        return "no inverse-kinematics solution"

    return Rig(arm, arm.clock, lambda: len(arm.commands), 1e-6, 1e-6,
               gripper=lambda: arm.gripper_state, raise_alarm=alarm, cleanups=[forget_worlds])


#: every arm backend, opened through its URI against its simulator
BACKENDS = {
    "fake-magician": lambda mp: _fake_magician(),        # fake://
    "fake-dofbot": lambda mp: _fake_dofbot(),            # fake://?model=dofbot
    "dobot-pty": lambda mp: _dobot(PtyServer),           # dobot+serial://<pty>
    "dobot-udp": lambda mp: _dobot(UdpServer),           # dobot+udp://127.0.0.1:<port>
    "dofbot-i2c": _dofbot_i2c,                           # dofbot+i2c:///dev/i2c-7 (emulated)
    "dofbot-serial": lambda mp: _dofbot_serial(),        # dofbot+serial://<pty>
    "sim": lambda mp: _sim(),                            # sim://armsm/scenes/table.yaml
}


@pytest.fixture(params=list(BACKENDS))
def rig(request, monkeypatch):
    r = BACKENDS[request.param](monkeypatch)
    try:
        yield r
    finally:
        try:
            r.arm.close()
        finally:
            for cleanup in r.cleanups:
                cleanup()


# ------------------------------------------------------------------------------- helpers


def _xyz(arm: hal.Arm) -> tuple[float, float, float]:
    p = arm.pose()
    return p.x, p.y, p.z


def _at(rig: Rig, target, *, r: bool = True) -> None:
    """The arm's pose is ``target`` (x, y, z[, r]) within the rig's tolerances."""
    p = rig.arm.pose()
    assert math.dist((p.x, p.y, p.z), target[:3]) <= rig.tol_mm, (p, target)
    if r and len(target) > 3:
        assert abs(p.r - target[3]) <= rig.tol_deg, (p, target)


def _joints_at(rig: Rig, joints) -> None:
    got = rig.arm.joints()
    assert all(abs(a - b) <= rig.tol_deg for a, b in zip(got, joints)), (got, joints)


def _nothing_sent(rig: Rig, before: int) -> None:
    assert rig.sent() == before, "something reached the device"


def _run(rig: Rig, motion: Motion, step_s: float = 0.05, limit_s: float = 30.0) -> int:
    """Advance the clock until ``is_done(motion)``; the number of polls it took."""
    polls = 0
    while not rig.arm.is_done(motion):
        rig.clock.advance(step_s)
        polls += 1
        assert polls * step_s < limit_s, f"{motion} never finished"
    return polls


# ------------------------------------------------------------------------------- queries


def test_info_names_the_model_and_its_capabilities(rig):
    info = rig.arm.info()
    assert isinstance(info.model, str) and info.model and info.model == rig.arm.model
    assert isinstance(info.capabilities, frozenset)
    assert info.capabilities == rig.arm.capabilities
    assert all(isinstance(c, str) for c in info.capabilities)
    d = info.as_dict()
    assert d["model"] == info.model and d["capabilities"] == sorted(info.capabilities)


def test_pose_and_joints_are_finite_and_agree_with_the_kinematic_model(rig):
    arm = rig.arm
    pose, joints = arm.pose(), arm.joints()
    assert all(math.isfinite(v) for v in (pose.x, pose.y, pose.z, pose.r, *pose.joints))
    assert joints and all(math.isfinite(v) for v in joints)
    assert len(pose.joints) == len(joints)
    assert all(abs(a - b) <= rig.tol_deg for a, b in zip(pose.joints, joints))
    assert arm.kin is not None and type(arm.kin) in FAMILIES
    fk = arm.kin.forward(joints)
    xyz = (fk.x, fk.y, fk.z) if hasattr(fk, "x") else tuple(fk[:3])
    assert math.dist(xyz, (pose.x, pose.y, pose.z)) <= rig.tol_mm
    assert arm.alarms() == []
    arm.clear_alarms()  # nothing to clear: no error


# ------------------------------------------------------------------------- refusals


def test_unreachable_targets_are_refused_naming_a_limit_and_nothing_is_sent(rig):
    arm = rig.arm
    start = tuple(getattr(arm.pose(), k) for k in "xyzr")
    bad = list(arm.joints())
    bad[0] = 1000.0
    before = rig.sent()
    with pytest.raises(UnreachableError) as info:
        arm.check_target(*FAR)
    assert info.value.limit
    with pytest.raises(UnreachableError) as info:
        arm.move_to(*FAR)
    assert info.value.limit
    with pytest.raises(UnreachableError):
        arm.check_move(start, FAR, "movj")
    with pytest.raises(UnreachableError) as info:
        arm.move_joints(bad)
    assert info.value.limit and "1" in info.value.limit  # the first joint / servo
    _nothing_sent(rig, before)


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_targets_are_refused_before_sending(rig, bad):
    arm = rig.arm
    joints = list(arm.joints())
    before = rig.sent()
    for i in range(4):
        target = list(rig.family.reach)
        target[i] = bad
        with pytest.raises(UnreachableError, match="finite") as info:
            arm.move_to(*target)
        assert "finite" in info.value.limit
        with pytest.raises(UnreachableError, match="finite"):
            arm.check_target(*target)
    for i in range(len(joints)):
        j = list(joints)
        j[i] = bad
        with pytest.raises(UnreachableError, match="finite") as info:
            arm.move_joints(j)
        assert "finite" in info.value.limit
    if "gripper-angle" in arm.capabilities:
        with pytest.raises(UnreachableError):
            arm.gripper_angle(bad)
    _nothing_sent(rig, before)


# --------------------------------------------------------------------------- motions


def test_move_to_returns_a_motion_that_finishes_at_the_target(rig):
    arm, target = rig.arm, rig.family.reach
    m = arm.move_to(*target)
    assert isinstance(m, Motion) and m.target == pytest.approx(target)
    assert m.expected_s > 0
    assert arm.is_done(m) is False  # it returned at once, the arm is on its way
    assert _run(rig, m) > 0
    assert arm.is_done(m) is True  # done stays done
    _at(rig, target)
    arm.wait(m)  # returns at once for a finished motion


def test_wait_blocks_on_the_clock_until_the_target_is_reached(rig):
    arm, fam = rig.arm, rig.family
    t0 = rig.clock.now()
    m = arm.move_to(*fam.other)
    arm.wait(m)
    assert arm.is_done(m)
    assert rig.clock.now() - t0 >= 0.5 * m.expected_s
    _at(rig, fam.other)


def test_move_joints_and_check_target_agree(rig):
    arm, fam = rig.arm, rig.family
    m = arm.move_joints(fam.joints)
    assert isinstance(m, Motion)
    arm.wait(m)
    _joints_at(rig, fam.joints)
    joints = arm.check_target(*fam.reach)  # no motion: the IK of the target
    assert all(math.isfinite(v) for v in joints)
    arm.wait(arm.move_joints(joints))
    _at(rig, fam.reach, r=False)


def test_a_second_motion_queues_or_supersedes_the_first(rig):
    """With a queue (capability ``queue``) motions run in order and each is reported done; an
    arm without one retargets at once, and the motion it superseded is never reported done
    (it would not arrive) nor left waiting for ever: ``ArmError`` says it was superseded."""
    arm, fam = rig.arm, rig.family
    a = arm.move_to(*fam.reach)
    b = arm.move_to(*fam.other)
    if "queue" in arm.capabilities:
        _run(rig, a, step_s=0.01)
        assert not arm.is_done(b)  # b waits behind a
    else:
        with pytest.raises(ArmError, match="superseded"):
            arm.is_done(a)
    arm.wait(b)
    assert arm.is_done(b)
    _at(rig, fam.other)
    if "queue" in arm.capabilities:
        assert arm.is_done(a)
    else:
        with pytest.raises(ArmError, match="superseded"):
            arm.wait(a)
        # the same target sent again (a servo loop does it every frame) supersedes nothing
        c = arm.move_to(*fam.reach)
        d = arm.move_to(*fam.reach)
        arm.wait(d)
        arm.wait(c)
        assert arm.is_done(c) and arm.is_done(d)


def test_wait_with_too_short_a_timeout_raises_motion_timeout(rig):
    arm, fam = rig.arm, rig.family
    m = arm.move_joints(fam.far_joints)
    assert m.expected_s > 0.3
    t0 = rig.clock.now()
    with pytest.raises(MotionTimeout):
        arm.wait(m, timeout=0.05)
    assert rig.clock.now() - t0 < m.expected_s  # it gave up at the timeout
    arm.wait(m)  # the motion itself went on
    _joints_at(rig, fam.far_joints)


def test_stop_halts_and_drops_what_was_sent_before(rig):
    arm, fam = rig.arm, rig.family
    m1 = arm.move_joints(fam.far_joints)
    rig.clock.advance(0.3 * m1.expected_s)
    m2 = arm.move_to(*fam.reach)  # queued behind m1, or retargeting it
    arm.stop()
    rig.clock.advance(0.5)
    held = arm.joints()
    rig.clock.advance(5.0 + m1.expected_s + m2.expected_s)
    assert arm.joints() == pytest.approx(held, abs=rig.tol_deg)  # it stays where it stopped
    assert max(abs(a - b) for a, b in zip(held, fam.far_joints)) > 5.0
    assert math.dist(_xyz(arm), fam.reach[:3]) > 5.0
    # neither is reported done: m2 was cancelled, and so was m1 (or, on an arm without a
    # queue, m2 had superseded it already)
    for m in (m1, m2):
        with pytest.raises(ArmError, match="cancelled" if m is m2 else "cancelled|superseded"):
            arm.is_done(m)
        with pytest.raises(ArmError, match="cancelled" if m is m2 else "cancelled|superseded"):
            arm.wait(m)
    m3 = arm.move_to(*fam.other)  # and the arm takes new motions
    arm.wait(m3)
    _at(rig, fam.other)


def test_a_cancelled_or_superseded_motion_says_sent_not_executed_and_exits_7(rig):
    """Every backend tells how far a motion it will not finish got (``MotionError.sent``), so
    the CLI's exit code is the truth whatever the arm: a motion that ``stop`` cut short or
    dropped, or (on an arm without a queue) that a later one retargeted, was sent and will not
    run: ``sent, not executed``, exit 7 -- never a plain ``ArmError`` (exit 1), never done."""
    from cli.main import EXIT_NOT_EXECUTED, exit_code_for

    arm, fam = rig.arm, rig.family
    m1 = arm.move_joints(fam.far_joints)
    rig.clock.advance(0.3 * m1.expected_s)
    m2 = arm.move_to(*fam.reach)
    superseded = "queue" not in arm.capabilities
    if superseded:
        with pytest.raises(MotionError, match="superseded") as info:
            arm.is_done(m1)
        assert info.value.sent == NOT_EXECUTED
        assert exit_code_for(info.value) == EXIT_NOT_EXECUTED
    arm.stop()
    for m in (m1, m2):
        for ask in (arm.is_done, arm.wait):
            with pytest.raises(MotionError) as info:
                ask(m)
            assert info.value.sent == NOT_EXECUTED, (m, info.value)
            assert str(info.value).endswith(f"[{NOT_EXECUTED}]")
            assert exit_code_for(info.value) == EXIT_NOT_EXECUTED
    arm.wait(arm.move_to(*fam.other))  # and the arm goes on
    _at(rig, fam.other)


def test_a_wait_that_times_out_early_is_no_motion_error(rig):
    """``wait(timeout=...)`` giving up is the caller's deadline, not the motion's failure: a
    plain ``MotionTimeout``, not a ``MotionError`` (the motion runs on and is then done)."""
    arm, fam = rig.arm, rig.family
    m = arm.move_joints(fam.far_joints)
    with pytest.raises(MotionTimeout) as info:
        arm.wait(m, timeout=0.05)
    assert not isinstance(info.value, MotionError)
    arm.wait(m)
    assert arm.is_done(m)


def test_a_motion_that_finished_before_stop_is_still_done(rig):
    arm, fam = rig.arm, rig.family
    m = arm.move_to(*fam.reach)
    rig.clock.advance(m.expected_s + 1.0)  # finished, but nobody asked
    arm.stop()
    assert arm.is_done(m)
    arm.wait(m)
    _at(rig, fam.reach)


def test_an_alarm_stops_the_motion_names_itself_and_can_be_cleared(rig):
    if rig.raise_alarm is None:
        pytest.skip(f"{rig.arm.model}: the device reports no alarms (alarms() is always "
                    "empty), so nothing can raise one")
    arm, fam = rig.arm, rig.family
    m = arm.move_joints(fam.far_joints)
    rig.clock.advance(0.3 * m.expected_s)
    name = rig.raise_alarm()
    with pytest.raises(AlarmError, match=name) as info:
        arm.is_done(m)
    assert info.value.alarms
    with pytest.raises(AlarmError, match=name):
        arm.wait(m)
    assert any(name in str(a) for a in arm.alarms())
    stopped = arm.joints()
    rig.clock.advance(2 * m.expected_s)
    assert arm.joints() == pytest.approx(stopped, abs=rig.tol_deg)  # it does not go on
    with pytest.raises(AlarmError, match=name):  # an active alarm refuses new motions
        arm.move_to(*fam.reach)
    arm.clear_alarms()
    assert arm.alarms() == []
    with pytest.raises(ArmError, match="cancelled"):  # the interrupted motion does not resume
        arm.is_done(m)
    arm.wait(arm.move_to(*fam.reach))
    _at(rig, fam.reach)


def test_close_twice_is_safe(rig):
    rig.arm.close()
    rig.arm.close()


# ------------------------------------------------------------------ optional features


def test_gripper_where_the_arm_has_one(rig):
    arm = rig.arm
    if "gripper" not in arm.capabilities:
        before = rig.sent()
        with pytest.raises(NotSupportedError):
            arm.gripper("close")
        _nothing_sent(rig, before)
        return
    states = {}
    for action in ("close", "open", "close", "off"):
        m = arm.gripper(action)
        assert isinstance(m, Motion)
        arm.wait(m)
        assert arm.is_done(m)
        states.setdefault(action, rig.gripper())
        assert rig.gripper() == states[action]  # the same action, the same device state
    assert len({repr(s) for s in states.values()}) == 3  # and the device saw each change
    with pytest.raises(ValueError):
        arm.gripper("squeeze")


def test_gripper_angle_where_the_gripper_takes_one(rig):
    arm = rig.arm
    before = rig.sent()
    if "gripper-angle" not in arm.capabilities:
        with pytest.raises(NotSupportedError):
            arm.gripper_angle(60.0)
        _nothing_sent(rig, before)
        return
    for bad in (-10.0, 400.0):
        with pytest.raises(UnreachableError):
            arm.gripper_angle(bad)
    _nothing_sent(rig, before)
    for angle in (60.0, 110.0):
        m = arm.gripper_angle(angle)
        assert m.target == (angle,)
        arm.wait(m)
        assert rig.gripper() == pytest.approx(angle, abs=rig.tol_deg)


@pytest.mark.parametrize("feature", ["suction", "buzzer", "home"])
def test_other_optional_features_work_or_are_not_supported(rig, feature):
    arm = rig.arm
    calls = {"suction": lambda: arm.suction(True), "buzzer": lambda: arm.buzzer(0.1),
             "home": arm.home}
    if feature not in arm.capabilities:
        before = rig.sent()
        with pytest.raises(NotSupportedError):
            calls[feature]()
        _nothing_sent(rig, before)
        return
    before = rig.sent()
    result = calls[feature]()
    if isinstance(result, Motion):
        arm.wait(result)
        assert arm.is_done(result)
    assert rig.sent() > before
    if feature == "suction":
        arm.wait(arm.suction(False))


@pytest.mark.parametrize("mode", ["movl", "jump"])
def test_move_modes_beyond_movj_where_the_arm_has_them(rig, mode):
    arm, fam = rig.arm, rig.family
    if mode not in arm.capabilities:
        before = rig.sent()
        with pytest.raises(NotSupportedError):
            arm.move_to(*fam.reach, mode=mode)
        _nothing_sent(rig, before)
        return
    m = arm.move_to(*fam.reach, mode=mode)
    arm.wait(m)
    _at(rig, fam.reach)
    with pytest.raises(ValueError):
        arm.move_to(*fam.reach, mode="teleport")
