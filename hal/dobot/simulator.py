"""A protocol-level Dobot Magician simulator, so the drivers are tested end to end, not mocked.

``DobotDevice`` answers request frames the way the arm does: a command queue with indices, a
start/stop-able executor, motion time from distance and speed, poses from the kinematics, alarms
(planning alarms for unreachable targets, injected alarms mid-motion) and the gripper/suction state.
It is driven by a ``Clock`` and never sleeps. It answers every command of ``protocol.COMMANDS``
(the reference table, the getters of its settable parameters, CP and EIO): settings are stored
and read back, IO outputs read back what was set, inputs read 0.

As strict as the firmware, as far as the reference documents it (``shared/reference/``):

* Motion commands (SetPTPCmd, SetHOMECmd, SetCPCmd, SetCPLECmd) sent *unqueued* (as
  magician_ros2 sends them) run at once, outside the queue: the queued command in progress is
  halted and resumes after them, the queue index does not move (their reply has no index).
  With an alarm active they are refused (acknowledged, not run, noted in ``log.refused``).
* An alarm (a planning alarm for a target it cannot reach, or one injected by ``raise_alarm``)
  stops the queue with the failing command at its head. ``ClearAllAlarmsState`` clears it
  without re-running that command; the queue resumes only with ``SetQueuedCmdStartExec`` (the
  command at the head then runs again). The documented cancel, ForceStopExec, SetQueuedCmdClear,
  StartExec, drops it.
* ``restart()`` is a power cycle: queue, index, alarms, settings and IO back to their defaults,
  the executor stopped (a client must send StartExec).

Several clients can share one device: serve it on several servers at once (a ``PtyServer`` and a
``UdpServer``, two UDP peers on one ``UdpServer``...); they share one arm state and one queue.
``log.origin`` records which client queued each index.

``PtyServer`` serves it on a pseudo-terminal (open the path in ``.port`` with pyserial) and
``UdpServer`` on a loopback UDP port, both with configurable loss of requests and replies,
garbage before replies and corrupted replies (``LinkFaults``), so the drivers' retry and
exactly-once logic is exercised for real.
"""

from __future__ import annotations

import math
import random
import socket
import threading
from collections import deque
from dataclasses import dataclass, field

from hal.background import Background
from hal.clock import Clock, SystemClock
from hal.dobot import protocol as p
from hal.dobot.kinematics import SPEC_SHEET_LIMITS, MagicianKinematics
from hal.errors import ProtocolError, UnreachableError
from hal.pty import PtyEnd

ALARM_NO_IK = 0x11
ALARM_IK_LIMIT = 0x12
#: commands that move the arm: run at once when they arrive without the queue bit
MOTIONS = frozenset({"SetPTPCmd", "SetHOMECmd", "SetCPCmd", "SetCPLECmd"})


@dataclass
class _Running:
    index: int | None  # None: an unqueued motion (it moves no queue index)
    start: float
    duration: float
    path: list[tuple[float, ...]]  # joint-space waypoints (deg), first = start


@dataclass
class DeviceLog:
    """What the device did, for tests: queued commands by index and executions."""

    queued: list[tuple[int, str, tuple]] = field(default_factory=list)
    #: commands started, in order; an unqueued motion has index None
    executed: list[tuple[int | None, str, tuple]] = field(default_factory=list)
    requests: int = 0
    origin: dict[int, object] = field(default_factory=dict)  #: queue index -> client
    refused: list[tuple[str, tuple]] = field(default_factory=list)  #: motions refused (alarm)
    restarts: int = 0


class DobotDevice:
    """The arm, at the protocol level. Thread-safe: servers call ``handle`` from their thread.

    ``time_scale`` > 1 makes motions that much faster than a real arm (tests use it).
    """

    def __init__(
        self,
        clock: Clock | None = None,
        *,
        kinematics: MagicianKinematics | None = None,
        start_index: int = 0,
        time_scale: float = 1.0,
        serial: str = "SIM-0001",
        name: str = "armsm-sim",
        version: tuple[int, int, int] = (3, 7, 0),
    ) -> None:
        self.clock = clock or SystemClock()
        self.kin = kinematics or MagicianKinematics(limits=SPEC_SHEET_LIMITS)
        self.time_scale = float(time_scale)
        self.serial, self.name, self.version = serial, name, version
        self.lock = threading.RLock()
        self.log = DeviceLog()
        self.responding = True
        self._power_on_kin = self.kin
        self.capacity = 32
        self._power_on(start_index)
        self.joints = tuple(self.kin.inverse(*self.home_params))

    def _power_on(self, index: int) -> None:
        """The state after power-up: defaults, empty stopped queue, no alarm."""
        self.kin = self._power_on_kin
        self.alarms: set[int] = set()
        self.held = False  # an alarm stopped the queue; StartExec resumes it
        self.gripper = (0, 0)  # enableCtrl, grip
        self.suction = (0, 0)
        self.home_params = (200.0, 0.0, 50.0, 0.0)
        self.joint_params = (200.0,) * 4 + (200.0,) * 4  # deg/s, deg/s^2
        self.joint_vel = [200.0] * 4  # deg/s
        self.coord_params = (200.0, 200.0, 200.0, 200.0)
        self.coord_vel = 200.0  # mm/s
        self.jump = (20.0, 100.0)  # jump height, z limit (mm)
        self.ratio = (50.0, 50.0)  # velocity, acceleration (%)
        self.cp_params = (100.0, 50.0, 200.0, 0)
        self.io_mux: dict[int, int] = {}
        self.io_do: dict[int, int] = {}
        self.io_pwm: dict[int, tuple[float, float]] = {}
        self.emotor: dict[int, tuple[int, int]] = {}
        self._index = index
        self.current_index = index
        self.exec_enabled = False
        self.queue: deque[tuple[int, str, tuple]] = deque()
        self.running: _Running | None = None

    def restart(self, index: int = 0) -> None:
        """A power cycle (or a firmware reset): the queue and its index (back to ``index``),
        alarms, settings (tool, speeds, home) and IO return to their power-on defaults and the
        executor is stopped. The arm stays where it is."""
        with self.lock:
            self._advance()
            if self.running is not None:
                self.joints = self._joints_now(self.running, self.clock.now())
            self._power_on(index)
            self.log.restarts += 1

    # -- faults for tests ---------------------------------------------------------------------
    def raise_alarm(self, code: int) -> None:
        """Raise an alarm now; a motion in progress stops where it is and waits at the head of
        the queue (see the module docstring for how it is cleared)."""
        with self.lock:
            self._advance()
            self._halt()
            self.alarms.add(code)
            self.held = True

    # -- the executor -------------------------------------------------------------------------
    def _pose_of(self, joints: tuple[float, ...]) -> tuple[float, ...]:
        return tuple(self.kin.forward(joints))

    def _joints_now(self, run: _Running, now: float) -> tuple[float, ...]:
        if run.duration <= 0:
            return run.path[-1]
        f = min(1.0, max(0.0, (now - run.start) / run.duration))
        seg = f * (len(run.path) - 1)
        i = min(int(seg), len(run.path) - 2)
        t = seg - i
        a, b = run.path[i], run.path[i + 1]
        return tuple(x + (y - x) * t for x, y in zip(a, b))

    def _halt(self) -> None:
        if self.running is not None:
            self.joints = self._joints_now(self.running, self.clock.now())
            # the interrupted command is restarted from here once the queue resumes
            idx = self.running.index
            cmd = None if idx is None else next((c for c in self.log.queued if c[0] == idx), None)
            if cmd is not None:
                self.queue.appendleft(cmd)
            self.running = None

    def _advance(self) -> None:
        """Run the queue up to the clock's present."""
        now = self.clock.now()
        while True:
            run = self.running
            if run is not None:
                end = run.start + run.duration
                if now < end:
                    return
                self.joints = run.path[-1]
                if run.index is not None:
                    self.current_index = run.index
                self.running = None
                now_start = end
            else:
                now_start = now
            if not self.exec_enabled or not self.queue or self.alarms or self.held:
                return
            idx, name, params = self.queue.popleft()
            self._start(idx, name, params, now_start)
            if self.alarms:  # refused (planning alarm): it waits at the head of the queue
                self.queue.appendleft((idx, name, params))
                self.held = True
                return
            self.log.executed.append((idx, name, params))
            if self.running is None:  # an instantaneous command
                self.current_index = idx

    def _start(self, idx: int | None, name: str, params: tuple, t0: float) -> None:
        """Start one command (``idx`` None: unqueued). A motion the arm cannot plan raises a
        planning alarm and does not start."""
        if name == "SetWAITCmd":
            self.running = _Running(idx, t0, params[0] / 1000.0 / self.time_scale, [self.joints])
        elif name == "SetPTPCmd":
            try:
                mode = p.PtpMode(params[0])
            except ValueError:
                self.alarms.add(0x01)  # undefined instruction
                return
            self._start_ptp(idx, mode, params[1:], t0)
        elif name == "SetHOMECmd":
            self._start_ptp(idx, p.PtpMode.MOVJ_XYZ, self.home_params, t0)
        elif name in ("SetCPCmd", "SetCPLECmd"):
            # cpMode 0 relative, 1 absolute (DobotType.h); a straight line either way
            mode = p.PtpMode.MOVL_XYZ if params[0] else p.PtpMode.MOVL_XYZ_INC
            r = self._pose_of(self.joints)[3]
            self._start_ptp(idx, mode, (*params[1:4], r if params[0] else 0.0), t0)
        else:
            self._apply_setting(name, params)

    def _start_ptp(self, idx: int | None, mode: p.PtpMode, a: tuple, t0: float) -> None:
        cur = self.joints
        pose = self._pose_of(cur)
        try:
            if mode in (p.PtpMode.MOVJ_ANGLE, p.PtpMode.MOVL_ANGLE, p.PtpMode.JUMP_ANGLE):
                target = tuple(a)
                self.kin.limits.check(target)
                path = [cur, target]
            elif mode == p.PtpMode.MOVJ_ANGLE_INC:
                target = tuple(c + d for c, d in zip(cur, a))
                self.kin.limits.check(target)
                path = [cur, target]
            else:
                goal = tuple(a)
                if mode in (p.PtpMode.MOVL_XYZ_INC, p.PtpMode.MOVJ_XYZ_INC):
                    goal = tuple(c + d for c, d in zip(pose, a))
                if mode in (p.PtpMode.JUMP_XYZ, p.PtpMode.JUMP_MOVL_XYZ):
                    top = max(pose[2], goal[2]) + self.jump[0]
                    top = min(top, self.jump[1]) if self.jump[1] > max(pose[2], goal[2]) else top
                    pts = [pose, (pose[0], pose[1], top, pose[3]), (*goal[:2], top, goal[3]), goal]
                    path = [cur] + [tuple(self.kin.inverse(*q)) for q in pts[1:]]
                elif mode in (p.PtpMode.MOVL_XYZ, p.PtpMode.MOVL_XYZ_INC):
                    n = max(2, int(math.dist(pose[:3], goal[:3]) / 2.0) + 1)
                    path = [cur] + [
                        tuple(self.kin.inverse(*(s + (g - s) * k / n for s, g in zip(pose, goal))))
                        for k in range(1, n + 1)
                    ]
                else:
                    path = [cur, tuple(self.kin.inverse(*goal))]
        except UnreachableError as exc:
            self.alarms.add(ALARM_NO_IK if exc.limit == "reach" else ALARM_IK_LIMIT)
            return
        vel = [v * self.ratio[0] / 100.0 for v in self.joint_vel]
        duration = 0.0
        for q0, q1 in zip(path, path[1:]):
            duration += max(abs(b - c) / v for b, c, v in zip(q1, q0, vel))
        duration = (duration + 0.05) / self.time_scale  # a little settling time
        self.running = _Running(idx, t0, duration, path)

    def _apply_setting(self, name: str, params: tuple) -> None:
        if name == "SetEndEffectorSuctionCup":
            self.suction = params
        elif name == "SetEndEffectorGripper":
            self.gripper = params
        elif name == "SetEndEffectorParams":
            self.kin = MagicianKinematics(
                rear_arm_mm=self.kin.rear_arm_mm, forearm_mm=self.kin.forearm_mm,
                tool_mm=tuple(params), limits=self.kin.limits,
            )
        elif name == "SetHOMEParams":
            self.home_params = params
        elif name == "SetPTPJointParams":
            self.joint_params = params
            self.joint_vel = [max(1e-3, v) for v in params[:4]]
        elif name == "SetPTPCoordinateParams":
            self.coord_params = params
            self.coord_vel = max(1e-3, params[0])
        elif name == "SetPTPJumpParams":
            self.jump = params
        elif name == "SetPTPCommonParams":
            self.ratio = (min(100.0, max(1.0, params[0])), min(100.0, max(1.0, params[1])))
        elif name == "SetCPParams":
            self.cp_params = params
        elif name == "SetIOMultiplexing":
            self.io_mux[params[0]] = params[1]
        elif name == "SetIODO":
            self.io_do[params[0]] = params[1]
        elif name == "SetIOPWM":
            self.io_pwm[params[0]] = (params[1], params[2])
        elif name == "SetEMotor":
            self.emotor[params[0]] = (params[1], params[2])

    def _run_unqueued(self, name: str, params: tuple) -> None:
        """A motion sent without the queue bit: it runs now, outside the queue (refused while
        an alarm is active); a queued command in progress is halted and resumes after it."""
        if self.alarms:
            self.log.refused.append((name, params))
            return
        self._halt()
        self._start(None, name, params, self.clock.now())
        if self.alarms:
            self.log.refused.append((name, params))
            self.held = True
            return
        self.log.executed.append((None, name, params))

    # -- requests -----------------------------------------------------------------------------
    def handle(self, frame: p.Frame, client: object = None) -> p.Frame | None:
        """Answer one request frame (``None``: the device stays silent). ``client`` names the
        sender (the servers pass their peer) for ``log.origin``."""
        with self.lock:
            if not self.responding:
                return None
            self.log.requests += 1
            self._advance()
            try:
                spec, params = p.parse_request(frame)
            except ProtocolError:
                return None  # the firmware ignores what it does not understand
            if frame.queued:
                if len(self.queue) >= self.capacity:
                    return None  # a full queue: no reply, the client must retry later
                self._index += 1
                self.queue.append((self._index, spec.name, params))
                self.log.queued.append((self._index, spec.name, params))
                self.log.origin[self._index] = client
                self._advance()
                return p.reply(spec, True, self._index)
            if spec.name in MOTIONS:
                self._run_unqueued(spec.name, params)
                return p.reply(spec, False)
            return p.reply(spec, False, *self._immediate(spec.name, params))

    def _immediate(self, name: str, params: tuple) -> tuple:
        if name == "GetDeviceSN":
            return (self.serial,)
        if name == "GetDeviceName":
            return (self.name,)
        if name == "SetDeviceName":
            self.name = params[0]
            return ()
        if name == "SetDeviceSN":
            self.serial = params[0]
            return ()
        if name == "GetDeviceVersion":
            return self.version
        if name == "GetPose":
            joints = self.joints
            if self.running is not None:
                joints = self._joints_now(self.running, self.clock.now())
            return (*self._pose_of(joints), *joints)
        if name == "GetAlarmsState":
            return (p.encode_alarms(self.alarms),)
        if name == "ClearAllAlarmsState":
            self.alarms.clear()  # the failing command stays at the head until StartExec
            return ()
        if name == "ResetPose":
            return ()
        if name == "SetQueuedCmdStartExec":
            self.exec_enabled = True
            self.held = False
            self._advance()
            return ()
        if name == "SetQueuedCmdStopExec":
            self.exec_enabled = False  # the running command finishes, nothing new starts
            return ()
        if name == "SetQueuedCmdForceStopExec":
            self.exec_enabled = False
            if self.running is not None:
                self.joints = self._joints_now(self.running, self.clock.now())
                self.running = None
            return ()
        if name == "SetQueuedCmdClear":
            self.queue.clear()
            return ()
        if name == "GetQueuedCmdCurrentIndex":
            return (self.current_index,)
        if name == "GetQueuedCmdLeftSpace":
            return (self.capacity - len(self.queue),)
        if name.startswith("Get"):
            return self._getter(name, params)
        if name == "SetWAITCmd":
            return ()  # waiting unqueued is waiting for nothing
        self._apply_setting(name, params)  # a non-queued setter
        return ()

    def _getter(self, name: str, params: tuple) -> tuple:
        """The getters of the settable parameters and of the IO (inputs read 0)."""
        if name == "GetHOMEParams":
            return tuple(self.home_params)
        if name == "GetEndEffectorParams":
            return tuple(self.kin.tool_mm)
        if name == "GetEndEffectorSuctionCup":
            return tuple(self.suction)
        if name == "GetEndEffectorGripper":
            return tuple(self.gripper)
        if name == "GetPTPJointParams":
            return tuple(self.joint_params)
        if name == "GetPTPCoordinateParams":
            return tuple(self.coord_params)
        if name == "GetPTPJumpParams":
            return tuple(self.jump)
        if name == "GetPTPCommonParams":
            return tuple(self.ratio)
        if name == "GetCPParams":
            return tuple(self.cp_params)
        address = params[0]
        if name == "GetIOMultiplexing":
            return (address, self.io_mux.get(address, 0))
        if name == "GetIODO":
            return (address, self.io_do.get(address, 0))
        if name == "GetIOPWM":
            return (address, *self.io_pwm.get(address, (0.0, 0.0)))
        if name == "GetIODI":
            return (address, 0)
        if name == "GetIOADC":
            return (address, 0)
        raise ProtocolError(f"the simulator has no getter {name}")  # pragma: no cover


# ---------------------------------------------------------------------------------------------
# Transports
# ---------------------------------------------------------------------------------------------
@dataclass
class LinkFaults:
    """Probabilities applied per frame by a server: lost requests, lost replies, garbage bytes
    sent before a reply, and a reply with one bit flipped. ``seed`` makes runs repeatable.
    ``drop_requests`` / ``drop_replies`` lose exactly the frames with these numbers (the server
    counts the request frames it receives from 0 in ``frames``), for scripted tests.
    ``twin_flips``: request frames (by number) whose parameters get two bit flips that cancel in
    the 8-bit additive checksum (the same bit set in one byte and cleared in another), so the
    device accepts a different valid command, as the real one would. ``restart_before``: the
    device restarts (``DobotDevice.restart``) just before it handles that request frame."""

    request_loss: float = 0.0
    reply_loss: float = 0.0
    garbage: float = 0.0
    corrupt: float = 0.0
    seed: int = 0
    drop_requests: frozenset[int] = frozenset()
    drop_replies: frozenset[int] = frozenset()
    twin_flips: frozenset[int] = frozenset()
    restart_before: int | None = None


def twin_flip(frame: p.Frame, skip: int = 1) -> p.Frame:
    """``frame`` with one bit set in one parameter byte and the same bit cleared in a later one
    (after the first ``skip`` bytes): the checksum still matches. Unchanged if no such pair."""
    b = bytearray(frame.params)
    for bit in range(6, -1, -1):
        mask = 1 << bit
        for i in range(skip, len(b)):
            for j in range(i + 1, len(b)):
                if not b[i] & mask and b[j] & mask:
                    b[i] |= mask
                    b[j] &= ~mask & 0xFF
                    return p.Frame(frame.id, frame.ctrl, bytes(b))
    return frame


class _Server(Background):
    def __init__(self, device: DobotDevice, faults: LinkFaults | None) -> None:
        super().__init__()
        self.device = device
        self.faults = faults or LinkFaults()
        self.rng = random.Random(self.faults.seed)
        self.frames = 0  #: request frames received so far

    def _respond(self, frame: p.Frame, client: object = None) -> bytes | None:
        f, rng = self.faults, self.rng
        n = self.frames
        self.frames += 1
        if rng.random() < f.request_loss or n in f.drop_requests:
            return None
        if n in f.twin_flips:
            frame = twin_flip(frame)
        if n == f.restart_before:
            self.device.restart()
        rep = self.device.handle(frame, client)
        if rep is None or rng.random() < f.reply_loss or n in f.drop_replies:
            return None
        out = rep.encode()
        if rng.random() < f.corrupt:
            b = bytearray(out)
            b[rng.randrange(len(b))] ^= 1 << rng.randrange(8)
            out = bytes(b)
        if rng.random() < f.garbage:
            out = bytes(rng.randrange(256) for _ in range(rng.randrange(1, 12))) + out
        return out


class PtyServer(_Server):
    """Serves a device on a pseudo-terminal; ``port`` is the path a serial driver opens."""

    def __init__(self, device: DobotDevice, faults: LinkFaults | None = None) -> None:
        super().__init__(device, faults)
        self.pty = PtyEnd()
        self.port = self.pty.port

    def _run(self) -> None:
        dec = p.StreamDecoder()
        while not self._stop.is_set():
            data = self.pty.read()
            if data is None:
                return
            for frame in dec.feed(data):
                out = self._respond(frame, self.port)
                if out:
                    self.pty.write(out)

    def _close(self) -> None:
        self.pty.close()


class UdpServer(_Server):
    """Serves a device on a UDP port (loopback by default); ``address`` is (host, port).

    Like the WiFi module it answers whoever sent the request, at the address it came from.
    """

    def __init__(
        self, device: DobotDevice, faults: LinkFaults | None = None,
        host: str = "127.0.0.1", port: int = 0,
    ) -> None:
        super().__init__(device, faults)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((host, port))
        self.sock.settimeout(0.05)
        self.address = self.sock.getsockname()

    def _run(self) -> None:
        dec = p.StreamDecoder()
        while not self._stop.is_set():
            try:
                data, peer = self.sock.recvfrom(2048)
            except TimeoutError:
                continue
            except OSError:
                return
            dec.reset()
            for frame in dec.feed(data):
                out = self._respond(frame, peer)
                if out:
                    self.sock.sendto(out, peer)

    def _close(self) -> None:
        self.sock.close()


class TcpServer(_Server):
    """Serves a device on a loopback TCP port, as ser2net would: open it with pyserial's
    ``socket://`` URL (``dobot+serial://socket://127.0.0.1:PORT``). One client at a time."""

    def __init__(
        self, device: DobotDevice, faults: LinkFaults | None = None,
        host: str = "127.0.0.1", port: int = 0,
    ) -> None:
        super().__init__(device, faults)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.sock.bind((host, port))
        self.sock.listen(1)
        self.sock.settimeout(0.05)
        self.address = self.sock.getsockname()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                conn, addr = self.sock.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            with conn:
                conn.settimeout(0.05)
                dec = p.StreamDecoder()
                while not self._stop.is_set():
                    try:
                        data = conn.recv(4096)
                    except TimeoutError:
                        continue
                    except OSError:
                        break
                    if not data:
                        break
                    for frame in dec.feed(data):
                        out = self._respond(frame, addr)
                        if out:
                            conn.sendall(out)

    def _close(self) -> None:
        self.sock.close()
