"""The Dobot driver end to end against the protocol-level simulator, over a real pty and a
loopback UDP socket: no mocks between the driver and the bytes."""

from __future__ import annotations

import socket
import threading
import time

import pytest

import hal
from hal.dobot.protocol import COMMANDS, StreamDecoder, reply
from hal.dobot.simulator import DobotDevice, LinkFaults, TcpServer
from hal.errors import (
    AlarmError,
    ArmError,
    NotRespondingError,
    UnreachableError,
    UriError,
)

#: requests move_to sends before the move: alarms, current index, free space, tool, speed
PREFLIGHT = 5
TARGETS = [(200.0 + (i % 5) * 10, -60.0 + i * 4, 30.0 + (i % 3) * 15, float(i % 4) * 5)
           for i in range(30)]


def executed_moves(dev: DobotDevice) -> list[tuple[float, ...]]:
    return [tuple(round(v, 3) for v in params[1:]) for _, name, params in dev.log.executed
            if name == "SetPTPCmd"]


def test_info_pose_and_move(sim):
    dev, _, arm = sim
    info = arm.info()
    assert info.serial == dev.serial and info.firmware == "3.7.0"
    assert {"gripper", "suction", "home"} <= info.capabilities
    m = arm.move_to(210, 30, 40, 10)
    arm.wait(m, timeout=10)
    pose = arm.pose()
    assert (pose.x, pose.y, pose.z, pose.r) == pytest.approx((210, 30, 40, 10), abs=1e-3)
    assert len(pose.joints) == 4
    assert executed_moves(dev) == [(210.0, 30.0, 40.0, 10.0)]


def test_connect_configures_the_arm(sim):
    dev, _, arm = sim
    assert dev.exec_enabled
    assert dev.kin.tool_mm == pytest.approx((59.7, 0.0, 0.0))
    assert dev.ratio == (50.0, 50.0)


def test_motion_is_not_done_until_the_arm_arrives(sim):
    dev, _, arm = sim
    dev.time_scale = 1.0  # about 0.5 s, so the first poll surely comes before the arrival
    m = arm.move_to(150, -150, 20)
    assert not arm.is_done(m)
    arm.wait(m, timeout=10)
    assert arm.is_done(m)


def test_joints_home_and_modes(sim):
    dev, _, arm = sim
    arm.wait(arm.move_joints([10, 20, 30, 5]), timeout=10)
    assert arm.pose().joints == pytest.approx((10, 20, 30, 5), abs=1e-3)
    arm.wait(arm.move_to(220, 0, 20, mode="movl"), timeout=10)
    arm.wait(arm.move_to(180, 80, 10, mode="jump"), timeout=10)
    assert arm.pose().z == pytest.approx(10, abs=1e-3)
    arm.wait(arm.home(), timeout=10)
    assert (arm.pose().x, arm.pose().z) == pytest.approx((200, 50), abs=1e-3)
    modes = [params[0] for _, name, params in dev.log.executed if name == "SetPTPCmd"]
    assert modes == [4, 2, 0]
    assert any(name == "SetHOMECmd" for _, name, _ in dev.log.executed)


def test_gripper_and_suction_switch_off(sim):
    dev, _, arm = sim
    arm.wait(arm.gripper("close"), timeout=5)
    assert dev.gripper == (1, 1)
    arm.wait(arm.gripper("open"), timeout=5)
    assert dev.gripper == (1, 0)
    arm.wait(arm.gripper("off"), timeout=5)
    assert dev.gripper == (0, 0)  # the pump is really off, not just "open"
    arm.wait(arm.suction(True), timeout=5)
    assert dev.suction == (1, 1)
    arm.wait(arm.suction(False), timeout=5)
    assert dev.suction == (0, 0)


@pytest.mark.parametrize(
    ("target", "limit"),
    [((500, 0, 50), "reach"), ((200, 0, float("nan")), "z finite"), ((0, 0, 50), "reach")],
)
def test_unreachable_target_sends_nothing(sim, target, limit):
    dev, _, arm = sim
    before = dev.log.requests
    with pytest.raises(UnreachableError) as err:
        arm.move_to(*target)
    assert limit in err.value.limit
    assert dev.log.requests == before


def test_joint_limit_refused_before_sending(sim):
    dev, _, arm = sim
    before = dev.log.requests
    with pytest.raises(UnreachableError, match="J2"):
        arm.move_joints([0, 95, 10, 0])
    with pytest.raises(UnreachableError):
        arm.move_joints([0, 10, 10])
    assert dev.log.requests == before


def test_straight_line_through_unreachable_region_refused(sim):
    dev, _, arm = sim
    # at z = -100 the tool reaches radii ~174..289 mm: the straight line dips inside
    arm.wait(arm.move_to(160, -120, -100), timeout=10)
    before = dev.log.requests
    with pytest.raises(UnreachableError, match="along"):
        arm.move_to(160, 120, -100, mode="movl")
    assert dev.log.requests == before


def test_alarm_while_waiting_names_the_alarm(sim):
    dev, _, arm = sim
    dev.time_scale = 1.0  # a real-time motion (about 0.5 s), so the alarm comes mid-move
    m = arm.move_to(150, 150, 0)
    assert not arm.is_done(m)
    dev.raise_alarm(0x44)
    with pytest.raises(AlarmError, match="J3 positive limit") as err:
        arm.wait(m, timeout=10)
    assert [a.code for a in err.value.alarms] == [0x44]
    # an active alarm refuses the next motion before it is sent
    with pytest.raises(AlarmError):
        arm.move_to(200, 0, 50)
    arm.clear_alarms()
    assert arm.alarms() == []
    arm.wait(arm.move_to(200, 0, 50), timeout=10)


def test_stop_cancels_queued_motions(sim):
    dev, _, arm = sim
    dev.time_scale = 1.0
    first = arm.move_to(150, -150, 0)
    second = arm.move_to(150, 150, 0)
    arm.stop()
    with pytest.raises(ArmError, match="cancelled"):
        arm.is_done(second)
    assert not dev.queue
    # the arm keeps working after a stop
    arm.wait(arm.move_to(200, 0, 50), timeout=10)
    assert first.index < second.index


@pytest.mark.parametrize("seed", [1, 2])
@pytest.mark.slow
def test_exactly_once_under_20_percent_loss(link_kind, seed, serve_sim):
    dev = DobotDevice(time_scale=40.0)
    faults = LinkFaults(request_loss=0.2, reply_loss=0.2, seed=seed)
    if link_kind == "serial":
        faults.garbage, faults.corrupt = 0.2, 0.1
    _, uri = serve_sim(link_kind, dev, faults)
    arm = hal.open_arm(uri)
    for t in TARGETS:
        arm.wait(arm.move_to(*t), timeout=20)
    # every move ran exactly once, in order, and the losses really happened
    assert executed_moves(dev) == [tuple(round(v, 3) for v in t) for t in TARGETS]
    assert arm.stats["lost_replies"] >= 3
    arm.close()


@pytest.mark.slow
def test_many_ambiguous_losses_never_duplicate(serve_sim):
    """Heavy loss makes lost probes (the ambiguous case) common; still exactly once."""
    dev = DobotDevice(time_scale=40.0)
    _, uri = serve_sim("udp", dev, LinkFaults(request_loss=0.35, reply_loss=0.35, seed=7))
    arm = hal.open_arm(uri.replace("retries=12", "retries=30"))
    for t in TARGETS[:15]:
        arm.wait(arm.move_to(*t), timeout=20)
    assert executed_moves(dev) == [tuple(round(v, 3) for v in t) for t in TARGETS[:15]]
    assert arm.stats["lost_replies"] >= 3


@pytest.mark.parametrize(
    ("lose", "ran_first_time"),
    [
        # the move's reply is lost (it was queued), then the first probe's request is lost
        ({"drop_replies": {0}, "drop_requests": {1}}, True),
        # the move's request is lost (never queued), then the first probe's reply is lost
        ({"drop_requests": {0}, "drop_replies": {1}}, False),
    ],
)
def test_ambiguous_loss_is_resolved_from_where_the_arm_ends(link_kind, serve_sim, lose,
                                                            ran_first_time):
    """One of two unanswered commands was queued, but which? The driver waits for the queue to
    run and compares the arm's joints with the target and the start."""
    dev = DobotDevice(time_scale=25.0)
    faults = LinkFaults()
    srv, uri = serve_sim(link_kind, dev, faults)
    arm = hal.open_arm(uri)
    n = srv.frames + PREFLIGHT  # move_to checks the arm first, then sends the move
    faults.drop_requests = frozenset(n + i for i in lose.get("drop_requests", ()))
    faults.drop_replies = frozenset(n + i for i in lose.get("drop_replies", ()))
    arm.wait(arm.move_to(210, -30, 40), timeout=10)
    assert executed_moves(dev) == [(210.0, -30.0, 40.0, 0.0)]
    assert arm.stats["resolved_by_pose"] == 1
    assert arm.stats["resent"] == (0 if ran_first_time else 1)


def test_clean_loss_of_a_reply_is_resolved_by_one_probe(serve_sim):
    dev = DobotDevice(time_scale=25.0)
    faults = LinkFaults()
    srv, uri = serve_sim("udp", dev, faults)
    arm = hal.open_arm(uri)
    faults.drop_replies = frozenset({srv.frames + PREFLIGHT})  # after move_to's checks
    arm.wait(arm.move_to(210, -30, 40), timeout=10)
    assert executed_moves(dev) == [(210.0, -30.0, 40.0, 0.0)]
    assert arm.stats == {"lost_replies": 1, "resent": 0, "probes": 2, "resolved_by_pose": 0}


def test_device_that_does_not_answer(link_kind, serve_sim):
    dev = DobotDevice()
    dev.responding = False
    _, uri = serve_sim(link_kind, dev)
    with pytest.raises(NotRespondingError, match="did not answer"):
        hal.open_arm(uri.replace("retries=12", "retries=1"))


def test_device_that_drops_out_mid_session(sim):
    dev, _, arm = sim
    m = arm.move_to(150, -150, 0)
    dev.responding = False
    arm.config.retries = 1
    with pytest.raises(NotRespondingError):
        arm.wait(m, timeout=5)


def test_udp_ignores_replies_from_other_addresses():
    """A peer that answers every request only after a rogue address has sent a well-formed
    GetPose reply with a pose the arm is not in: the link must take the real one."""
    dev = DobotDevice(time_scale=25.0)
    peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    peer.bind(("127.0.0.1", 0))
    peer.settimeout(0.05)
    rogue = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rogue.bind(("127.0.0.1", 0))
    forged = reply(COMMANDS["GetPose"], False, 999.0, 999.0, 999.0, 0, 0, 0, 0, 0).encode()
    stop = threading.Event()

    def serve():
        dec = StreamDecoder()
        while not stop.is_set():
            try:
                data, addr = peer.recvfrom(2048)
            except TimeoutError:
                continue
            dec.reset()
            for frame in dec.feed(data):
                rogue.sendto(forged, addr)  # first the forgery, from another port
                time.sleep(0.01)
                answer = dev.handle(frame)
                if answer is not None:
                    peer.sendto(answer.encode(), addr)

    t = threading.Thread(target=serve, daemon=True)
    t.start()
    try:
        arm = hal.open_arm(f"dobot+udp://127.0.0.1:{peer.getsockname()[1]}?timeout=0.3")
        pose = arm.pose()
        expected = dev.kin.forward(dev.joints)
        assert (pose.x, pose.y, pose.z) == pytest.approx(expected[:3], abs=1e-3)
        assert arm.link.rejected > 0
        arm.close()
    finally:
        stop.set()
        t.join()
        peer.close()
        rogue.close()


def test_pyserial_url_passthrough_spy(device, tmp_path, serve_sim):
    srv, _ = serve_sim("serial", device)
    log = tmp_path / "spy.txt"
    arm = hal.open_arm(f"dobot+serial://spy://{srv.port}?file={log}&timeout=0.05")
    arm.pose()
    arm.close()
    text = log.read_text()
    assert "TX" in text and "RX" in text  # pyserial's spy:// hex dump of the traffic


@pytest.mark.parametrize(
    ("uri", "message"),
    [
        ("dobot+udp://:8899", "no host"),
        ("dobot+udp://127.0.0.1:99999", "bad port"),
        ("dobot+udp://127.0.0.1:8899?bogus=1", "unknown option"),
        ("dobot+udp://127.0.0.1:8899?timeout=-1", "timeout"),
        ("dobot+udp://127.0.0.1:8899?speed=200", "speed"),
        ("dobot+serial://", "no serial port"),
        ("dobot+serial:///dev/ttyUSB0?bogus=1", "unknown option"),
        ("nothing-here", "not a device URI"),
        ("warp://x", "unknown arm scheme"),
    ],
)
def test_bad_uris(uri, message):
    with pytest.raises(UriError, match=message):
        hal.open_arm(uri)


def test_missing_serial_port():
    with pytest.raises(NotRespondingError, match="cannot open"):
        hal.open_arm("dobot+serial:///dev/does-not-exist-armsm")


def test_pyserial_socket_url(device):
    """``dobot+serial://socket://...`` goes through pyserial's socket handler (ser2net style)."""
    with TcpServer(device) as srv:
        arm = hal.open_arm(f"dobot+serial://socket://127.0.0.1:{srv.address[1]}?timeout=0.2")
        arm.wait(arm.move_to(210, 0, 40), timeout=10)
        assert arm.pose().x == pytest.approx(210, abs=1e-3)
        arm.close()
