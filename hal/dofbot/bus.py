"""The DOFBOT expansion board's register protocol over I2C (DOFBOT Pro) and serial (DOFBOT SE).

Registers (``shared/reference/dofbot.md``, the vendor's Arm_Lib for I2C and for serial)::

    0x01        hardware version (I2C: write byte 1, wait 1 ms, read byte)
    0x02        RGB LED [r, g, b]
    0x06        buzzer: 0 off, 1..50 = that many x 100 ms, 0xFF continuous
    0x10 + id   one servo: [posH, posL, timeH, timeL] (time in ms)
    0x1A        torque: 1 on, 0 off (off: the arm can be moved by hand)
    0x1D        six servos' positions (12 bytes, big-endian) ...
    0x1E        ... and over I2C their common time [timeH, timeL], written first
    0x30 + id   read servo id: request, wait 3 ms, read the position back; 0 = no answer
    0x38        ping a servo (data: its id); 0xDA = ok, 0 = no answer, other = servo error

**I2C** (``I2CBus``): address 0x15, smbus2's ``SMBus`` interface. A read writes byte 0 to
register 0x30 + id (``write_byte_data``, as Arm_Lib does), waits 3 ms on the injected clock, reads
the word at the same register and byte-swaps it (SMBus words are little-endian, the board sends
posH first). smbus2 is imported only when a bus is opened by path or number (the ``i2c`` extra);
an ``SMBus``-like object (``hal.dofbot.emulator.EmulatedSMBus``) can be injected instead.

**Serial** (``SerialBus``, DOFBOT SE, 115200 8N1, any pyserial URL). Interpretation, from the
vendor's serial Arm_Lib (the reference gives only ``FF FC len reg data... checksum``):

* request ``FF FC len reg data... cs``: ``len`` counts the bytes after the two header bytes, i.e.
  itself, ``reg``, the data and the checksum (``len = 3 + len(data)``: 0x07 for one servo, 0x11
  for six, 0x03 for a read request); ``cs = (sum of every byte before it + 5) & 0xFF`` (5 is
  Arm_Lib's ``257 - 0xFC``), which equals the sum of the bytes after the header, mod 256;
* six servos are ONE frame, register 0x1D with the 12 position bytes followed by [timeH, timeL]
  (``len`` 0x11); the separate 0x1E time write is the I2C form only;
* a read request has no data (``FF FC 03 3N cs``); the answer is ``FF FB len 0A posH posL 3N cs``:
  header ``FF FB`` (device id - 1), the same ``len`` rule, type 0x0A, position big-endian (no
  swap on serial), the register it answers, and ``cs = (len + type + data) & 0xFF``. The vendor
  sends each read twice and keeps the answer whose register byte matches; here one request is
  sent and only an answer naming the right register is accepted (resent after a timeout);
* the vendor never reads a ping answer over serial; assumed here: a frame of the same form whose
  first data byte is the status (any type except 0x0A/0x01). The driver does not rely on ping;
* the version request is ``FF FC 03 01 cs``, answered with type 0x01 and the version byte.

Raw positions in and out; ``hal.dofbot.servos`` maps angles (the ``*_angle*`` helpers here check
every angle before anything is written).
"""

from __future__ import annotations

import math
import time
from abc import ABC, abstractmethod
from collections.abc import Sequence

from hal.clock import Clock, SystemClock
from hal.dofbot import servos as sv
from hal.errors import ArmError, MotionNotSent, NotRespondingError

DEFAULT_ADDRESS = 0x15

REG_VERSION = 0x01
REG_RGB = 0x02
REG_BUZZER = 0x06
REG_SERVO = 0x10  #: + servo id
REG_TORQUE = 0x1A
REG_SIX = 0x1D
REG_SIX_TIME = 0x1E
REG_READ = 0x30  #: + servo id
REG_PING = 0x38

PING_OK = 0xDA
BUZZER_CONTINUOUS = 0xFF
BUZZER_MAX_STEPS = 50  #: 50 x 100 ms = 5 s, the board's longest timed beep
READ_WAIT_S = 0.003  #: between a read request and the read (Arm_Lib's 3 ms)
MAX_TIME_MS = 0xFFFF

HEAD = 0xFF
REQUEST_ID = 0xFC
REPLY_ID = 0xFB
REPLY_SERVO = 0x0A
REPLY_VERSION = 0x01


class MissingDependencyError(ArmError, ImportError):
    """An optional package a backend needs is not installed (the message says how to get it)."""


def _check_time(time_ms: int) -> int:
    t = int(time_ms)
    if not 0 <= t <= MAX_TIME_MS:
        raise ValueError(f"servo move time must be 0..{MAX_TIME_MS} ms, got {time_ms}")
    return t


def _servo_id(servo_id: int) -> int:
    return sv.spec(servo_id).id


def buzzer_code(seconds: float) -> int:
    """Register 0x06 value for a beep of ``seconds``: 0 = off, else 1..50 steps of 100 ms.
    ``ValueError`` for a negative or non-finite time and beyond 5 s, the board's limit (use a
    continuous tone, ``BUZZER_CONTINUOUS``, for longer)."""
    s = float(seconds)
    if not math.isfinite(s) or s < 0:
        raise ValueError(f"buzzer seconds must be a finite number >= 0, got {seconds!r}")
    if s == 0:
        return 0
    steps = max(1, round(s * 10))
    if steps > BUZZER_MAX_STEPS:
        raise ValueError(f"the DOFBOT buzzer beeps at most {BUZZER_MAX_STEPS / 10:g} s at a time, "
                         f"got {s:g} s")
    return steps


class ServoBus(ABC):
    """The board's registers, whatever the transport. Positions are raw values, times ms."""

    clock: Clock
    describe: str = "DOFBOT board"

    # -- transport primitives -----------------------------------------------------------------
    @abstractmethod
    def write_servo(self, servo_id: int, raw: int, time_ms: int) -> None:
        """Move one servo to ``raw`` in ``time_ms`` (register 0x10 + id)."""

    @abstractmethod
    def write_six(self, raws: Sequence[int], time_ms: int) -> None:
        """Move all six servos to ``raws`` in ``time_ms`` together."""

    @abstractmethod
    def read_raw(self, servo_id: int) -> int:
        """The servo's raw position; 0 when the servo did not answer the board.
        ``NotRespondingError`` when the board itself does not answer."""

    @abstractmethod
    def write_byte(self, register: int, value: int) -> None:
        """A one-byte register write (buzzer, torque)."""

    @abstractmethod
    def rgb(self, red: int, green: int, blue: int) -> None:
        """Set the RGB LED (0..255 each)."""

    @abstractmethod
    def ping(self, servo_id: int) -> int:
        """Ping a servo: 0xDA ok, 0 no answer, another value a servo error."""

    @abstractmethod
    def version(self) -> int | None:
        """The board's hardware version byte, or None when it does not say."""

    def close(self) -> None:  # noqa: B027 - optional
        """Release the transport; safe to call twice."""

    # -- registers --------------------------------------------------------------------------
    def buzzer(self, code: int) -> None:
        """Register 0x06: 0 off, 1..50 x 100 ms, 0xFF continuous."""
        code = int(code)
        if not (0 <= code <= BUZZER_MAX_STEPS or code == BUZZER_CONTINUOUS):
            raise ValueError(f"buzzer code must be 0..{BUZZER_MAX_STEPS} or 0xFF, got {code}")
        self.write_byte(REG_BUZZER, code)

    def torque(self, on: bool) -> None:
        """Register 0x1A: servo holding torque on (1) or off (0)."""
        self.write_byte(REG_TORQUE, 1 if on else 0)

    # -- angles -------------------------------------------------------------------------------
    def write_angle(self, servo_id: int, angle: float, time_ms: int) -> None:
        """One servo to ``angle`` degrees (range-checked first) in ``time_ms``."""
        raw = sv.angle_to_raw(servo_id, angle)
        self.write_servo(servo_id, raw, _check_time(time_ms))

    def write_angles(self, angles: Sequence[float], time_ms: int) -> None:
        """All six servos to ``angles`` (deg; all checked before anything is sent)."""
        raws = sv.angles_to_raw(angles)
        self.write_six(raws, _check_time(time_ms))

    def read_angle(self, servo_id: int) -> float | None:
        """Servo angle in degrees, or None when the servo did not answer."""
        return sv.raw_to_angle(servo_id, self.read_raw(servo_id))


# ---------------------------------------------------------------------------------------------
# I2C
# ---------------------------------------------------------------------------------------------
class I2CBus(ServoBus):
    """The board on an I2C bus. ``smbus`` is an ``smbus2.SMBus`` (or anything with its
    ``write_i2c_block_data``, ``write_byte_data``, ``read_word_data``, ``read_byte_data`` and
    ``close``); ``clock`` times the 3 ms read wait."""

    def __init__(self, smbus: object, address: int = DEFAULT_ADDRESS,
                 clock: Clock | None = None, name: str = "") -> None:
        self.smbus = smbus
        self.address = int(address)
        self.clock = clock or SystemClock()
        self.describe = f"DOFBOT board at I2C address 0x{self.address:02X}" + (
            f" on {name}" if name else "")

    def _io(self, what: str, register: int, fn, *args):
        try:
            return fn(self.address, register, *args)
        except OSError as exc:
            raise NotRespondingError(
                f"{self.describe}: {what} register 0x{register:02X} failed ({exc})") from None

    def write_servo(self, servo_id: int, raw: int, time_ms: int) -> None:
        sid, t = _servo_id(servo_id), _check_time(time_ms)
        self._io("write", REG_SERVO + sid, self.smbus.write_i2c_block_data,
                 [(raw >> 8) & 0xFF, raw & 0xFF, (t >> 8) & 0xFF, t & 0xFF])

    def write_six(self, raws: Sequence[int], time_ms: int) -> None:
        t = _check_time(time_ms)
        if len(raws) != 6:
            raise ValueError(f"expected 6 raw positions, got {len(raws)}")
        data = [b for r in raws for b in ((int(r) >> 8) & 0xFF, int(r) & 0xFF)]
        try:
            self._io("write", REG_SIX_TIME, self.smbus.write_i2c_block_data,
                     [(t >> 8) & 0xFF, t & 0xFF])
        except NotRespondingError as exc:  # the positions (what moves the servos) never went
            raise MotionNotSent(f"{exc}; the six-servo move was not sent") from None
        self._io("write", REG_SIX, self.smbus.write_i2c_block_data, data)

    def read_raw(self, servo_id: int) -> int:
        reg = REG_READ + _servo_id(servo_id)
        self._io("read request to", reg, self.smbus.write_byte_data, 0)
        self.clock.sleep(READ_WAIT_S)
        word = int(self._io("read", reg, self.smbus.read_word_data))
        return ((word >> 8) & 0xFF) | ((word << 8) & 0xFF00)

    def write_byte(self, register: int, value: int) -> None:
        self._io("write", register, self.smbus.write_byte_data, int(value) & 0xFF)

    def rgb(self, red: int, green: int, blue: int) -> None:
        self._io("write", REG_RGB, self.smbus.write_i2c_block_data,
                 [int(red) & 0xFF, int(green) & 0xFF, int(blue) & 0xFF])

    def ping(self, servo_id: int) -> int:
        self._io("ping", REG_PING, self.smbus.write_byte_data, int(servo_id) & 0xFF)
        self.clock.sleep(READ_WAIT_S)
        return int(self._io("ping read", REG_PING, self.smbus.read_byte_data))

    def version(self) -> int | None:
        self._io("version request to", REG_VERSION, self.smbus.write_byte_data, 1)
        self.clock.sleep(0.001)
        v = int(self._io("version read", REG_VERSION, self.smbus.read_byte_data))
        return v or None

    def close(self) -> None:
        close = getattr(self.smbus, "close", None)
        if close is not None:
            try:
                close()
            except OSError:
                pass


def open_smbus(device: str | int) -> object:
    """An ``smbus2.SMBus`` on ``device`` (a path such as ``/dev/i2c-7`` or a bus number).

    Raises ``MissingDependencyError`` when smbus2 is not installed and ``NotRespondingError``
    when the bus cannot be opened."""
    try:
        from smbus2 import SMBus
    except ImportError:
        raise MissingDependencyError(
            "the DOFBOT I2C backend needs the smbus2 package: pip install 'armsm[i2c]' "
            "(or pip install smbus2)") from None
    try:
        return SMBus(device)
    except (OSError, ValueError, TypeError) as exc:
        raise NotRespondingError(f"cannot open I2C bus {device!r}: {exc}") from None


# ---------------------------------------------------------------------------------------------
# Serial framing
# ---------------------------------------------------------------------------------------------
def checksum(frame_without_checksum: Sequence[int]) -> int:
    """``(sum of the bytes + 257 - device id) & 0xFF``: Arm_Lib's ``sum(cmd, 5)`` for requests
    (id 0xFC) and the sum after the header for answers (id 0xFB); both equal the sum of the bytes
    after the two header bytes, mod 256."""
    return (sum(frame_without_checksum) + 257 - frame_without_checksum[1]) & 0xFF


def encode(register: int, data: Sequence[int] = (), device_id: int = REQUEST_ID) -> bytes:
    """One frame ``FF id len register data... cs`` (``len = 3 + len(data)``)."""
    body = [HEAD, device_id, 3 + len(data), int(register) & 0xFF, *(int(b) & 0xFF for b in data)]
    return bytes([*body, checksum(body)])


def encode_reply(kind: int, data: Sequence[int]) -> bytes:
    """An answer frame ``FF FB len kind data... cs`` (what the board sends)."""
    return encode(kind, data, REPLY_ID)


class FrameDecoder:
    """Splits a byte stream into frames with header ``FF <device_id>``; resyncs on garbage and
    bad checksums (``errors`` counts the discarded candidates). Yields (register or type, data)."""

    MAX_LEN = 64

    def __init__(self, device_id: int) -> None:
        self.device_id = device_id
        self.buf = bytearray()
        self.errors = 0

    def feed(self, data: bytes) -> list[tuple[int, bytes]]:
        self.buf.extend(data)
        out = []
        while True:
            start = self.buf.find(HEAD)
            if start < 0:
                self.buf.clear()
                return out
            del self.buf[:start]
            if len(self.buf) < 3:
                return out
            length = self.buf[2]
            if self.buf[1] != self.device_id or not 3 <= length <= self.MAX_LEN:
                self.errors += 1
                del self.buf[:1]
                continue
            total = 2 + length
            if len(self.buf) < total:
                return out
            frame = bytes(self.buf[:total])
            if checksum(frame[:-1]) != frame[-1]:
                self.errors += 1
                del self.buf[:1]
                continue
            del self.buf[:total]
            out.append((frame[3], frame[4:-1]))


class SerialBus(ServoBus):
    """The board behind a serial port (DOFBOT SE). ``port`` is an open pyserial object (or
    anything with ``write``, ``read``, ``reset_input_buffer`` and ``close``); ``timeout`` is the
    wait for each answer in seconds (I/O time, not the clock), ``retries`` the resends of a read
    request that got no answer."""

    def __init__(self, port: object, *, timeout: float = 0.2, retries: int = 2,
                 clock: Clock | None = None, name: str = "") -> None:
        self.port = port
        self.timeout = float(timeout)
        self.retries = int(retries)
        self.clock = clock or SystemClock()
        self.describe = f"DOFBOT board on {name or 'serial'}"
        self._decoder = FrameDecoder(REPLY_ID)

    def _send(self, register: int, data: Sequence[int] = ()) -> None:
        try:
            self.port.write(encode(register, data))
            flush = getattr(self.port, "flush", None)
            if flush is not None:
                flush()
        except (OSError, ValueError) as exc:  # pyserial's SerialException is an OSError
            raise NotRespondingError(f"{self.describe}: write failed ({exc})") from None

    def _answer(self, accept) -> bytes | None:
        """Data of the first answer frame ``accept(kind, data)`` takes, or None on timeout."""
        deadline = time.monotonic() + self.timeout
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return None
            try:
                chunk = self.port.read(max(1, getattr(self.port, "in_waiting", 0)))
            except (OSError, ValueError) as exc:
                raise NotRespondingError(f"{self.describe}: read failed ({exc})") from None
            if not chunk:
                continue
            for kind, data in self._decoder.feed(chunk):
                if accept(kind, data):
                    return data

    def _request(self, what: str, register: int, data: Sequence[int], accept) -> bytes:
        for _ in range(self.retries + 1):
            try:
                self.port.reset_input_buffer()
            except (OSError, ValueError):
                pass
            self._decoder = FrameDecoder(REPLY_ID)
            self._send(register, data)
            answer = self._answer(accept)
            if answer is not None:
                return answer
        raise NotRespondingError(
            f"{self.describe} did not answer {what} ({self.retries + 1} tries, "
            f"{self.timeout:.2f} s each)")

    def write_servo(self, servo_id: int, raw: int, time_ms: int) -> None:
        sid, t = _servo_id(servo_id), _check_time(time_ms)
        self._send(REG_SERVO + sid, [(raw >> 8) & 0xFF, raw & 0xFF, (t >> 8) & 0xFF, t & 0xFF])

    def write_six(self, raws: Sequence[int], time_ms: int) -> None:
        t = _check_time(time_ms)
        if len(raws) != 6:
            raise ValueError(f"expected 6 raw positions, got {len(raws)}")
        data = [b for r in raws for b in ((int(r) >> 8) & 0xFF, int(r) & 0xFF)]
        self._send(REG_SIX, [*data, (t >> 8) & 0xFF, t & 0xFF])

    def read_raw(self, servo_id: int) -> int:
        reg = REG_READ + _servo_id(servo_id)
        data = self._request(
            f"the read of servo {servo_id}", reg, (),
            lambda kind, d: kind == REPLY_SERVO and len(d) >= 3 and d[2] == reg)
        return (data[0] << 8) | data[1]

    def write_byte(self, register: int, value: int) -> None:
        self._send(register, [int(value) & 0xFF])

    def rgb(self, red: int, green: int, blue: int) -> None:
        self._send(REG_RGB, [int(red) & 0xFF, int(green) & 0xFF, int(blue) & 0xFF])

    def ping(self, servo_id: int) -> int:
        data = self._request(
            f"the ping of servo {servo_id}", REG_PING, [int(servo_id) & 0xFF],
            lambda kind, d: kind not in (REPLY_SERVO, REPLY_VERSION) and len(d) >= 1)
        return data[0]

    def version(self) -> int | None:
        try:
            data = self._request("the version request", REG_VERSION, (),
                                 lambda kind, d: kind == REPLY_VERSION and len(d) >= 1)
        except NotRespondingError:
            return None
        return data[0] or None

    def close(self) -> None:
        try:
            self.port.close()
        except (OSError, ValueError):
            pass


def open_serial_port(url: str, baudrate: int = 115200, **kwargs) -> object:
    """A pyserial port for ``url`` (a device path or any pyserial URL), ``NotRespondingError``
    when it cannot be opened."""
    import serial  # pyserial (a core dependency)

    try:
        return serial.serial_for_url(url, baudrate=baudrate, timeout=0.01, **kwargs)
    except (serial.SerialException, ValueError, OSError) as exc:
        raise NotRespondingError(f"cannot open serial port {url!r}: {exc}") from None

