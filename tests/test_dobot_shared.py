"""One Dobot, several clients, restarts, and a simulator as strict as the firmware.

Everything runs against the protocol-level simulator over real transports (a pty, loopback UDP):
raw frames through ``hal.dobot.link`` for the simulator's own behaviour, and the real driver
(``hal.open_arm``) for the shared-arm scenarios. "Executed" always comes from the simulator's own
record (``DobotDevice.log``), never from what the driver says.
"""

from __future__ import annotations

import struct
import threading
import time
from collections import Counter

import pytest

import hal
from hal.dobot import protocol as p
from hal.dobot.link import SerialLink, UdpLink
from hal.dobot.simulator import DobotDevice, LinkFaults, PtyServer, UdpServer
from hal.errors import (
    NOT_EXECUTED,
    UNCERTAIN,
    AlarmError,
    DeviceRestarted,
    MotionError,
    MotionNotExecuted,
    MotionTimeout,
    MotionUncertain,
)
from tests.helpers import invoke

FAST = "timeout=0.03&retries=12"

# The command table of shared/reference/dobot-magician.md, transcribed (id, rw, name); the
# getters of its settable parameters use the same id with rw = 0.
REFERENCE = [
    (0, False, "GetDeviceSN"), (0, True, "SetDeviceSN"), (1, False, "GetDeviceName"),
    (1, True, "SetDeviceName"), (2, False, "GetDeviceVersion"), (10, False, "GetPose"),
    (11, True, "ResetPose"), (20, False, "GetAlarmsState"), (20, True, "ClearAllAlarmsState"),
    (30, True, "SetHOMEParams"), (31, True, "SetHOMECmd"), (60, True, "SetEndEffectorParams"),
    (62, True, "SetEndEffectorSuctionCup"), (63, True, "SetEndEffectorGripper"),
    (80, True, "SetPTPJointParams"), (81, True, "SetPTPCoordinateParams"),
    (82, True, "SetPTPJumpParams"), (83, True, "SetPTPCommonParams"), (84, True, "SetPTPCmd"),
    (110, True, "SetWAITCmd"), (240, True, "SetQueuedCmdStartExec"),
    (241, True, "SetQueuedCmdStopExec"), (242, True, "SetQueuedCmdForceStopExec"),
    (245, True, "SetQueuedCmdClear"), (246, False, "GetQueuedCmdCurrentIndex"),
    (247, False, "GetQueuedCmdLeftSpace"),
]
OPTIONALLY_QUEUED = {30, 60, 62, 63, 80, 81, 82, 83}  # "opt. queued" rows: each has a getter

SAMPLE_VALUES = {
    "SetDeviceSN": ("SIM-0002",), "SetDeviceName": ("left",), "ResetPose": (0, 0.0, 0.0),
    "SetHOMEParams": (210.0, 0.0, 40.0, 0.0), "SetHOMECmd": (0,),
    "SetEndEffectorParams": (59.7, 0.0, 0.0), "SetEndEffectorSuctionCup": (1, 1),
    "SetEndEffectorGripper": (1, 1), "SetPTPJointParams": (100.0,) * 8,
    "SetPTPCoordinateParams": (100.0, 100.0, 100.0, 100.0), "SetPTPJumpParams": (20.0, 100.0),
    "SetPTPCommonParams": (50.0, 50.0), "SetPTPCmd": (1, 210.0, 20.0, 30.0, 0.0),
    "SetWAITCmd": (0,), "SetCPParams": (100.0, 50.0, 200.0, 0),
    "SetCPCmd": (1, 205.0, 0.0, 30.0, 50.0), "SetCPLECmd": (0, 2.0, 0.0, 0.0, 20.0),
    "SetIOMultiplexing": (2, 1), "GetIOMultiplexing": (2, 0),
    "SetIODO": (2, 1), "GetIODO": (2, 0), "SetIOPWM": (4, 1000.0, 50.0), "GetIOPWM": (4, 0.0, 0.0),
    "GetIODI": (3, 0), "GetIOADC": (5, 0), "SetEMotor": (0, 1, 1000),
}


def ask(link, name: str, *values, queued: bool = False) -> tuple:
    """One command through a real link; its decoded reply (fails the test on silence)."""
    spec = p.COMMANDS[name]
    frame = p.Frame(spec.id, (p.CTRL_RW if spec.rw else 0) | (p.CTRL_QUEUED if queued else 0),
                    p.request(name, *values, queued=spec.queue != "never" and queued).params)
    rep = link.exchange(frame, lambda f: p.matches(spec, queued, f), timeout=0.5)
    assert rep is not None, f"{name} (queued={queued}) got no answer"
    return p.parse_reply(spec, rep, queued)


@pytest.fixture
def dev():
    return DobotDevice(time_scale=25.0)


@pytest.fixture
def udp(dev):
    srv = UdpServer(dev).start()
    link = UdpLink("127.0.0.1", srv.address[1], timeout=0.2)
    yield link
    link.close()
    srv.close()


# ----------------------------------------------------------------------- the simulator


def test_the_table_covers_the_reference_and_its_getters():
    by_id = {(s.id, s.rw): s.name for s in p.COMMANDS.values()}
    for cmd_id, rw, name in REFERENCE:
        assert by_id[(cmd_id, rw)] == name
    for cmd_id in OPTIONALLY_QUEUED:
        assert by_id[(cmd_id, False)].startswith("Get")


@pytest.mark.parametrize("name", sorted(p.COMMANDS))
def test_every_command_gets_an_answer(dev, udp, name):
    """Each command of the table, in every form a client may send it (queued and unqueued
    where the table allows, motions also unqueued as magician_ros2 sends them), is answered
    with its id and ctrl and a reply that decodes."""
    spec = p.COMMANDS[name]
    values = SAMPLE_VALUES.get(name, ())
    ask(udp, "SetQueuedCmdStartExec")
    forms = {"never": [False], "optional": [False, True], "always": [True, False]}[spec.queue]
    for queued in forms:
        got = ask(udp, name, *values, queued=queued)
        if queued:
            assert got[0] > 0  # the queue index
        elif spec.reply == "":
            assert got == ()
        elif spec.reply in ("bits", "str"):
            assert len(got) == 1
        else:
            assert len(got) == len(struct.unpack(spec.reply, bytes(struct.calcsize(spec.reply))))


def test_getters_read_back_what_was_set(dev, udp):
    ask(udp, "SetEndEffectorParams", 59.5, 1.0, -2.0)
    assert ask(udp, "GetEndEffectorParams") == pytest.approx((59.5, 1.0, -2.0))
    ask(udp, "SetHOMEParams", 210.0, 5.0, 40.0, 1.0)
    assert ask(udp, "GetHOMEParams") == pytest.approx((210.0, 5.0, 40.0, 1.0))
    ask(udp, "SetPTPJointParams", *range(1, 9))
    assert ask(udp, "GetPTPJointParams") == pytest.approx(tuple(range(1, 9)))
    ask(udp, "SetPTPCommonParams", 30.0, 40.0)
    assert ask(udp, "GetPTPCommonParams") == pytest.approx((30.0, 40.0))
    ask(udp, "SetEndEffectorGripper", 1, 1)
    assert ask(udp, "GetEndEffectorGripper") == (1, 1)
    ask(udp, "SetEndEffectorSuctionCup", 1, 0)
    assert ask(udp, "GetEndEffectorSuctionCup") == (1, 0)
    ask(udp, "SetIODO", 7, 1)
    assert ask(udp, "GetIODO", 7, 0) == (7, 1)
    assert ask(udp, "GetIODO", 8, 0) == (8, 0)
    ask(udp, "SetIOPWM", 4, 500.0, 25.0)
    assert ask(udp, "GetIOPWM", 4, 0.0, 0.0) == pytest.approx((4, 500.0, 25.0))
    assert ask(udp, "GetIOADC", 5, 0) == (5, 0)


@pytest.mark.parametrize(("name", "values", "where"), [
    ("SetPTPCmd", (1, 180.0, -40.0, 20.0, 5.0), (180.0, -40.0, 20.0, 5.0)),
    ("SetHOMECmd", (0,), (200.0, 0.0, 50.0, 0.0)),
    ("SetCPCmd", (1, 190.0, 30.0, 10.0, 50.0), None),
])
def test_unqueued_motions_run_at_once(dev, udp, name, values, where):
    ask(udp, "SetPTPCmd", 1, 230.0, 40.0, 0.0, 0.0, queued=True)  # somewhere else first
    ask(udp, "SetQueuedCmdStartExec")
    dev.clock.sleep(0.3)
    before = ask(udp, "GetQueuedCmdCurrentIndex")
    assert ask(udp, name, *values) == ()  # no queue index: it bypasses the queue
    dev.clock.sleep(0.5)
    pose = ask(udp, "GetPose")
    if where is None:
        where = (*values[1:4], pose[3])
    assert pose[:4] == pytest.approx(where, abs=1e-3)
    assert ask(udp, "GetQueuedCmdCurrentIndex") == before
    assert (None, name, values) in dev.log.executed


def test_unqueued_motion_runs_even_with_the_queue_stopped_but_not_with_an_alarm(dev, udp):
    ask(udp, "SetPTPCmd", 1, 180.0, 0.0, 20.0, 0.0)  # executor never started
    dev.clock.sleep(0.5)
    assert ask(udp, "GetPose")[:3] == pytest.approx((180.0, 0.0, 20.0), abs=1e-3)
    dev.raise_alarm(0x44)
    ask(udp, "SetPTPCmd", 1, 220.0, 0.0, 20.0, 0.0)
    dev.clock.sleep(0.5)
    assert ask(udp, "GetPose")[:3] == pytest.approx((180.0, 0.0, 20.0), abs=1e-3)
    assert dev.log.refused == [("SetPTPCmd", (1, 220.0, 0.0, 20.0, 0.0))]


def test_an_alarm_can_be_cleared_while_its_move_heads_the_queue(dev, udp):
    ask(udp, "SetQueuedCmdStartExec")
    (bad,) = ask(udp, "SetPTPCmd", 1, 500.0, 0.0, 0.0, 0.0, queued=True)  # out of reach
    (good,) = ask(udp, "SetPTPCmd", 1, 210.0, 0.0, 30.0, 0.0, queued=True)
    (bits,) = ask(udp, "GetAlarmsState")
    assert [a.code for a in p.decode_alarms(bits)] == [0x11]
    ask(udp, "ClearAllAlarmsState")
    dev.clock.sleep(0.3)
    assert p.decode_alarms(ask(udp, "GetAlarmsState")[0]) == []  # it stays cleared
    assert ask(udp, "GetQueuedCmdCurrentIndex")[0] < bad  # nothing ran meanwhile
    # StartExec alone retries the failing move: the alarm comes back
    ask(udp, "SetQueuedCmdStartExec")
    assert [a.code for a in p.decode_alarms(ask(udp, "GetAlarmsState")[0])] == [0x11]
    # the documented cancel drops it: clear the alarm, ForceStopExec, Clear, StartExec
    for name in ("ClearAllAlarmsState", "SetQueuedCmdForceStopExec", "SetQueuedCmdClear",
                 "SetQueuedCmdStartExec"):
        ask(udp, name)
    assert p.decode_alarms(ask(udp, "GetAlarmsState")[0]) == []
    (nxt,) = ask(udp, "SetPTPCmd", 1, 210.0, 0.0, 30.0, 0.0, queued=True)
    dev.clock.sleep(0.5)
    assert ask(udp, "GetQueuedCmdCurrentIndex") == (nxt,)
    assert [i for i, _, _ in dev.log.executed] == [nxt]  # neither bad nor good ever ran
    assert good < nxt


def test_two_clients_share_one_arm_and_one_queue(dev):
    """A serial client on a pty and a UDP client: one queue, one arm, indices interleaved."""
    with PtyServer(dev) as pty, UdpServer(dev) as srv:
        a = SerialLink(pty.port, timeout=0.2)
        b = UdpLink("127.0.0.1", srv.address[1], timeout=0.2)
        try:
            ask(a, "SetQueuedCmdStartExec")
            (ia,) = ask(a, "SetPTPCmd", 1, 210.0, 0.0, 30.0, 0.0, queued=True)
            (ib,) = ask(b, "SetPTPCmd", 1, 190.0, 50.0, 30.0, 0.0, queued=True)
            assert ib == ia + 1
            dev.clock.sleep(1.0)
            assert ask(a, "GetQueuedCmdCurrentIndex") == ask(b, "GetQueuedCmdCurrentIndex")
            assert ask(a, "GetPose")[:3] == pytest.approx((190.0, 50.0, 30.0), abs=1e-3)
            assert dev.log.origin[ia] == pty.port and dev.log.origin[ib] != pty.port
        finally:
            a.close()
            b.close()


def test_restart_resets_the_queue_index_and_settings(dev, udp):
    ask(udp, "SetQueuedCmdStartExec")
    ask(udp, "SetEndEffectorParams", 59.7, 0.0, 0.0)
    for _ in range(3):
        ask(udp, "SetWAITCmd", 0, queued=True)
    dev.restart()
    assert ask(udp, "GetQueuedCmdCurrentIndex") == (0,)
    assert ask(udp, "GetEndEffectorParams") == (0.0, 0.0, 0.0)
    (i,) = ask(udp, "SetWAITCmd", 0, queued=True)
    assert i == 1
    dev.clock.sleep(0.1)
    assert ask(udp, "GetQueuedCmdCurrentIndex") == (0,)  # stopped until StartExec


# ------------------------------------------------------------------- a shared arm that never lies


def executed(dev: DobotDevice) -> set[int]:
    """Queue indices the simulator really started (its own record)."""
    return {i for i, _, _ in dev.log.executed if i is not None}


def settle(arm, motions, timeout: float = 10.0) -> dict[str, list]:
    """Wait for each motion; {"done": [...], MotionError class name: [...]} (never both)."""
    out: dict[str, list] = {"done": []}
    for m in motions:
        try:
            arm.wait(m, timeout=timeout)
        except MotionError as exc:
            assert exc.sent in (NOT_EXECUTED, UNCERTAIN)
            out.setdefault(type(exc).__name__, []).append(m)
        else:
            out["done"].append(m)
    return out


FAR = [(150.0, -150.0, 0.0), (150.0, 150.0, 0.0), (250.0, 0.0, 80.0), (150.0, -150.0, 60.0),
       (180.0, 120.0, -20.0)]


@pytest.mark.parametrize("run", range(4))
def test_a_second_clients_connect_never_makes_moves_done(serve_sim, run):
    """The issue's scenario: five moves queued, a second client connects (it clears the
    queue). Whatever the timing, a move is reported done only if the arm ran it."""
    dev = DobotDevice(time_scale=3.0)
    _, uri_a = serve_sim("serial", dev)
    _, uri_b = serve_sim("udp", dev)
    a = hal.open_arm(uri_a)
    moves = [a.move_to(*t) for t in FAR]
    dev.clock.sleep(0.05 * run)
    b = hal.open_arm(uri_b)
    got = settle(a, moves)
    ran = executed(dev)
    assert all(m.index in ran for m in got["done"])  # 0 false "done"
    assert len(got["done"]) <= 1  # at most the move that was running when the queue cleared
    assert sum(len(v) for k, v in got.items() if k != "done") >= 4
    # and the first client goes on working, at its target
    a.wait(a.move_to(210, 20, 30), timeout=10)
    pose = a.pose()
    assert (pose.x, pose.y, pose.z) == pytest.approx((210, 20, 30), abs=0.01)
    a.close()
    b.close()


def test_a_clear_seen_while_waiting_is_not_executed(serve_sim):
    dev = DobotDevice(time_scale=2.0)
    srv, uri = serve_sim("udp", dev)
    a = hal.open_arm(uri)
    moves = [a.move_to(*t) for t in FAR[:3]]
    assert not a.is_done(moves[0])
    other = UdpLink("127.0.0.1", srv.address[1], timeout=0.2)
    ask(other, "SetQueuedCmdClear")  # the running move goes on, the others are dropped
    got = settle(a, moves)
    other.close()
    assert [m.index for m in got["done"]] == [moves[0].index]
    assert got["MotionNotExecuted"] == moves[1:]
    assert executed(dev) >= {moves[0].index} and not executed(dev) & {m.index for m in moves[1:]}
    assert a.events["clears"] == 1


def test_an_external_stop_is_never_done(serve_sim):
    """``armsm arm stop`` from another shell: a second driver (without clearing at connect)
    stops the arm mid-move. The first's wait must not return normally away from its target."""
    dev = DobotDevice(time_scale=1.0)
    _, uri_a = serve_sim("serial", dev)
    _, uri_b = serve_sim("udp", dev)
    a = hal.open_arm(uri_a)
    m = a.move_to(150, 150, 0)
    dev.clock.sleep(0.1)
    b = hal.open_arm(uri_b + "&clear=0")
    b.stop()
    with pytest.raises(MotionError) as info:
        a.wait(m, timeout=10)
    assert info.value.sent in (NOT_EXECUTED, UNCERTAIN)
    pose = a.pose()
    assert abs(pose.y - 150) > 5  # it really is away from the target
    a.close()
    b.close()


def test_a_paused_queue_is_never_done(serve_sim):
    """SetQueuedCmdStopExec from another client: the move never starts; wait times out (or
    says it was not executed), it never returns normally."""
    dev = DobotDevice(time_scale=5.0)
    srv, uri = serve_sim("udp", dev)
    a = hal.open_arm(uri)
    other = UdpLink("127.0.0.1", srv.address[1], timeout=0.2)
    ask(other, "SetQueuedCmdStopExec")
    m = a.move_to(150, 150, 0)
    with pytest.raises((MotionTimeout, MotionError)):
        a.wait(m, timeout=1.0)
    assert m.index not in executed(dev)
    other.close()
    a.close()


def test_another_clients_tool_is_undone_before_the_next_move(serve_sim):
    dev = DobotDevice(time_scale=25.0)
    _, uri_a = serve_sim("serial", dev)
    _, uri_b = serve_sim("udp", dev)
    a = hal.open_arm(uri_a)
    a.wait(a.move_to(200, 0, 40), timeout=10)
    b = hal.open_arm(uri_b + "&tool=0")
    assert dev.kin.tool_mm == (0.0, 0.0, 0.0)
    a.wait(a.move_to(220, 30, 20), timeout=10)
    # where the tool really is: the joints through the first client's own tool model (the
    # firmware's pose would agree with any tool it was told)
    tip = a.kin.forward(a.pose().joints)
    assert tuple(tip[:3]) == pytest.approx((220, 30, 20), abs=0.01)
    assert dev.kin.tool_mm == pytest.approx((59.7, 0.0, 0.0))
    assert a.events["reasserted"] >= 1
    a.close()
    b.close()


def test_a_restart_is_reported_and_its_moves_never_run_later(serve_sim):
    dev = DobotDevice(time_scale=2.0)
    _, uri_a = serve_sim("serial", dev)
    _, uri_b = serve_sim("udp", dev)
    a = hal.open_arm(uri_a)
    moves = [a.move_to(*t) for t in FAR[:3]]
    dev.clock.sleep(0.05)
    dev.restart()
    before = len(dev.log.executed)
    for m in moves:
        with pytest.raises(DeviceRestarted) as info:
            a.wait(m, timeout=10)
        assert "restarted" in str(info.value)
    assert a.events["restarts"] == 1
    # another client comes along later (keeping the queue): none of the failed moves runs
    b = hal.open_arm(uri_b + "&clear=0")
    b.wait(b.move_to(200, 0, 40), timeout=10)
    dev.clock.sleep(0.5)
    after = [params[1:4] for _, name, params in dev.log.executed[before:] if name == "SetPTPCmd"]
    assert after == [(200.0, 0.0, 40.0)]  # b's move, and nothing of a's
    # and the first client works again, with its tool
    a.wait(a.move_to(210, -20, 30), timeout=10)
    pose = a.pose()
    assert (pose.x, pose.y, pose.z) == pytest.approx((210, -20, 30), abs=0.01)
    a.close()
    b.close()


def test_a_restart_while_idle_does_not_break_the_next_move(serve_sim):
    dev = DobotDevice(time_scale=25.0)
    _, uri = serve_sim("udp", dev)
    a = hal.open_arm(uri)
    a.wait(a.move_to(200, 0, 40), timeout=10)
    dev.restart()
    a.wait(a.move_to(210, 30, 20), timeout=10)  # not "stopped answering", not a timeout
    pose = a.pose()
    assert (pose.x, pose.y, pose.z) == pytest.approx((210, 30, 20), abs=0.01)
    assert a.events["restarts"] == 1


def test_a_reply_below_the_last_index_after_a_restart_is_a_restart(serve_sim):
    """The restart happens between the driver's checks and its move: the move's reply comes
    back with index 1. Reported as a restart (not "stopped answering"), and the move does not
    run later."""
    dev = DobotDevice(time_scale=25.0)
    faults = LinkFaults()
    srv, uri = serve_sim("udp", dev, faults)
    a = hal.open_arm(uri)
    a.wait(a.move_to(200, 0, 40), timeout=10)
    faults.restart_before = srv.frames + 5  # the move's request, after the preflight checks
    with pytest.raises(DeviceRestarted) as info:
        a.move_to(210, 30, 20)
    assert info.value.sent == NOT_EXECUTED
    dev.clock.sleep(0.3)
    assert not any(name == "SetPTPCmd" and params[1] == 210.0 for _, name, params
                   in dev.log.executed)
    a.wait(a.move_to(210, 30, 20), timeout=10)


def test_a_corrupted_move_that_passes_the_checksum_is_not_done(serve_sim):
    """Two bit flips that cancel in the additive checksum make the arm run another valid move;
    the pose read back at the end says so."""
    dev = DobotDevice(time_scale=25.0)
    faults = LinkFaults()
    srv, uri = serve_sim("udp", dev, faults)
    a = hal.open_arm(uri)
    faults.twin_flips = frozenset({srv.frames + 5})  # the move, after the preflight checks
    m = a.move_to(210, 0, 30)
    with pytest.raises((MotionUncertain, AlarmError)):
        a.wait(m, timeout=10)
    ran = [params for i, name, params in dev.log.executed if i == m.index]
    assert not ran or tuple(ran[0][1:4]) != (210.0, 0.0, 30.0)
    assert a.events["off_target"] == (1 if ran else 0)


def _xyz(values) -> tuple[float, ...]:
    return tuple(round(float(v), 2) for v in values[:3])


def _client(origin) -> object:
    return tuple(origin) if isinstance(origin, (tuple, list)) else origin


@pytest.mark.slow
def test_two_clients_at_30_percent_loss_never_report_a_move_that_did_not_run(serve_sim):
    """Two drivers take turns on one arm, both links losing 30 % of requests and replies:
    every move reported done ran (the simulator's record), whatever else is reported."""
    dev = DobotDevice(time_scale=40.0)
    srv_a, uri_a = serve_sim("serial", dev, LinkFaults(request_loss=0.3, reply_loss=0.3, seed=3))
    _, uri_b = serve_sim("udp", dev, LinkFaults(request_loss=0.3, reply_loss=0.3, seed=4))
    a = hal.open_arm(uri_a.replace("retries=12", "retries=30"))
    b = hal.open_arm(uri_b.replace("retries=12", "retries=30"))
    client = {True: srv_a.port, False: _client(b.link.sock.getsockname())}
    done, failed = Counter(), 0
    for k in range(10):
        sent = []
        for j, arm in enumerate((a, b)):  # both queue, then both wait: their moves interleave
            t = FAR[(k + 2 * j) % len(FAR)]
            try:
                sent.append((arm, arm.move_to(t[0] + k % 7, t[1], t[2])))
            except MotionError:
                failed += 1
        for arm, m in sent:
            try:
                arm.wait(m, timeout=10)
            except MotionError:
                failed += 1
            else:
                done[(client[arm is a], _xyz(m.target))] += 1
    # what ran, by client and target, from the simulator's own record (an index alone could be
    # the other client's move)
    ran = Counter((_client(dev.log.origin[i]), _xyz(params[1:4]))
                  for i, name, params in dev.log.executed if name == "SetPTPCmd" and i is not None)
    false_done = {k: n - ran[k] for k, n in done.items() if n > ran[k]}
    assert false_done == {}
    assert sum(done.values()) >= 5  # and the arms still get work done
    a.close()
    b.close()


# ------------------------------------------------------------------------- the CLI's exit codes


def _after_queued(dev: DobotDevice, action) -> threading.Thread:
    """Run ``action`` on another thread once the device has a move queued."""

    def watch():
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline:
            if any(name == "SetPTPCmd" for _, name, _ in dev.log.queued):
                time.sleep(0.1)
                action()
                return
            time.sleep(0.005)

    t = threading.Thread(target=watch, daemon=True)
    t.start()
    return t


def test_cli_move_stopped_by_another_client_exits_7(serve_sim):
    dev = DobotDevice(time_scale=1.0)
    srv, uri = serve_sim("udp", dev)
    other = UdpLink("127.0.0.1", srv.address[1], timeout=0.2)

    def stop_and_clear():
        ask(other, "SetQueuedCmdForceStopExec")
        ask(other, "SetQueuedCmdClear")
        ask(other, "SetQueuedCmdStartExec")

    t = _after_queued(dev, stop_and_clear)
    r = invoke("arm", "--hal", uri, "move", "150", "150", "0")
    t.join()
    other.close()
    assert r.exit_code == 7, r.output
    assert "[sent, not executed]" in r.output and "Traceback" not in r.output


def test_cli_move_lost_in_a_restart_exits_8(serve_sim):
    dev = DobotDevice(time_scale=1.0)
    _, uri = serve_sim("udp", dev)
    t = _after_queued(dev, dev.restart)
    r = invoke("arm", "--hal", uri, "move", "150", "150", "0")
    t.join()
    assert r.exit_code == 8, r.output
    assert "restarted" in r.output and "[uncertain]" in r.output


def test_exit_codes_tell_how_far_a_motion_got():
    from cli.main import exit_code_for
    from hal.errors import MotionInterrupted, MotionLinkLost, MotionNotSent, NotRespondingError

    assert exit_code_for(MotionNotExecuted("x")) == 7
    assert exit_code_for(MotionInterrupted("x")) == 7
    assert exit_code_for(DeviceRestarted("x", sent=NOT_EXECUTED)) == 7
    assert exit_code_for(MotionUncertain("x")) == 8
    assert exit_code_for(DeviceRestarted("x", sent=UNCERTAIN)) == 8
    assert exit_code_for(MotionLinkLost("x")) == 8  # not 4: it had been sent
    assert exit_code_for(NotRespondingError("x")) == 4
    assert exit_code_for(MotionNotSent("x")) == 4
    assert MotionNotSent("x").sent == "not sent"


def test_a_link_lost_after_the_move_went_out_is_uncertain_not_no_answer(serve_sim):
    """The arm takes the move, then nothing more comes back: it may well be moving (here it
    is), so this is "uncertain" (exit 8), not "not answering, nothing sent" (exit 4)."""
    from cli.main import exit_code_for
    from hal.errors import MotionLinkLost, NotRespondingError

    dev = DobotDevice(time_scale=25.0)
    faults = LinkFaults()
    srv, uri = serve_sim("udp", dev, faults)
    a = hal.open_arm(uri.replace("retries=12", "retries=2"))
    faults.drop_replies = frozenset(range(srv.frames + 5, srv.frames + 10_000))  # from the move
    with pytest.raises(MotionLinkLost) as info:
        a.move_to(210, 0, 30)
    assert exit_code_for(info.value) == 8
    assert any(name == "SetPTPCmd" for _, name, _ in dev.log.queued)  # it had been sent
    # and silence before anything was queued is "not sent" (exit 4)
    faults.drop_replies = frozenset()
    faults.drop_requests = frozenset(range(srv.frames, srv.frames + 10_000))
    queued = len(dev.log.queued)
    with pytest.raises(NotRespondingError, match="not sent") as info:
        a.move_to(200, 0, 40)
    assert not isinstance(info.value, MotionError) and exit_code_for(info.value) == 4
    assert len(dev.log.queued) == queued
