"""Register-level emulation of the DOFBOT expansion board, so the drivers are tested end to end.

``DofbotBoard`` holds the registers and six servos that move linearly over the commanded time,
driven by a ``Clock`` (never sleeps). Two faces:

* ``EmulatedSMBus``: the board on an in-memory I2C bus with smbus2's ``SMBus`` interface
  (``write_i2c_block_data``, ``write_byte_data``, ``write_byte``, ``read_word_data``,
  ``read_byte_data``, ``read_byte``, ``close``); inject it with ``I2CBus(EmulatedSMBus())``.
  A read answers 0 unless it comes at least 3 ms (clock time) after its request, as the real
  board needs that long to ask the servo.
* ``SerialPeer``: the board behind a pseudo-terminal speaking the DOFBOT-SE framing (see
  ``hal.dofbot.bus``); open ``dofbot+serial://<peer.port>``.

Both keep a register-level ``trace`` (``TraceEntry``: clock time, operation, register, bytes).
Faults on demand: ``board.stuck`` (servos that do not move), ``board.silent`` (servos that do not
answer: reads give 0), ``board.block(servo, angle)`` (a servo stops at an angle, e.g. the gripper
closing on an object), ``board.responding = False`` (the whole board is silent: I2C calls raise
``OSError`` 121, the serial peer ignores every frame).

``board.lose_writes = n`` (the next n motion writes reach the board but never move a servo: a
serial frame corrupted on the way, a servo that missed its bus packet; the board acknowledges
nothing, so only a read-back can tell).

**Strictness** (``shared/reference/dofbot.md`` is the register table; where it is silent the
emulator takes the behaviour that tells a driver the least, so a driver that works against it
does not rely on anything the reference does not promise):

* every register the reference lists (``REGISTERS``) does what it says, with exactly the data
  it says; a write with another length, a value outside the listed ones (buzzer 51..254, torque
  other than 0/1, a ping of an id outside 1..6) or a raw position outside the servo's range
  (servos 1-4 and 6: 900..3100, servo 5: 380..3700, the images of the vendor's angle ranges) is
  **ignored**: nothing changes, the servo holds. The reference says the *vendor library* refuses
  out-of-range angles and gives no board-side rule, so the board neither clamps nor moves;
  ``board.log.refused`` records each ignored write with the reason (tests only: the device says
  nothing);
* a register the reference does not list, and a write to a request/answer register (0x30 + id,
  0x38, 0x01) of more than its one request byte, has no effect; the reference is silent on
  I2C NACKs, so writes are acknowledged (no ``OSError``), as a microcontroller slave that
  acknowledges every byte does; a read of a register that holds no answer gives 0 (the
  reference's "0 = no answer");
* a servo read answers the position at the time of its request (the board asks the servo when
  the request arrives), and only from 3 ms later; a read without a new request repeats the last
  answer (stale: a driver must request every time);
* torque off (0x1A = 0): the reference only names the register; the emulator lets the servos be
  moved by hand (``board.push``) and ignores position writes until torque is on again (the
  conservative reading: a driver must not assume a limp servo follows a command);
* the buzzer's timed beep (1..50) ends by itself after that many 100 ms (``board.buzzing()``);
* two clients: I2C is a shared bus with the board as the one slave, so any number of bus handles
  (``EmulatedSMBus(board)`` each) reach the same board, and the board cannot tell them apart:
  one client's servo write retargets the servo for both, a read request answers whoever reads
  next. The DOFBOT-SE has one serial port, so the serial face hosts one client per
  ``SerialPeer`` (two peers on one board model two ports, which the SE does not have).

``python -m hal.dofbot.emulator [--time-scale K]`` serves a board on a pty and prints the URI.
"""

from __future__ import annotations

import errno
import math
import threading
from collections.abc import Sequence
from dataclasses import dataclass, field

from hal.background import Background
from hal.clock import Clock, SystemClock
from hal.dofbot import bus as b
from hal.dofbot import servos as sv
from hal.pty import PtyEnd

#: the register table the emulator implements (``shared/reference/dofbot.md``): register ->
#: (name, the data lengths a write may carry; serial frames of 0x1D carry the time too: 14)
REGISTERS: dict[int, tuple[str, tuple[int, ...]]] = {
    b.REG_VERSION: ("version request/answer", (0, 1)),
    b.REG_RGB: ("RGB LED [r, g, b]", (3,)),
    b.REG_BUZZER: ("buzzer: 0 off, 1..50 x 100 ms, 0xFF continuous", (1,)),
    **{b.REG_SERVO + i: (f"servo {i} [posH, posL, timeH, timeL]", (4,)) for i in sv.SERVO_IDS},
    b.REG_TORQUE: ("torque: 1 on, 0 off", (1,)),
    b.REG_SIX: ("six positions (12 bytes; serial: + [timeH, timeL])", (12, 14)),
    b.REG_SIX_TIME: ("six-servo time [timeH, timeL]", (2,)),
    **{b.REG_READ + i: (f"read servo {i}: request, then the word 3 ms later", (0, 1))
       for i in sv.SERVO_IDS},
    b.REG_PING: ("ping: the servo id; answer 0xDA ok, 0 none", (1,)),
}


@dataclass(frozen=True)
class TraceEntry:
    """One register-level event: clock time (s), operation, register (or answer type), bytes.

    I2C operations: ``write_block``, ``write_byte_data``, ``write_byte``, ``read_word``,
    ``read_byte`` (for reads ``data`` holds what was returned, a word as [low, high]).
    Serial: ``request`` (a frame received), ``reply`` (a frame sent), ``bad_frame``."""

    t: float
    op: str
    reg: int
    data: tuple[int, ...] = ()


@dataclass
class _Servo:
    raw: float
    start_raw: float = 0.0
    target_raw: float = 0.0
    t0: float = 0.0
    duration: float = 0.0
    moving: bool = False


@dataclass
class BoardLog:
    """Decoded board-level events for tests: servo moves (servo id -> raw, ms) and buzzer codes."""

    moves: list[tuple[float, dict[int, int], int]] = field(default_factory=list)
    buzzer: list[tuple[float, int]] = field(default_factory=list)
    torque: list[tuple[float, bool]] = field(default_factory=list)
    #: writes the board ignored: (clock time, register, data, why) -- the device says nothing
    refused: list[tuple[float, int, tuple[int, ...], str]] = field(default_factory=list)


class DofbotBoard:
    """The expansion board at register level. Thread-safe (the serial peer runs a thread).

    ``initial``: servo angles at power-on (deg); ``time_scale`` > 1 runs moves that much faster
    than commanded; ``version``: the hardware version byte it reports.
    """

    def __init__(self, clock: Clock | None = None, *,
                 initial: Sequence[float] = (90, 90, 90, 90, 90, 90),
                 time_scale: float = 1.0, version: int = 4) -> None:
        self.clock = clock or SystemClock()
        self.time_scale = float(time_scale)
        self.version = int(version)
        self.lock = threading.RLock()
        self.servos = {i: _Servo(float(sv.angle_to_raw(i, a)))
                       for i, a in zip(sv.SERVO_IDS, initial)}
        self.trace: list[TraceEntry] = []
        self.log = BoardLog()
        self.buzzer = 0
        self.buzzer_until = 0.0  #: clock time a timed beep ends (continuous: inf)
        self.torque = True
        self.rgb = (0, 0, 0)
        self.six_time_ms = 0
        self.stuck: set[int] = set()
        self.silent: set[int] = set()
        self.blocked: dict[int, tuple[float, int]] = {}
        self.responding = True
        self.lose_writes = 0
        self._read_requests: dict[int, tuple[float, int]] = {}  # register -> (time, value)

    # -- faults -------------------------------------------------------------------------------
    def block(self, servo_id: int, angle: float, direction: int = 1) -> None:
        """Servo ``servo_id`` stops at ``angle`` (deg) when a move in ``direction`` (+1: towards
        larger angles, the gripper closing) would take it past; moves the other way are free."""
        with self.lock:
            sign = -1 if sv.spec(servo_id).reversed else 1
            self.blocked[servo_id] = (float(sv.angle_to_raw(servo_id, angle)), direction * sign)

    def push(self, servo_id: int, angle: float) -> None:
        """Move a servo by hand to ``angle`` (deg): only while torque is off (a servo holding
        its position cannot be pushed); ``RuntimeError`` otherwise."""
        with self.lock:
            if self.torque:
                raise RuntimeError("torque is on: the servos hold their position")
            s = self.servos[servo_id]
            s.raw, s.moving = float(sv.angle_to_raw(servo_id, angle)), False

    def buzzing(self) -> bool:
        """Whether the buzzer sounds now (a timed beep ends by itself)."""
        with self.lock:
            return self.buzzer != 0 and self.clock.now() < self.buzzer_until

    def _refuse(self, reg: int, data: Sequence[int], why: str) -> None:
        self.log.refused.append((self.clock.now(), reg, tuple(data), why))

    # -- state --------------------------------------------------------------------------------
    def _position(self, sid: int, now: float) -> float:
        s = self.servos[sid]
        if not s.moving:
            return s.raw
        f = 1.0 if s.duration <= 0 else min(1.0, max(0.0, (now - s.t0) / s.duration))
        pos = s.start_raw + (s.target_raw - s.start_raw) * f
        block = self.blocked.get(sid)
        if block is not None:
            stop, d = block  # d: the raw direction in which the obstacle is met
            if (s.target_raw - s.start_raw) * d > 0 and (stop - s.start_raw) * d >= 0:
                pos = min(pos, stop) if d > 0 else max(pos, stop)
        if f >= 1.0:
            s.raw, s.moving = pos, False
        return pos

    def raw(self, servo_id: int) -> int:
        """The servo's current raw position (what a read would report)."""
        with self.lock:
            return int(round(self._position(servo_id, self.clock.now())))

    def angle(self, servo_id: int) -> float:
        """The servo's current angle in degrees."""
        a = sv.raw_to_angle(servo_id, self.raw(servo_id))
        assert a is not None
        return a

    def angles(self) -> tuple[float, ...]:
        return tuple(self.angle(i) for i in sv.SERVO_IDS)

    def _move(self, reg: int, data: Sequence[int], targets: dict[int, int],
              time_ms: int) -> None:
        now = self.clock.now()
        bad = {sid: raw for sid, raw in targets.items()
               if not sv.spec(sid).raw_range[0] <= raw <= sv.spec(sid).raw_range[1]}
        for sid, raw in bad.items():
            lo, hi = sv.spec(sid).raw_range
            self._refuse(reg, data, f"servo {sid} raw {raw} outside {lo}..{hi}")
        targets = {sid: raw for sid, raw in targets.items() if sid not in bad}
        if not targets:
            return
        if not self.torque:
            self._refuse(reg, data, "torque is off")
            return
        if self.lose_writes > 0:
            self.lose_writes -= 1
            self._refuse(reg, data, "lost (fault)")
            return
        self.log.moves.append((now, dict(targets), time_ms))
        for sid, raw in targets.items():
            if sid in self.stuck:
                continue
            s = self.servos[sid]
            s.raw = self._position(sid, now)
            s.start_raw, s.target_raw, s.t0 = s.raw, float(raw), now
            s.duration = time_ms / 1000.0 / self.time_scale
            s.moving = True

    # -- registers ----------------------------------------------------------------------------
    def write_block(self, reg: int, data: Sequence[int]) -> None:
        """A block write (I2C ``write_i2c_block_data``, or a serial frame with 2+ data bytes)."""
        data = [int(v) & 0xFF for v in data]
        with self.lock:
            if len(data) == 1:
                self.write_byte(reg, data[0])
                return
            entry = REGISTERS.get(reg)
            if entry is None:
                self._refuse(reg, data, "not a register of the board")
            elif len(data) not in entry[1]:
                self._refuse(reg, data, f"{entry[0]}: {len(data)} data bytes")
            elif b.REG_SERVO + 1 <= reg <= b.REG_SERVO + 6:
                raw = (data[0] << 8) | data[1]
                self._move(reg, data, {reg - b.REG_SERVO: raw}, (data[2] << 8) | data[3])
            elif reg == b.REG_SIX_TIME:
                self.six_time_ms = (data[0] << 8) | data[1]
            elif reg == b.REG_SIX:
                if len(data) == 14:  # serial: the time follows the positions
                    self.six_time_ms = (data[12] << 8) | data[13]
                raws = {i + 1: (data[2 * i] << 8) | data[2 * i + 1] for i in range(6)}
                self._move(reg, data, raws, self.six_time_ms)
            elif reg == b.REG_RGB:
                self.rgb = tuple(data)

    def write_byte(self, reg: int, value: int) -> None:
        """A one-byte register write (buzzer, torque, read/ping/version requests)."""
        value = int(value) & 0xFF
        with self.lock:
            now = self.clock.now()
            entry = REGISTERS.get(reg)
            if entry is None:
                self._refuse(reg, (value,), "not a register of the board")
            elif 1 not in entry[1]:
                self._refuse(reg, (value,), f"{entry[0]}: 1 data byte")
            elif reg == b.REG_BUZZER:
                if not (value <= b.BUZZER_MAX_STEPS or value == b.BUZZER_CONTINUOUS):
                    self._refuse(reg, (value,), f"buzzer code {value}")
                    return
                self.buzzer = value
                self.buzzer_until = (math.inf if value == b.BUZZER_CONTINUOUS
                                     else now + value / 10.0)
                self.log.buzzer.append((now, value))
            elif reg == b.REG_TORQUE:
                if value not in (0, 1):
                    self._refuse(reg, (value,), f"torque value {value}")
                    return
                if bool(value) != self.torque:  # limp or holding: a move under way ends here
                    for sid in sv.SERVO_IDS:
                        s = self.servos[sid]
                        s.raw, s.moving = self._position(sid, now), False
                self.torque = bool(value)
                self.log.torque.append((now, bool(value)))
            elif b.REG_READ + 1 <= reg <= b.REG_READ + 6:
                sid = reg - b.REG_READ
                raw = 0 if sid in self.silent else int(round(self._position(sid, now)))
                self._read_requests[reg] = (now, raw)
            elif reg == b.REG_PING:
                ok = 1 <= value <= 6 and value not in self.silent
                self._read_requests[reg] = (now, b.PING_OK if ok else 0)
            elif reg == b.REG_VERSION:
                self._read_requests[reg] = (now, self.version)

    def read_result(self, reg: int, min_wait_s: float = 0.0) -> int:
        """The answer to the last request on ``reg`` (0 if none, or if asked too early)."""
        with self.lock:
            req = self._read_requests.get(reg)
            if req is None or self.clock.now() - req[0] < min_wait_s - 1e-9:
                return 0
            return req[1]


# ---------------------------------------------------------------------------------------------
# I2C face
# ---------------------------------------------------------------------------------------------
class EmulatedSMBus:
    """An in-memory I2C bus with the board at ``address``; smbus2.SMBus's method signatures.

    Reads of servo positions return the SMBus little-endian word of the board's big-endian
    answer (posH arrives first, so it is the low byte)."""

    def __init__(self, board: DofbotBoard | None = None, address: int = b.DEFAULT_ADDRESS,
                 clock: Clock | None = None) -> None:
        self.board = board or DofbotBoard(clock)
        self.address = address
        self.closed = False
        self._pointer = 0

    @property
    def trace(self) -> list[TraceEntry]:
        return self.board.trace

    def _check(self, i2c_addr: int) -> None:
        if self.closed:
            raise OSError(errno.EBADF, "I2C bus is closed")
        if i2c_addr != self.address or not self.board.responding:
            raise OSError(errno.EREMOTEIO, "Remote I/O error")

    def _log(self, op: str, reg: int, data: Sequence[int]) -> None:
        self.board.trace.append(TraceEntry(self.board.clock.now(), op, reg, tuple(data)))

    def write_i2c_block_data(self, i2c_addr: int, register: int, data: Sequence[int],
                             force: bool | None = None) -> None:
        self._check(i2c_addr)
        if len(data) > 32:
            raise OSError(errno.EINVAL, "SMBus block writes carry at most 32 bytes")
        self._log("write_block", register, data)
        self.board.write_block(register, data)

    def write_byte_data(self, i2c_addr: int, register: int, value: int,
                        force: bool | None = None) -> None:
        self._check(i2c_addr)
        self._log("write_byte_data", register, (value,))
        self.board.write_byte(register, value)

    def write_byte(self, i2c_addr: int, value: int, force: bool | None = None) -> None:
        self._check(i2c_addr)
        self._log("write_byte", value, ())
        self._pointer = int(value) & 0xFF

    def read_word_data(self, i2c_addr: int, register: int, force: bool | None = None) -> int:
        self._check(i2c_addr)
        big = self.board.read_result(register, b.READ_WAIT_S)
        word = ((big >> 8) & 0xFF) | ((big & 0xFF) << 8)
        self._log("read_word", register, (word & 0xFF, word >> 8))
        return word

    def read_byte_data(self, i2c_addr: int, register: int, force: bool | None = None) -> int:
        self._check(i2c_addr)
        value = self.board.read_result(register) & 0xFF
        self._log("read_byte", register, (value,))
        return value

    def read_byte(self, i2c_addr: int, force: bool | None = None) -> int:
        return self.read_byte_data(i2c_addr, self._pointer, force)

    def close(self) -> None:
        self.closed = True


# ---------------------------------------------------------------------------------------------
# Serial face
# ---------------------------------------------------------------------------------------------
class SerialPeer(Background):
    """The board behind a pseudo-terminal, speaking the DOFBOT-SE framing; ``port`` is the path
    to open (``dofbot+serial://<port>``). ``start()`` runs it on a thread, ``close()`` stops it."""

    def __init__(self, board: DofbotBoard | None = None) -> None:
        super().__init__()
        self.board = board or DofbotBoard()
        self.pty = PtyEnd()
        self.port = self.pty.port
        self.decoder = b.FrameDecoder(b.REQUEST_ID)

    @property
    def trace(self) -> list[TraceEntry]:
        return self.board.trace

    @property
    def uri(self) -> str:
        return f"dofbot+serial://{self.port}"

    def _log(self, op: str, reg: int, data: Sequence[int]) -> None:
        self.board.trace.append(TraceEntry(self.board.clock.now(), op, reg, tuple(data)))

    def handle(self, reg: int, data: bytes) -> bytes | None:
        """Apply one request frame; the answer frame's bytes, if it has one."""
        board = self.board
        self._log("request", reg, data)
        if not board.responding:
            return None
        if len(data) == 0:
            if b.REG_READ + 1 <= reg <= b.REG_READ + 6 or reg == b.REG_VERSION:
                board.write_byte(reg, 0)  # a read or version request
        elif len(data) == 1:
            board.write_byte(reg, data[0])
        else:
            board.write_block(reg, data)
        if b.REG_READ + 1 <= reg <= b.REG_READ + 6:
            raw = board.read_result(reg)
            answer = (b.REPLY_SERVO, [(raw >> 8) & 0xFF, raw & 0xFF, reg])
        elif reg == b.REG_VERSION:
            answer = (b.REPLY_VERSION, [board.read_result(reg)])
        elif reg == b.REG_PING:
            answer = (b.REG_PING, [board.read_result(reg)])
        else:
            return None
        self._log("reply", answer[0], answer[1])
        return b.encode_reply(*answer)

    def _run(self) -> None:
        while not self._stop.is_set():
            data = self.pty.read()
            if data is None:
                return
            if not data:
                continue
            errors = self.decoder.errors
            frames = self.decoder.feed(data)
            if self.decoder.errors != errors:
                self._log("bad_frame", 0, ())
            for reg, payload in frames:
                out = self.handle(reg, payload)
                if out:
                    self.pty.write(out)

    def _close(self) -> None:
        self.pty.close()


def main(argv: Sequence[str] | None = None) -> None:
    """Serve an emulated board on a pty until Ctrl-C (``--time-scale K``: K times faster)."""
    import argparse

    ap = argparse.ArgumentParser(prog="python -m hal.dofbot.emulator", description=main.__doc__)
    ap.add_argument("--time-scale", type=float, default=1.0)
    args = ap.parse_args(argv)
    peer = SerialPeer(DofbotBoard(time_scale=args.time_scale)).start()
    print(peer.uri, flush=True)
    try:
        threading.Event().wait()
    except KeyboardInterrupt:
        pass
    finally:
        peer.close()


if __name__ == "__main__":  # pragma: no cover
    main()
