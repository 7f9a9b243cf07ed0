"""The DOFBOT emulator as strict as the board for every register of the reference table
(``shared/reference/dofbot.md``), two clients on one emulated arm, and a driver that reports a
motion done only when the servos read back at their command (a lost write, a stuck servo,
another client's write: a ``MotionError`` saying how far it got, with the CLI's exit code).

Raw I2C calls go through ``EmulatedSMBus`` exactly as smbus2 would make them; one ManualClock
drives the board and the driver, so nothing sleeps."""

from __future__ import annotations

import errno

import pytest

from cli.main import EXIT_NO_ANSWER, EXIT_NOT_EXECUTED, EXIT_UNCERTAIN, exit_code_for
from hal.clock import ManualClock
from hal.dofbot import bus as b
from hal.dofbot import servos as sv
from hal.dofbot.driver import DofbotArm, ServosDidNotMove, ServosOffTarget
from hal.dofbot.emulator import REGISTERS, DofbotBoard, EmulatedSMBus, SerialPeer
from hal.errors import (
    NOT_EXECUTED,
    NOT_SENT,
    UNCERTAIN,
    MotionError,
    MotionLinkLost,
    MotionNotSent,
    MotionTimeout,
    NotRespondingError,
)

A = b.DEFAULT_ADDRESS
DETECT = (90, 120, 0, 0, 90, 30)


@pytest.fixture
def rig():
    clock = ManualClock()
    board = DofbotBoard(clock)
    return clock, board, EmulatedSMBus(board)


def _read(clock, smbus, servo_id: int) -> int:
    """Arm_Lib's read: request, 3 ms, read the word, byte-swap."""
    smbus.write_byte_data(A, 0x30 + servo_id, 0)
    clock.advance(b.READ_WAIT_S)
    word = smbus.read_word_data(A, 0x30 + servo_id)
    return ((word >> 8) & 0xFF) | ((word & 0xFF) << 8)


def _servo_bytes(raw: int, ms: int) -> list[int]:
    return [raw >> 8, raw & 0xFF, ms >> 8, ms & 0xFF]


def _state(board: DofbotBoard) -> tuple:
    """Everything a write could change."""
    return (tuple((s.raw, s.target_raw, s.moving) for s in board.servos.values()), board.buzzer,
            board.torque, board.rgb, board.six_time_ms, tuple(board.log.moves))


def test_the_table_is_the_references():
    """Every register the reference lists is implemented, and nothing else."""
    listed = {0x01, 0x02, 0x06, 0x1A, 0x1D, 0x1E, 0x38,
              *(0x10 + i for i in range(1, 7)), *(0x30 + i for i in range(1, 7))}
    assert set(REGISTERS) == listed


# ----------------------------------------------------------------------- each register


def test_0x01_version_answers_after_its_request_only(rig):
    clock, board, smbus = rig
    assert smbus.read_byte_data(A, 0x01) == 0  # no request yet: no answer
    smbus.write_byte_data(A, 0x01, 1)
    assert smbus.read_byte_data(A, 0x01) == board.version == 4


def test_0x02_rgb_takes_three_bytes_and_nothing_else(rig):
    _, board, smbus = rig
    smbus.write_i2c_block_data(A, 0x02, [255, 0, 16])
    assert board.rgb == (255, 0, 16)
    for bad in ([1, 2], [1, 2, 3, 4]):
        smbus.write_i2c_block_data(A, 0x02, bad)
        assert board.rgb == (255, 0, 16)
    smbus.write_byte_data(A, 0x02, 7)
    assert board.rgb == (255, 0, 16)
    assert len(board.log.refused) == 3


def test_0x06_buzzer_timed_continuous_off_and_refused_codes(rig):
    clock, board, smbus = rig
    smbus.write_byte_data(A, 0x06, 10)  # 10 x 100 ms
    assert board.buzzing()
    clock.advance(0.99)
    assert board.buzzing()
    clock.advance(0.02)
    assert not board.buzzing()  # a timed beep ends by itself
    smbus.write_byte_data(A, 0x06, 0xFF)
    clock.advance(3600)
    assert board.buzzing()  # continuous
    for code in (51, 100, 0xFE):  # not a code the reference lists: ignored
        smbus.write_byte_data(A, 0x06, code)
        assert board.buzzer == 0xFF and board.buzzing()
    smbus.write_byte_data(A, 0x06, 0)
    assert not board.buzzing()
    assert [c for _, c in board.log.buzzer] == [10, 0xFF, 0]
    assert [r[3] for r in board.log.refused] == ["buzzer code 51", "buzzer code 100",
                                                 "buzzer code 254"]


@pytest.mark.parametrize("servo_id", sv.SERVO_IDS)
def test_0x10_plus_id_moves_one_servo_over_its_time(rig, servo_id):
    clock, board, smbus = rig
    lo, hi = sv.spec(servo_id).raw_range
    start = board.raw(servo_id)
    others = {i: board.raw(i) for i in sv.SERVO_IDS if i != servo_id}
    smbus.write_i2c_block_data(A, 0x10 + servo_id, _servo_bytes(lo + 100, 1000))
    clock.advance(0.5)
    assert _read(clock, smbus, servo_id) == pytest.approx((start + lo + 100) / 2, abs=2)
    clock.advance(0.6)
    assert _read(clock, smbus, servo_id) == lo + 100
    assert {i: board.raw(i) for i in others} == others  # only that servo
    # a raw position outside the servo's range is ignored: the servo holds (no clamping)
    for raw in (lo - 1, hi + 1, 0, 0xFFFF):
        smbus.write_i2c_block_data(A, 0x10 + servo_id, _servo_bytes(raw, 0))
        clock.advance(0.1)
        assert _read(clock, smbus, servo_id) == lo + 100
    # the ends of the range are positions
    smbus.write_i2c_block_data(A, 0x10 + servo_id, _servo_bytes(hi, 0))
    clock.advance(0.01)
    assert _read(clock, smbus, servo_id) == hi
    # wrong lengths are no servo write
    before = _state(board)
    for data in ([0x07, 0xD0], [0x07, 0xD0, 0x00], [0x07, 0xD0, 0, 0, 0]):
        smbus.write_i2c_block_data(A, 0x10 + servo_id, data)
    assert _state(board) == before


def test_0x1a_torque_off_is_limp_and_ignores_moves_until_on(rig):
    clock, board, smbus = rig
    with pytest.raises(RuntimeError):
        board.push(2, 100.0)  # torque on: held
    smbus.write_byte_data(A, 0x1A, 0)
    assert board.torque is False
    board.push(2, 100.0)  # by hand
    smbus.write_i2c_block_data(A, 0x12, _servo_bytes(sv.angle_to_raw(2, 30.0), 100))
    clock.advance(1.0)
    assert sv.raw_to_angle(2, _read(clock, smbus, 2)) == pytest.approx(100.0, abs=0.1)
    smbus.write_byte_data(A, 0x1A, 2)  # not 0/1: ignored
    assert board.torque is False
    smbus.write_byte_data(A, 0x1A, 1)
    assert board.torque is True
    assert sv.raw_to_angle(2, _read(clock, smbus, 2)) == pytest.approx(100.0, abs=0.1)
    smbus.write_i2c_block_data(A, 0x12, _servo_bytes(sv.angle_to_raw(2, 30.0), 100))
    clock.advance(0.2)
    assert sv.raw_to_angle(2, _read(clock, smbus, 2)) == pytest.approx(30.0, abs=0.1)
    assert [why for *_, why in board.log.refused] == ["torque is off", "torque value 2"]


def test_0x1e_then_0x1d_move_six_and_a_bad_slot_holds_alone(rig):
    clock, board, smbus = rig
    raws = list(sv.angles_to_raw(DETECT))
    smbus.write_i2c_block_data(A, 0x1E, [0x03, 0xE8])  # 1000 ms
    assert board.six_time_ms == 1000
    smbus.write_i2c_block_data(A, 0x1D, [x for r in raws for x in (r >> 8, r & 0xFF)])
    clock.advance(1.0)
    assert [_read(clock, smbus, i) for i in sv.SERVO_IDS] == raws
    # slot 3 out of range: the other five move, servo 3 holds
    new = list(sv.angles_to_raw((80, 110, 10, 10, 100, 40)))
    bad = list(new)
    bad[2] = 4000
    smbus.write_i2c_block_data(A, 0x1E, [0, 0])
    smbus.write_i2c_block_data(A, 0x1D, [x for r in bad for x in (r >> 8, r & 0xFF)])
    clock.advance(0.01)
    got = [_read(clock, smbus, i) for i in sv.SERVO_IDS]
    assert got[2] == raws[2] and got[:2] + got[3:] == new[:2] + new[3:]
    assert board.log.refused[-1][3] == "servo 3 raw 4000 outside 900..3100"
    before = _state(board)
    smbus.write_i2c_block_data(A, 0x1D, [0x07] * 11)  # not 12 bytes: nothing
    smbus.write_i2c_block_data(A, 0x1E, [0x03])  # not 2 bytes: nothing
    assert _state(board) == before


@pytest.mark.parametrize("servo_id", sv.SERVO_IDS)
def test_0x30_plus_id_answers_3ms_after_the_request_with_the_position_then(rig, servo_id):
    clock, board, smbus = rig
    reg = 0x30 + servo_id
    assert smbus.read_word_data(A, reg) == 0  # nothing asked: no answer
    smbus.write_byte_data(A, reg, 0)
    clock.advance(0.002)
    assert smbus.read_word_data(A, reg) == 0  # too early
    clock.advance(0.001)
    first = smbus.read_word_data(A, reg)
    assert ((first >> 8) | ((first & 0xFF) << 8)) == board.raw(servo_id)
    # the answer is the position at the request: a move since then is not in it (stale)
    target = sv.spec(servo_id).raw_range[0] + 50
    smbus.write_i2c_block_data(A, 0x10 + servo_id, _servo_bytes(target, 0))
    clock.advance(0.01)
    assert smbus.read_word_data(A, reg) == first
    assert _read(clock, smbus, servo_id) == target  # a new request sees it
    board.silent.add(servo_id)
    assert _read(clock, smbus, servo_id) == 0  # a servo that does not answer: 0
    smbus.write_i2c_block_data(A, reg, [1, 2, 3, 4])  # a block write is no request
    assert board.log.refused[-1][1] == reg


def test_0x38_ping_answers_da_for_a_servo_and_0_otherwise(rig):
    clock, board, smbus = rig
    for sid in sv.SERVO_IDS:
        smbus.write_byte_data(A, 0x38, sid)
        clock.advance(b.READ_WAIT_S)
        assert smbus.read_byte_data(A, 0x38) == b.PING_OK
    board.silent.add(4)
    for sid in (0, 4, 7, 0xFE):
        smbus.write_byte_data(A, 0x38, sid)
        clock.advance(b.READ_WAIT_S)
        assert smbus.read_byte_data(A, 0x38) == 0


@pytest.mark.parametrize("reg", [0x00, 0x03, 0x05, 0x07, 0x10, 0x17, 0x1B, 0x1C, 0x1F, 0x30,
                                 0x37, 0x39, 0x7F, 0xFF])
def test_an_unlisted_register_is_acknowledged_does_nothing_and_reads_0(rig, reg):
    """The reference is silent on NACKs: writes are acknowledged, change nothing; reads give
    the reference's "no answer", 0."""
    clock, board, smbus = rig
    before = _state(board)
    smbus.write_byte_data(A, reg, 1)
    smbus.write_i2c_block_data(A, reg, [0x07, 0xD0, 0x03, 0xE8])
    smbus.write_i2c_block_data(A, reg, [0x07] * 12)
    clock.advance(1.0)
    assert _state(board) == before
    assert smbus.read_word_data(A, reg) == 0 and smbus.read_byte_data(A, reg) == 0
    assert len(board.log.refused) == 3


def test_the_bus_itself_wrong_address_long_block_closed(rig):
    _, board, smbus = rig
    with pytest.raises(OSError) as info:
        smbus.write_byte_data(0x16, 0x06, 1)
    assert info.value.errno == errno.EREMOTEIO
    with pytest.raises(OSError) as info:
        smbus.write_i2c_block_data(A, 0x1D, [0] * 33)
    assert info.value.errno == errno.EINVAL
    board.responding = False
    with pytest.raises(OSError):
        smbus.read_word_data(A, 0x31)
    board.responding = True
    smbus.close()
    with pytest.raises(OSError) as info:
        smbus.read_word_data(A, 0x31)
    assert info.value.errno == errno.EBADF


def test_the_serial_face_applies_the_same_table():
    clock = ManualClock()
    peer = SerialPeer(DofbotBoard(clock))
    try:
        board = peer.board
        raw = sv.angle_to_raw(1, 45.0)
        assert peer.handle(0x11, bytes(_servo_bytes(raw, 0))) is None  # no answer to writes
        assert peer.handle(0x11, bytes(_servo_bytes(4000, 0))) is None  # ignored
        clock.advance(0.01)
        answer = b.FrameDecoder(b.REPLY_ID).feed(peer.handle(0x31, b""))
        assert answer == [(b.REPLY_SERVO, bytes([raw >> 8, raw & 0xFF, 0x31]))]
        peer.handle(0x06, bytes([60]))  # not a buzzer code
        peer.handle(0x44, bytes([1, 2, 3]))  # not a register
        assert board.buzzer == 0 and peer.handle(0x44, b"") is None
        assert [why for *_, why in board.log.refused] == [
            "servo 1 raw 4000 outside 900..3100", "buzzer code 60",
            "not a register of the board"]
    finally:
        peer.close()


# ----------------------------------------------------------------------------- two clients


def test_two_bus_handles_reach_one_board_and_it_cannot_tell_them_apart(rig):
    """I2C is a shared bus: a second process's handle drives the same board."""
    clock, board, one = rig
    two = EmulatedSMBus(board)
    raw = sv.angle_to_raw(2, 60.0)
    two.write_i2c_block_data(A, 0x12, _servo_bytes(raw, 0))
    clock.advance(0.01)
    assert _read(clock, one, 2) == raw  # what client two sent, client one reads
    one.write_byte_data(A, 0x33, 0)  # client one asks for servo 3 ...
    clock.advance(b.READ_WAIT_S)
    word = two.read_word_data(A, 0x33)  # ... and client two gets the answer
    assert ((word >> 8) | ((word & 0xFF) << 8)) == board.raw(3)
    one.close()
    assert _read(clock, two, 2) == raw  # one handle closed, the other still works


# ------------------------------------------------------- the driver: done only when there


def _arm(board: DofbotBoard, clock: ManualClock, **kw) -> DofbotArm:
    return DofbotArm(b.I2CBus(EmulatedSMBus(board), clock=clock), clock=clock, **kw)


def test_another_client_moving_a_servo_is_uncertain_never_done(rig):
    clock, board, _ = rig
    arm, other = _arm(board, clock), _arm(board, clock)
    m = arm.move_joints(DETECT)
    clock.advance(0.5)
    other.bus.write_angle(2, 150.0, 100)  # a second client sends servo 2 elsewhere
    with pytest.raises(ServosOffTarget) as info:
        arm.wait(m)
    exc = info.value
    assert isinstance(exc, MotionTimeout) and exc.sent == UNCERTAIN
    assert "servo 2 reads 150" in str(exc) and "commanded 120.0 deg" in str(exc)
    assert exit_code_for(exc) == EXIT_UNCERTAIN
    with pytest.raises(ServosOffTarget):  # asked again: still not done
        arm.is_done(m)


def test_a_lost_write_is_sent_not_executed_never_done(rig):
    clock, board, _ = rig
    arm = _arm(board, clock)
    board.lose_writes = 1
    m = arm.move_joints(DETECT)
    with pytest.raises(ServosDidNotMove) as info:
        arm.wait(m)
    assert info.value.sent == NOT_EXECUTED and exit_code_for(info.value) == EXIT_NOT_EXECUTED
    assert "no servo left its start" in str(info.value)
    assert board.angles() == pytest.approx((90,) * 6, abs=0.1)
    arm.wait(arm.move_joints(DETECT))  # the next one goes
    assert board.angles() == pytest.approx(DETECT, abs=0.1)


def test_a_write_refused_by_the_board_is_never_done(rig):
    """Torque off: the board ignores the position write; the driver does not claim it."""
    clock, board, _ = rig
    arm = _arm(board, clock)
    board.torque = False
    with pytest.raises(ServosDidNotMove):
        arm.wait(arm.move_joints(DETECT))


def test_a_servo_that_moved_but_stopped_short_is_uncertain(rig):
    clock, board, _ = rig
    arm = _arm(board, clock)
    board.block(3, 45.0, direction=-1)  # servo 3 heading to 0 meets an obstacle at 45
    with pytest.raises(ServosOffTarget, match="servo 3 reads 45.0 deg"):
        arm.wait(arm.move_joints(DETECT))


class _LosesPositions(EmulatedSMBus):
    """A bus whose six-position writes (0x1D) fail after the bytes may have reached the board."""

    fail = True

    def write_i2c_block_data(self, i2c_addr, register, data, force=None):
        if self.fail and register == b.REG_SIX:
            super().write_i2c_block_data(i2c_addr, register, data, force)
            raise OSError(errno.EIO, "Input/output error")
        super().write_i2c_block_data(i2c_addr, register, data, force)


def test_a_write_the_bus_could_not_complete_may_have_gone_out(rig):
    clock, board, _ = rig
    smbus = _LosesPositions(board)
    arm = DofbotArm(b.I2CBus(smbus, clock=clock), clock=clock)
    with pytest.raises(MotionLinkLost) as info:
        arm.move_joints(DETECT)
    exc = info.value
    assert isinstance(exc, NotRespondingError) and isinstance(exc, MotionError)
    assert exc.sent == UNCERTAIN and exit_code_for(exc) == EXIT_UNCERTAIN != EXIT_NO_ANSWER
    clock.advance(2.0)
    assert board.angles() == pytest.approx(DETECT, abs=0.1)  # it had gone out, indeed
    smbus.fail = False
    arm.wait(arm.move_joints((90,) * 6))  # the next move reads where the servos are first
    assert board.angles() == pytest.approx((90,) * 6, abs=0.1)


def test_a_board_that_does_not_answer_the_first_write_got_no_motion(rig):
    clock, board, _ = rig
    arm = _arm(board, clock)
    board.responding = False
    with pytest.raises(MotionNotSent) as info:  # the time register failed: no positions sent
        arm.move_joints(DETECT)
    assert info.value.sent == NOT_SENT and exit_code_for(info.value) == EXIT_NO_ANSWER
    board.responding = True
    clock.advance(2.0)
    assert board.angles() == pytest.approx((90,) * 6, abs=0.1)
    with pytest.raises(MotionLinkLost):  # one servo, one write: it may have gone out
        board.responding = False
        arm.gripper("close")


def test_a_board_silent_after_the_motion_was_sent_is_link_lost_then_answers_again(rig):
    clock, board, _ = rig
    arm = _arm(board, clock)
    m = arm.move_joints(DETECT)
    clock.advance(1.0)
    board.responding = False
    with pytest.raises(MotionLinkLost) as info:
        arm.is_done(m)
    assert exit_code_for(info.value) == EXIT_UNCERTAIN and "after the motion was sent" in str(
        info.value)
    board.responding = True
    assert arm.is_done(m)  # the read-back is the truth: it got there
