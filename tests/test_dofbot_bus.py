"""DOFBOT register protocol: serial framing (byte-exact against the vendor's formula), the stream
decoder, and register-level traces over the emulated I2C bus and the pty serial peer."""

from __future__ import annotations

import sys
import threading
import time
import types

import pytest

import hal
from hal.clock import ManualClock
from hal.dofbot import bus as b
from hal.dofbot.driver import DofbotArm
from hal.dofbot.emulator import DofbotBoard, EmulatedSMBus, SerialPeer
from hal.errors import NotRespondingError, UnreachableError

# [90, 120, 0, 0, 90, 30] by Arm_Lib's formulas, big-endian: 2000, 1633, 3100, 3100, 1486, 1266
DETECT = (90, 120, 0, 0, 90, 30)
DETECT_BYTES = (0x07, 0xD0, 0x06, 0x61, 0x0C, 0x1C, 0x0C, 0x1C, 0x05, 0xCE, 0x04, 0xF2)


def _ops(trace, since=0):
    return [(e.op, e.reg, e.data) for e in trace[since:]]


# ------------------------------------------------------------------------------ framing


@pytest.mark.parametrize(
    ("register", "data", "frame"),
    [
        # one servo: servo 1 to raw 2000 in 500 ms; (sum of the frame + 5) & 0xFF = 0xE4
        (0x11, [0x07, 0xD0, 0x01, 0xF4], "FF FC 07 11 07 D0 01 F4 E4"),
        (0x1A, [0x01], "FF FC 04 1A 01 1F"),  # torque on
        (0x06, [0x0A], "FF FC 04 06 0A 14"),  # buzzer 1 s
        (0x31, [], "FF FC 03 31 34"),  # read servo 1
        (0x02, [0xFF, 0x00, 0x10], "FF FC 06 02 FF 00 10 17"),  # RGB
    ],
)
def test_request_frames_are_byte_exact(register, data, frame):
    out = b.encode(register, data)
    assert out == bytes.fromhex(frame)
    assert out[-1] == (sum(out[:-1]) + 5) & 0xFF  # Arm_Lib: checksum = sum(cmd, 5) & 0xff


def test_six_servo_frame_carries_the_time_after_the_positions():
    out = b.encode(b.REG_SIX, [*DETECT_BYTES, 0x03, 0xE8])
    assert out[:4] == bytes([0xFF, 0xFC, 0x11, 0x1D]) and len(out) == 2 + 0x11
    assert out[-3:-1] == bytes([0x03, 0xE8])


def test_reply_checksum_is_the_sum_after_the_header():
    out = b.encode_reply(b.REPLY_SERVO, [0x07, 0xD0, 0x31])
    assert out[:4] == bytes([0xFF, 0xFB, 0x06, 0x0A])
    assert out[-1] == (0x06 + 0x0A + 0x07 + 0xD0 + 0x31) & 0xFF


def test_decoder_resyncs_on_garbage_bad_checksums_and_split_frames():
    dec = b.FrameDecoder(b.REPLY_ID)
    good = b.encode_reply(b.REPLY_SERVO, [0x07, 0xD0, 0x31])
    bad = bytearray(good)
    bad[5] ^= 0x40
    stream = b"\x00\xff\x12" + bytes(bad) + good + b"\xff\xfb"
    assert dec.feed(stream[:9]) == []
    assert dec.feed(stream[9:]) == [(0x0A, bytes([0x07, 0xD0, 0x31]))]
    assert dec.errors >= 2
    assert dec.feed(good[2:]) == [(0x0A, bytes([0x07, 0xD0, 0x31]))]  # the split frame


@pytest.mark.parametrize(("seconds", "code"), [(0, 0), (0.04, 1), (1.0, 10), (5.0, 50)])
def test_buzzer_codes(seconds, code):
    assert b.buzzer_code(seconds) == code


@pytest.mark.parametrize("seconds", [5.1, -1, float("nan"), float("inf")])
def test_buzzer_refuses_what_the_board_cannot_do(seconds):
    with pytest.raises(ValueError, match="buzzer"):
        b.buzzer_code(seconds)


# ------------------------------------------------------------------------------ I2C


@pytest.fixture
def i2c():
    clock = ManualClock()
    smbus = EmulatedSMBus(clock=clock)
    return clock, smbus, b.I2CBus(smbus, clock=clock)


def test_i2c_six_servo_move_read_and_buzzer_trace(i2c):
    clock, smbus, bus = i2c
    bus.write_angles(DETECT, 1000)
    bus.buzzer(b.buzzer_code(1.0))
    t0 = clock.now()
    raw = bus.read_raw(2)
    assert _ops(smbus.trace) == [
        ("write_block", 0x1E, (0x03, 0xE8)),
        ("write_block", 0x1D, DETECT_BYTES),
        ("write_byte_data", 0x06, (10,)),
        ("write_byte_data", 0x32, (0,)),
        ("read_word", 0x32, (0x07, 0xD0)),  # little-endian word of the board's 07 D0
    ]
    assert raw == 2000  # servo 2 still at 90 deg: the move takes 1 s
    assert smbus.trace[-1].t - smbus.trace[-2].t == pytest.approx(0.003)  # the 3 ms wait
    assert clock.now() - t0 == pytest.approx(0.003)
    clock.advance(1.0)
    assert bus.read_angle(2) == pytest.approx(120.0, abs=0.1)
    assert smbus.board.log.buzzer == [(0.0, 10)]


def test_i2c_single_servo_torque_rgb_ping_version(i2c):
    clock, smbus, bus = i2c
    bus.write_angle(6, 125, 500)
    bus.torque(False)
    bus.rgb(255, 0, 16)
    assert bus.ping(1) == b.PING_OK
    assert bus.version() == 4
    assert _ops(smbus.trace)[:4] == [
        ("write_block", 0x16, (0x09, 0x7B, 0x01, 0xF4)),  # int(2200 * 125 / 180 + 900) = 2427
        ("write_byte_data", 0x1A, (0,)),
        ("write_block", 0x02, (255, 0, 16)),
        ("write_byte_data", 0x38, (1,)),
    ]
    assert smbus.board.torque is False and smbus.board.rgb == (255, 0, 16)


def test_i2c_read_too_early_answers_zero_and_silent_servo_reads_none(i2c):
    clock, smbus, bus = i2c
    smbus.write_byte_data(0x15, 0x31, 0)
    assert smbus.read_word_data(0x15, 0x31) == 0  # no 3 ms wait: the board has no answer yet
    smbus.board.silent.add(4)
    assert bus.read_angle(4) is None


def test_i2c_range_refusal_writes_nothing(i2c):
    _, smbus, bus = i2c
    for bad in [(90, 90, 90, 90, 271, 90), (-1, 90, 90, 90, 90, 90), (90, 90, 90, 90, 90, 180.5)]:
        with pytest.raises(UnreachableError, match="servo [156]"):
            bus.write_angles(bad, 500)
    with pytest.raises(UnreachableError, match="servo 3 angle -0.1 deg is below"):
        bus.write_angle(3, -0.1, 500)
    with pytest.raises(ValueError, match="0..65535 ms"):
        bus.write_angles(DETECT, 70000)
    assert smbus.trace == []


def test_i2c_board_not_answering_is_not_responding(i2c):
    _, smbus, bus = i2c
    smbus.board.responding = False
    with pytest.raises(NotRespondingError, match="0x15.*register 0x31"):
        bus.read_raw(1)


def test_missing_smbus2_is_a_clear_error(monkeypatch):
    monkeypatch.setitem(sys.modules, "smbus2", None)  # makes "import smbus2" fail
    with pytest.raises(b.MissingDependencyError, match=r"pip install 'armsm\[i2c\]'") as info:
        hal.open_arm("dofbot+i2c:///dev/i2c-7?addr=0x15")
    assert isinstance(info.value, ImportError)


def test_i2c_uri_opens_an_smbus2_bus(monkeypatch):
    """dofbot+i2c:// goes through smbus2.SMBus(path); an emulated bus stands in for it."""
    opened = []
    board = DofbotBoard(ManualClock())

    def smbus_factory(device):
        opened.append(device)
        return EmulatedSMBus(board, address=0x16)

    monkeypatch.setitem(sys.modules, "smbus2", types.SimpleNamespace(SMBus=smbus_factory))
    arm = hal.open_arm("dofbot+i2c:///dev/i2c-1?addr=0x16&speed=180", clock=board.clock)
    assert opened == ["/dev/i2c-1"] and arm.model == "dofbot-pro"
    assert arm.config.speed_dps == 180.0
    assert arm.pose().joints[0] == pytest.approx(90.0)
    arm.wait(arm.move_joints(DETECT))
    assert arm.pose().joints[1] == pytest.approx(120.0, abs=0.1)
    hal.open_arm("dofbot+i2c://7", clock=board.clock)
    assert opened[-1] == 7


def test_hal_import_does_not_import_the_dofbot_backend():
    import subprocess

    code = ("import sys, hal; hal.open_arm('fake://'); "
            "print('hal.dofbot.driver' in sys.modules, 'smbus2' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.stdout.split() == ["False", "False"], out.stderr


# ------------------------------------------------------------------------------ serial (pty)


@pytest.fixture
def peer():
    clock = ManualClock()
    p = SerialPeer(DofbotBoard(clock)).start()
    yield p
    p.close()


def _wait_for(pred, timeout=2.0):
    end = time.monotonic() + timeout
    while not pred():
        if time.monotonic() > end:
            raise AssertionError("timed out waiting for the serial peer")
        threading.Event().wait(0.002)


def _serial_bus(peer):
    port = b.open_serial_port(peer.port)
    return b.SerialBus(port, timeout=0.2, retries=1, clock=peer.board.clock)


def test_serial_six_servo_move_read_and_buzzer_trace(peer):
    bus = _serial_bus(peer)
    try:
        bus.write_angles(DETECT, 1000)
        bus.buzzer(10)
        _wait_for(lambda: len(peer.trace) >= 2)
        raw = bus.read_raw(2)
        assert _ops(peer.trace) == [
            ("request", 0x1D, (*DETECT_BYTES, 0x03, 0xE8)),  # one frame: positions + time
            ("request", 0x06, (10,)),
            ("request", 0x32, ()),
            ("reply", 0x0A, (0x07, 0xD0, 0x32)),  # big-endian position + the register
        ]
        assert raw == 2000
        peer.board.clock.advance(1.0)
        assert bus.read_angle(2) == pytest.approx(120.0, abs=0.1)
        assert peer.board.log.buzzer[0][1] == 10
    finally:
        bus.close()


def test_serial_ping_version_and_bytes_on_the_wire(peer):
    bus = _serial_bus(peer)
    try:
        assert bus.ping(3) == b.PING_OK
        assert bus.version() == 4
        bus.torque(True)
        _wait_for(lambda: len(peer.trace) >= 5)
        assert ("request", 0x1A, (1,)) in _ops(peer.trace)
    finally:
        bus.close()


def test_serial_bad_checksum_is_ignored_by_the_board(peer):
    bus = _serial_bus(peer)
    try:
        frame = bytearray(b.encode(b.REG_BUZZER, [10]))
        frame[-1] ^= 1
        bus.port.write(bytes(frame))
        bus.buzzer(5)
        _wait_for(lambda: any(e.op == "request" for e in peer.trace))
        assert peer.board.log.buzzer[0][1] == 5 and len(peer.board.log.buzzer) == 1
        assert any(e.op == "bad_frame" for e in peer.trace)
    finally:
        bus.close()


def test_serial_board_silent_is_not_responding(peer):
    peer.board.responding = False
    bus = _serial_bus(peer)
    bus.timeout = 0.05
    try:
        with pytest.raises(NotRespondingError, match="did not answer the read of servo 1"):
            bus.read_raw(1)
    finally:
        bus.close()


def test_serial_driver_over_the_pty(peer):
    """DofbotArm over dofbot+serial://<pty>, on the board's clock: move, read back, done."""
    arm = hal.open_arm(peer.uri + "?timeout=0.2", clock=peer.board.clock)
    try:
        assert isinstance(arm, DofbotArm) and arm.model == "dofbot-se"
        assert peer.trace == []  # opening does not touch the bus
        arm.connect()  # reads the six servos (the first move would do it otherwise)
        assert [e.reg for e in peer.trace if e.op == "request"] == [0x31, 0x32, 0x33, 0x34, 0x35,
                                                                      0x36]
        n = len(peer.trace)
        m = arm.move_joints(DETECT)
        # the peer thread must see the frame before the manual clock jumps to the motion's end
        _wait_for(lambda: len(peer.trace) > n)
        arm.wait(m)
        assert _ops(peer.trace)[n] == ("request", 0x1D, (*DETECT_BYTES, 0x03, 0xE8))
        assert arm.pose().joints == pytest.approx(DETECT, abs=0.1)
    finally:
        arm.close()


def test_serial_uri_errors():
    with pytest.raises(hal.UriError, match="no serial port"):
        hal.open_arm("dofbot+serial://")
    with pytest.raises(NotRespondingError, match="cannot open serial port"):
        hal.open_arm("dofbot+serial:///dev/does-not-exist-dofbot")
    with pytest.raises(hal.UriError, match="unknown option"):
        hal.open_arm("dofbot+serial:///dev/ttyX?warp=9")
    with pytest.raises(hal.UriError, match="speed_dps must be positive"):
        hal.open_arm("dofbot+serial:///dev/ttyX?speed=0")


def test_i2c_uri_options(monkeypatch):
    board = DofbotBoard(ManualClock())
    monkeypatch.setitem(sys.modules, "smbus2",
                        types.SimpleNamespace(SMBus=lambda device: EmulatedSMBus(board)))
    arm = hal.open_arm("dofbot+i2c://?tol=1.5&arrive=0.5&open=20&grasp=130&release=80&model=x")
    c = arm.config
    assert (c.arrival_tol_deg, c.arrival_timeout_s, c.gripper_open, c.gripper_grasp,
            c.gripper_release, arm.model) == (1.5, 0.5, 20.0, 130.0, 80.0, "x")
    with pytest.raises(hal.UriError, match="7-bit"):
        hal.open_arm("dofbot+i2c:///dev/i2c-7?addr=0x99")
    with pytest.raises(hal.UriError, match="option addr"):
        hal.open_arm("dofbot+i2c:///dev/i2c-7?addr=zz")
    with pytest.raises(hal.UriError, match="unknown option"):
        hal.open_arm("dofbot+i2c:///dev/i2c-7?baud=9600")
    with pytest.raises(hal.UriError, match="servo 6"):
        hal.open_arm("dofbot+i2c:///dev/i2c-7?grasp=200")
