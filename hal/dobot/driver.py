"""The Dobot Magician driver: the ``Arm`` interface over a serial or UDP ``Link``.

Exactly-once queued commands
----------------------------
Every motion goes through the arm's command queue, and each queued command is answered with its
queue index. When that answer is lost the driver cannot know whether the request or the reply was
lost, and a blind resend can run a motion twice. So it asks the arm: it queues a zero-length WAIT
(harmless however often it lands) and reads that probe's index ``k``. With ``base`` the last index
known before the lost command and ``n`` the commands since whose answers were lost (the command
plus any lost probes), ``k - base - 1`` of them were queued:

* none → the command never arrived: send it again;
* all ``n`` → it was queued, at ``base + 1``;
* some (only when probes were lost too) → the driver waits until the queue has executed through
  ``k`` and compares the arm's joints with the command's target and with where the arm was
  before: at the target → it ran, at the start → it did not (send again), anywhere else →
  ``CommandUncertainError`` (never a guess). Gripper and suction commands set a state, so they are
  simply resent.

Non-queued commands (queries, setters, queue control) are idempotent and retried as they are.
Every Cartesian target is checked with the kinematics before anything is sent.

A shared arm that never lies
----------------------------
Another program may use the arm too (a second client on the WiFi module, ``armsm arm stop``
from another shell), and the arm may restart. A motion is reported done only when the arm ran
*it*; everything else is a ``hal.errors.MotionError`` whose ``sent`` says "sent, not
executed" or "uncertain". The driver keeps the queue indices the arm gave *its* commands and,
before every command it queues and at every ``is_done`` poll, reads the current index and the
queue's free space:

* **restart**: the current index goes backwards (or a reply's index is below the last one while
  the current index went back) → every pending motion fails with ``DeviceRestarted`` (the
  restart emptied the queue: none of them runs later); the driver starts the queue again and
  re-sends its tool, speeds and home before anything else.
* **foreign commands**: the current index passes the last index this driver was given, or a
  new command's index skips numbers → another client is queueing. Pending motions the index
  passed are ``MotionUncertain`` (FIFO says they ran, unless that client cleared the queue
  first; nothing can tell the two apart afterwards). The driver re-asserts its settings.
* **queue clear** (another client's connect or stop): the queue holds fewer commands than this
  driver's own not-yet-started ones → those are ``MotionNotExecuted`` (when some of them may
  still be queued the driver stops the queue first, so that none runs later; one it stopped
  mid-way is ``MotionInterrupted``); the awaited index is never reached while the queue is
  empty and the arm stands still → ``MotionNotExecuted`` / ``MotionInterrupted``.
* **settings changed** (another client's ``?tool=0``, a restart): the end-effector bias and the
  speed ratio are read back (GetEndEffectorParams, GetPTPCommonParams) before every command
  and re-sent when they differ, so the next move lands where it was sent.

The 8-bit checksum lets some corrupted requests through as a different valid command, and the
queued reply echoes only the index, not the parameters. So when the latest motion completes
(its index is current, nothing of this driver's queued after it moves the arm), the driver reads
the pose back and compares it with the target (joints within ``arrival_tol_deg``, the tool point
within ``arrival_tol_mm``): a mismatch with the arm at rest is ``MotionUncertain`` ("the arm ran
something else"), never done.

Not covered: a motion whose end pose cannot be read any more because a later command (this
driver's or another client's) is already moving the arm: it is done when the index passes it
(``events["unverified"]`` counts those); a corrupted gripper/suction/WAIT parameter (no
read-back of a past state); another client changing a setting *while* one of this driver's
motions runs (the read-back at the end catches it for the latest motion); a corruption that
moves the target by less than the tolerances; a restart after which other clients queue past
the old index before this driver polls (seen as foreign commands: uncertain); a queue clear
followed at once by this driver's next command, while the cleared motion was the next to run
(the queue then looks as expected). The queue-clear check needs the queue's capacity, learned
at connect when the queue is idle (with ``clear=0`` and a busy queue it is off).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

from hal.arm import GRIP_ACTIONS, MOVE_MODES, Alarm, Arm, ArmInfo, Motion, Pose, check_finite
from hal.clock import Clock
from hal.dobot import protocol as p
from hal.dobot.kinematics import (
    LIMIT_PRESETS,
    SPEC_SHEET_LIMITS,
    JointLimits,
    MagicianKinematics,
)
from hal.dobot.link import Link, SerialLink, UdpLink
from hal.errors import (
    NOT_EXECUTED,
    UNCERTAIN,
    AlarmError,
    CommandUncertainError,
    DeviceRestarted,
    MotionError,
    MotionInterrupted,
    MotionLinkLost,
    MotionNotExecuted,
    MotionNotSent,
    MotionUncertain,
    NotRespondingError,
    ProtocolError,
    UriError,
)
from hal.uri import DeviceUri, parse_bool, serial_target

_MODE_CODES = {"movj": p.PtpMode.MOVJ_XYZ, "movl": p.PtpMode.MOVL_XYZ, "jump": p.PtpMode.JUMP_XYZ}
_GRIP_PARAMS = {"open": (1, 0), "close": (1, 1), "off": (0, 0)}


@dataclass
class DobotConfig:
    """Driver settings (units: s, mm, deg, %).

    ``tool_mm`` is the end-effector bias sent with SetEndEffectorParams at connect (the Dobot
    demos' 59.7 mm for gripper and suction cup); ``home_mm`` the home position sent with
    SetHOMEParams; ``grip_dwell_s`` a queued pause after each gripper/suction command so that
    ``is_done`` means the jaws or the cup have acted.
    """

    timeout: float = 0.5
    retries: int = 5
    tool_mm: tuple[float, float, float] = (59.7, 0.0, 0.0)
    home_mm: tuple[float, float, float, float] = (200.0, 0.0, 50.0, 0.0)
    velocity_pct: float = 50.0
    acceleration_pct: float = 50.0
    joint_speed_dps: float = 200.0
    linear_speed_mm_s: float = 200.0
    jump_height_mm: float = 20.0
    grip_dwell_s: float = 0.5
    clear_on_connect: bool = True
    arrival_tol_deg: float = 1.0
    arrival_tol_mm: float = 0.5  #: how far from its target a finished move may end (read-back)
    limits: JointLimits = SPEC_SHEET_LIMITS


@dataclass
class _Sent:
    """One command this driver queued and whose fate is not settled yet."""

    name: str
    motion: int | None = None  # the index of the Motion it belongs to (None: a probe)
    target: tuple[float, ...] | None = None  # joints at its end (moves only)
    start: tuple[float, ...] = ()  # joints planned before it
    kind: str = ""
    expected_s: float = 0.0
    idle_since: float | None = None  # when the queue was first seen empty without it done
    idle_joints: tuple[float, ...] = field(default_factory=tuple)


class DobotArm(Arm):
    """A Dobot Magician behind a ``Link``. Use ``hal.open_arm`` rather than building it."""

    model = "dobot-magician"
    capabilities = frozenset({"gripper", "suction", "home", "movl", "jump", "queue"})

    def __init__(self, link: Link, config: DobotConfig | None = None, clock: Clock | None = None,
                 *, connect: bool = True) -> None:
        super().__init__(clock)
        self.link = link
        self.config = config or DobotConfig()
        self.kin = MagicianKinematics(tool_mm=tuple(self.config.tool_mm), limits=self.config.limits)
        self._tail = 0  # last queue index known to be assigned
        self._epoch = 0  # number of stop() calls
        self._done_at_stop: dict[int, int] = {}  # epoch -> last index executed when it stopped
        self._planned: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0)  # joints after the queue runs
        self.stats = {"lost_replies": 0, "resent": 0, "probes": 0, "resolved_by_pose": 0}
        #: what the driver noticed of other clients and restarts (not part of ``stats``)
        self.events = {"restarts": 0, "foreign": 0, "clears": 0, "reasserted": 0,
                       "off_target": 0, "unverified": 0}
        self._own: dict[int, _Sent] = {}  # index -> own queued command, fate not settled
        # (epoch, Motion index) known executed / why it is not done; a restart starts a new
        # epoch as stop() does, since the arm numbers its queue from 0 again
        self._done: set[tuple[int, int]] = set()
        self._failed: dict[tuple[int, int], MotionError] = {}
        self._seen = 0  # the highest current index seen
        self._capacity: int | None = None  # the queue's size, learned when idle
        self._last_stale: int | None = None
        self._left = 0  # the queue's free space at the last poll
        self._sent_flag = False  # whether the command being queued has gone out
        if connect:
            self.connect()

    # -- plumbing -----------------------------------------------------------------------------
    def _call(self, name: str, *values: object) -> tuple:
        """A non-queued command, retried until answered (they are all idempotent)."""
        spec = p.COMMANDS[name]
        frame = p.request(name, *values)
        for _ in range(self.config.retries + 1):
            rep = self.link.exchange(frame, lambda f: _is_reply(spec, False, f))
            if rep is not None:
                return p.parse_reply(spec, rep, False)
        raise NotRespondingError(
            f"the arm did not answer {name} ({self.config.retries + 1} tries, "
            f"{self.config.timeout:.2f} s each)"
        )

    def _send_queued_once(self, name: str, *values: object, after: int | None = None) -> int | None:
        """One attempt at queueing; the index, or ``None`` if no (fresh) answer came.

        An index not above ``after`` (default: the known tail) is a stale answer to an earlier
        request and counts as lost."""
        after = self._tail if after is None else after
        spec = p.COMMANDS[name]
        rep = self.link.exchange(
            p.request(name, *values, queued=True),
            lambda f: _is_reply(spec, True, f),
        )
        if rep is None:
            return None
        (index,) = p.parse_reply(spec, rep, True)
        if index > after:
            return index
        self._last_stale = index
        return None

    def _queued(self, name: str, *values: object, target: Sequence[float] | None = None,
                state_setter: bool = False) -> int:
        """Queue a command exactly once; return its queue index. Once the request has gone
        out, losing the link raises ``MotionLinkLost`` (uncertain), not a plain
        ``NotRespondingError`` (which means nothing was sent)."""
        self._sent_flag = False
        try:
            return self._queued_once(name, values, target, state_setter)
        except NotRespondingError as exc:
            if isinstance(exc, MotionError) or not self._sent_flag:
                raise
            raise MotionLinkLost(f"{name}: {exc}") from None

    def _register(self, index: int, name: str, **kw: object) -> None:
        self._own[index] = _Sent(name, **kw)

    def _queued_once(self, name: str, values: tuple, target: Sequence[float] | None,
                     state_setter: bool) -> int:
        for _ in range(self.config.retries + 1):
            base = self._tail
            self._last_stale = None
            index = self._send_queued_once(name, *values)
            self._sent_flag = True
            if index is not None:
                self._tail = index
                self._register(index, name)
                if index > base + 1:  # numbers skipped: another client queued meanwhile
                    self._another_client(f"queue index {index} follows {base}")
                return index
            if self._last_stale is not None:
                self._check_renumbered(name)
            self.stats["lost_replies"] += 1
            unknown = 1  # the command itself, then every probe whose answer is lost too
            for _ in range(self.config.retries + 1):
                self.stats["probes"] += 1
                k = self._send_queued_once("SetWAITCmd", 0)
                if k is not None:
                    break
                unknown += 1
            else:
                raise NotRespondingError(f"the arm stopped answering after {name} was sent")
            self._tail = k
            self._register(k, "SetWAITCmd")
            landed = k - base - 1
            # with another client about, the commands between base and k may be its own: the
            # count proves nothing but "none landed" (landed == 0)
            shared = self.events["foreign"] > 0
            if landed == unknown and not shared:
                self._register(base + 1, name)
                return base + 1
            if landed > unknown and not shared:
                self._halt_queue()
                raise CommandUncertainError(
                    f"{landed} commands were queued where {unknown} were sent: is another "
                    "program using the arm? The queue was stopped."
                )
            if landed == 0 or state_setter:
                self.stats["resent"] += 1
                continue
            if self._ran_by_pose(name, target, k):
                if shared:  # it ran, somewhere before the probe k: the probe stands for it
                    return k
                self._register(base + 1, name)
                return base + 1
            self.stats["resent"] += 1
        raise MotionNotSent(f"{name} could not be delivered ({self.config.retries + 1} tries): "
                            "it was not queued")

    def _check_renumbered(self, name: str) -> None:
        """A reply carried an index at or below the last one: a late reply, or an arm that
        restarted and numbers from 0 again. The current index tells which."""
        (cur,) = self._call("GetQueuedCmdCurrentIndex")
        if cur >= self._seen:
            return  # a late reply to an earlier request: treated as lost
        # restarted: the command may sit in the new queue at the low index; drop it
        self._call("SetQueuedCmdForceStopExec")
        self._call("SetQueuedCmdClear")
        joints = self.pose().joints
        sent = NOT_EXECUTED if _close(joints, self._planned, self.config.arrival_tol_deg) \
            else UNCERTAIN
        self._restarted(f"the queue index went back from {self._seen} to {cur}")
        raise DeviceRestarted(
            f"{name}: the arm restarted (queue index back to {cur}); the command was dropped "
            "and the arm re-configured", sent=sent)

    def _ran_by_pose(self, name: str, target: Sequence[float] | None, k: int) -> bool:
        """After an ambiguous loss: did the command at ``base + 1`` run? Decided from where the
        arm ends up once the queue has executed through index ``k``."""
        self.stats["resolved_by_pose"] += 1
        if target is None:
            self._halt_queue()
            raise CommandUncertainError(f"cannot tell whether {name} was queued; queue stopped")
        before = self._planned
        timeout = 2.0 * self._estimate(before, target) + 5.0
        deadline = self.clock.now() + timeout
        while self._call("GetQueuedCmdCurrentIndex")[0] < k:
            if self.clock.now() > deadline:
                self._halt_queue()
                raise CommandUncertainError(
                    f"cannot tell whether {name} was queued (queue did not drain in "
                    f"{timeout:.1f} s); queue stopped"
                )
            self._check_alarms()
            self.clock.sleep(0.02)
        joints = self.pose().joints
        tol = self.config.arrival_tol_deg
        if _close(joints, target, tol):
            return True
        if _close(joints, before, tol):
            return False
        self._halt_queue()
        raise CommandUncertainError(
            f"cannot tell whether {name} ran: joints {_fmt(joints)} match neither the target "
            f"{_fmt(target)} nor the start {_fmt(before)}; queue stopped"
        )

    def _halt_queue(self) -> None:
        """Stop and empty the queue (the arm is not in the state the driver expected): what
        had run by then is done, the rest is not executed and will not run later."""
        self._call("SetQueuedCmdForceStopExec")
        (cur,) = self._call("GetQueuedCmdCurrentIndex")
        self._call("SetQueuedCmdClear")
        self._call("SetQueuedCmdStartExec")
        if self._seen <= cur <= self._tail:
            self._settle_done(cur)
        self._settle_all(MotionNotExecuted, "the driver stopped the queue (the arm's state was "
                         "not what it expected) before it ran")

    # -- other clients, restarts ----------------------------------------------------------------
    def _fail(self, rec: _Sent, exc: MotionError) -> None:
        key = (self._epoch, rec.motion)
        if rec.motion is not None and key not in self._done:
            self._failed.setdefault(key, exc)

    def _ran(self, index: int) -> None:
        key = (self._epoch, index)
        if key not in self._failed:
            self._done.add(key)

    def _settle_all(self, cls: type[MotionError], why: str, **kw: object) -> None:
        """Every own command not settled yet fails with ``cls``."""
        for index, rec in sorted(self._own.items()):
            self._fail(rec, cls(f"{rec.kind or rec.name} (queue index {index}): {why}", **kw))
        self._own.clear()

    def _configure(self) -> None:
        """Send this driver's tool, speeds and home (non-queued setters, idempotent)."""
        c = self.config
        self._call("SetEndEffectorParams", *map(float, c.tool_mm))
        self._call("SetPTPJointParams", *([float(c.joint_speed_dps)] * 4),
                   *([float(c.joint_speed_dps)] * 4))
        self._call("SetPTPCoordinateParams", float(c.linear_speed_mm_s), 200.0,
                   float(c.linear_speed_mm_s), 200.0)
        self._call("SetPTPJumpParams", float(c.jump_height_mm), 200.0)
        self._call("SetPTPCommonParams", float(c.velocity_pct), float(c.acceleration_pct))
        self._call("SetHOMEParams", *map(float, c.home_mm))

    def _another_client(self, why: str) -> None:
        self.events["foreign"] += 1
        self.events["reasserted"] += 1
        self._configure()

    def _restarted(self, why: str) -> None:
        """The arm restarted: pending commands are gone with its queue; start it again."""
        self.events["restarts"] += 1
        self._settle_all(DeviceRestarted, f"the arm restarted ({why}) before it was known to "
                         "have run; the restart emptied the queue, so it will not run later",
                         sent=UNCERTAIN)
        self._done_at_stop[self._epoch] = -1  # nothing else of that numbering ran
        self._epoch += 1
        self._call("SetQueuedCmdClear")
        self._call("SetQueuedCmdStartExec")
        self._configure()
        self.events["reasserted"] += 1
        self._seen = 0
        self._tail = self._learn_tail(register=True)
        self._seen = self._call("GetQueuedCmdCurrentIndex")[0]
        self._planned = self.pose().joints

    def _check_settings(self) -> None:
        """Read the tool and speed back; re-send every setting when another client or a
        restart changed them."""
        c = self.config
        tool = self._call("GetEndEffectorParams")
        ratio = self._call("GetPTPCommonParams")
        if not (_close(tool, c.tool_mm, 1e-3)
                and _close(ratio, (c.velocity_pct, c.acceleration_pct), 1e-3)):
            self.events["reasserted"] += 1
            self._configure()

    def _poll(self) -> int:
        """Read the current index and the queue's free space and settle what they tell
        (module docstring); the current index."""
        (cur,) = self._call("GetQueuedCmdCurrentIndex")
        (left,) = self._call("GetQueuedCmdLeftSpace")
        self._left = left
        if cur < self._seen:
            self._restarted(f"the queue index went back from {self._seen} to {cur}")
            return self._seen
        self._seen = cur
        if cur > self._tail:
            # another client's commands ran after every one of ours
            self._settle_all(MotionUncertain, f"another client's commands ran after it (queue "
                             f"index {cur}, this driver's last {self._tail}): it ran, unless "
                             "that client cleared the queue first")
            self._another_client(f"current index {cur} beyond {self._tail}")
            self._tail = cur
            return cur
        if self._capacity is not None:
            waiting = [i for i in self._own if i > cur + 1]
            queued = self._capacity - left
            if queued < len(waiting):
                self.events["clears"] += 1
                dropped = ("was dropped from the queue before it ran (another client cleared "
                           "it, or stopped the arm)")
                if queued == 0:  # all of them are gone
                    for i in sorted(waiting):
                        rec = self._own.pop(i)
                        self._fail(rec, MotionNotExecuted(
                            f"{rec.kind or rec.name} (queue index {i}) {dropped}"))
                else:  # some are gone, some may still be there: stop the queue to be sure
                    self._stop_after_clear(cur, dropped)
                    return self._seen
                self._another_client("queue cleared")
        self._settle_done(cur)
        return cur

    def _stop_after_clear(self, cur: int, dropped: str) -> None:
        """Some of this driver's queued commands were dropped, others may still be queued:
        stop the queue so that none runs later, then settle each one from where the queue
        got to."""
        self._call("SetQueuedCmdForceStopExec")
        (cur2,) = self._call("GetQueuedCmdCurrentIndex")
        self._call("SetQueuedCmdClear")
        self._call("SetQueuedCmdStartExec")
        joints = self.pose().joints
        tol = self.config.arrival_tol_deg
        for i, rec in sorted(self._own.items()):
            what = f"{rec.kind or rec.name} (queue index {i})"
            if cur2 <= self._tail and i <= cur2:
                if rec.motion == i:
                    self._ran(i)
            elif cur2 > self._tail:
                self._fail(rec, MotionUncertain(f"{what}: the queue was cleared by another "
                                                "client while it was queued or running"))
            elif i == cur2 + 1 and rec.target is not None and not _close(joints, rec.start, tol):
                self._fail(rec, MotionInterrupted(
                    f"{what} was stopped short of its target at joints {_fmt(joints)}: another "
                    "client cleared the queue, and the driver stopped it so that nothing of "
                    "its runs later"))
            else:
                self._fail(rec, MotionNotExecuted(f"{what} {dropped}; the driver stopped the "
                                                  "queue so that it cannot run later"))
        self._own.clear()
        self._tail = self._learn_tail(register=True)
        self._seen = max(cur, cur2, self._call("GetQueuedCmdCurrentIndex")[0])
        self._planned = self.pose().joints
        self._another_client("queue cleared")

    def _settle_done(self, cur: int) -> None:
        """Own commands at or below the current index ran; the latest motion among them is
        checked against the pose the arm is in."""
        ran = sorted(i for i in self._own if i <= cur)
        if not ran:
            return
        moves = [i for i in self._own if self._own[i].target is not None]
        last_move = max(moves) if moves else None
        for i in ran:
            rec = self._own.pop(i)
            if i == last_move:
                joints = self.pose().joints
                if not self._arrived(joints, rec.target) and self._at_rest(joints, cur):
                    self.events["off_target"] += 1
                    self._fail(rec, MotionUncertain(
                        f"{rec.kind} (queue index {i}) ended at joints {_fmt(joints)}, not at "
                        f"its target {_fmt(rec.target)}: the arm ran something else (corrupted "
                        "on the wire, or another client changed a setting or moved it)"))
                    self._check_settings()
                    continue
            if rec.motion == i:
                self._ran(i)

    def _at_rest(self, joints: Sequence[float], cur: int) -> bool:
        """Whether the arm stands still at ``joints`` (read again a moment later) with the
        current index still ``cur``. Moving, or with the index moved on, it runs (or ran) a
        later command already (another client's): the end pose of the one at ``cur`` cannot
        be read any more, and the index alone says that one ran."""
        self.clock.sleep(0.05)
        if (_close(self.pose().joints, joints, 0.01)
                and self._call("GetQueuedCmdCurrentIndex")[0] == cur):
            return True
        self.events["unverified"] += 1
        return False

    def _arrived(self, joints: Sequence[float], target: Sequence[float]) -> bool:
        """Whether the arm's joints are the target's: each within ``arrival_tol_deg`` and the
        tool point (this driver's kinematics and tool) within ``arrival_tol_mm``."""
        if not _close(joints, target, self.config.arrival_tol_deg):
            return False
        a, b = self.kin.forward(joints), self.kin.forward(target)
        return math.dist(tuple(a)[:3], tuple(b)[:3]) <= self.config.arrival_tol_mm

    def _stalled(self, motion: Motion, cur: int) -> None:
        """The awaited command is next (``cur + 1``) but the queue is empty: running, or
        dropped. Dropped once that lasts well past its expected time with the arm still."""
        rec = self._own.get(motion.index)
        if rec is None or self._capacity is None or motion.index != cur + 1:
            return
        if self._left < self._capacity:
            rec.idle_since = None
            return
        now = self.clock.now()
        joints = self.pose().joints if rec.target is not None else ()
        if rec.idle_since is None or not _close(joints, rec.idle_joints, 0.01):
            rec.idle_since, rec.idle_joints = now, joints
            return
        if now - rec.idle_since > 1.5 * rec.expected_s + 1.0:
            self._own.pop(motion.index)
            self.events["clears"] += 1
            at_start = rec.target is None or _close(joints, rec.start, self.config.arrival_tol_deg)
            cls = MotionNotExecuted if at_start else MotionInterrupted
            self._fail(rec, cls(
                f"{motion.kind} (queue index {motion.index}) never completed: the queue is empty "
                f"and the arm has stood still for {now - rec.idle_since:.1f} s"
                + ("" if at_start else f" at joints {_fmt(joints)}, short of its target")
                + " (another client cleared the queue or stopped the arm)"))

    def _check_alarms(self) -> None:
        active = self.alarms()
        if active:
            raise AlarmError(active)

    def _estimate(self, j0: Sequence[float], j1: Sequence[float], mode: str = "movj") -> float:
        """Expected motion time (s) at the configured speeds; the arm adds acceleration."""
        v = self.config.joint_speed_dps * self.config.velocity_pct / 100.0
        t = max((abs(a - b) for a, b in zip(j0, j1)), default=0.0) / v
        if mode in ("movl", "jump"):
            d = math.dist(self.kin.forward(j0)[:3], self.kin.forward(j1)[:3])
            if mode == "jump":
                d += 2 * self.config.jump_height_mm
            t = max(t, d / (self.config.linear_speed_mm_s * self.config.velocity_pct / 100.0))
        return t + 0.1

    # -- connection ---------------------------------------------------------------------------
    def connect(self) -> None:
        """Bring the arm to a known state: queue cleared and running, speeds, tool, home; learn
        the queue's capacity while it is idle."""
        c = self.config
        if c.clear_on_connect:
            self._call("SetQueuedCmdClear")
        self._call("SetQueuedCmdStartExec")
        self._configure()
        self._tail = self._learn_tail()
        (cur,) = self._call("GetQueuedCmdCurrentIndex")
        (left,) = self._call("GetQueuedCmdLeftSpace")
        if cur == self._tail:  # the probe ran: nothing is queued or running
            self._capacity = left
        self._seen = cur
        self._planned = self.pose().joints

    def _learn_tail(self, register: bool = False) -> int:
        for _ in range(self.config.retries + 1):
            self.stats["probes"] += 1
            k = self._send_queued_once("SetWAITCmd", 0, after=-1)
            if k is not None:
                if register and k > self._seen:
                    self._register(k, "SetWAITCmd")
                return k
        raise NotRespondingError(
            f"the arm does not answer ({self.config.retries + 1} tries, "
            f"{self.config.timeout:.2f} s each)"
        )

    def close(self) -> None:
        self.link.close()

    # -- queries ------------------------------------------------------------------------------
    def info(self) -> ArmInfo:
        major, minor, rev = self._call("GetDeviceVersion")
        return ArmInfo(
            model=self.model,
            name=self._call("GetDeviceName")[0],
            serial=self._call("GetDeviceSN")[0],
            firmware=f"{major}.{minor}.{rev}",
            capabilities=self.capabilities,
        )

    def pose(self) -> Pose:
        x, y, z, r, *joints = self._call("GetPose")
        return Pose(x, y, z, r, tuple(joints))

    def alarms(self) -> list[Alarm]:
        (bits,) = self._call("GetAlarmsState")
        return p.decode_alarms(bits)

    def clear_alarms(self) -> None:
        """Clear all alarms and drop the queue (an interrupted motion does not resume by itself;
        home after a limit alarm)."""
        self._call("ClearAllAlarmsState")
        self.stop()

    def check_target(self, x: float, y: float, z: float, r: float = 0.0) -> tuple[float, ...]:
        check_finite((x, y, z, r), ("x", "y", "z", "r"))
        return tuple(self.kin.inverse(x, y, z, r))

    def check_move(self, start: Sequence[float], target: Sequence[float], mode: str) -> None:
        check_finite(tuple(start) + tuple(target), ("x0", "y0", "z0", "r0", "x", "y", "z", "r"))
        self.kin.check_move(start, target, mode, self.config.jump_height_mm)  # target and path

    # -- commands -----------------------------------------------------------------------------
    def _preflight(self) -> None:
        """Before queueing: alarms, what other clients or a restart did, and this driver's
        settings (re-sent if changed). Nothing is sent to the queue yet, and a link failure
        here says so."""
        try:
            self._check_alarms()
            self._poll()
            self._check_settings()
        except NotRespondingError as exc:
            if isinstance(exc, MotionError):
                raise
            raise NotRespondingError(f"{exc}; the motion was not sent") from None

    def move_to(
        self, x: float, y: float, z: float, r: float = 0.0, *, mode: str = "movj"
    ) -> Motion:
        if mode not in MOVE_MODES:
            raise ValueError(f"unknown move mode {mode!r} (expected {', '.join(MOVE_MODES)})")
        joints = self.check_target(x, y, z, r)
        for check in (True, False):  # the path, before anything is sent and after preflight
            planned = self._planned
            self.kin.check_path(self.kin.forward(planned), (x, y, z, r), mode,
                                self.config.jump_height_mm)
            if check:
                self._preflight()
            if planned == self._planned:
                break
        return self._motion("move", "SetPTPCmd", (int(_MODE_CODES[mode]), float(x), float(y),
                                                   float(z), float(r)), joints, (x, y, z, r), mode)

    def move_joints(self, joints: Sequence[float]) -> Motion:
        joints = self.kin.limits.check(joints)  # 4 finite values inside the limits
        self._preflight()
        return self._motion("joints", "SetPTPCmd", (int(p.PtpMode.MOVJ_ANGLE), *joints), joints,
                            joints, "movj")

    def home(self) -> Motion:
        joints = self.check_target(*self.config.home_mm)
        self._preflight()
        return self._motion("home", "SetHOMECmd", (0,), joints, tuple(self.config.home_mm), "movj")

    def _motion(self, kind: str, name: str, values: tuple, joints: tuple, target: tuple,
                mode: str) -> Motion:
        expected = self._estimate(self._planned, joints, mode)
        start = self._planned
        index = self._queued(name, *values, target=joints)
        rec = self._own.get(index)
        if rec is not None:
            rec.motion, rec.target, rec.start = index, tuple(joints), tuple(start)
            rec.kind, rec.expected_s = kind, expected
        self._planned = tuple(joints)
        return Motion(kind, index, tuple(float(v) for v in target), self.clock.now(), expected,
                      self._epoch)

    def _actuator(self, kind: str, name: str, params: tuple[int, int]) -> Motion:
        self._preflight()
        first = self._queued(name, *params, state_setter=True)
        dwell_ms = int(round(self.config.grip_dwell_s * 1000))
        index = self._queued("SetWAITCmd", dwell_ms, state_setter=True)
        for i in (first, index):
            rec = self._own.get(i)
            if rec is not None:
                rec.motion, rec.kind, rec.expected_s = index, kind, dwell_ms / 1000.0
        return Motion(kind, index, params, self.clock.now(), dwell_ms / 1000.0, self._epoch)

    def gripper(self, action: str) -> Motion:
        if action not in GRIP_ACTIONS:
            raise ValueError(f"unknown gripper action {action!r} (open, close or off)")
        return self._actuator(f"grip-{action}", "SetEndEffectorGripper", _GRIP_PARAMS[action])

    def suction(self, on: bool) -> Motion:
        return self._actuator("suction-on" if on else "suction-off", "SetEndEffectorSuctionCup",
                              (1, 1) if on else (0, 0))

    def stop(self) -> None:
        """Stop now (ForceStopExec), drop every queued command, restart the (empty) queue."""
        self._call("SetQueuedCmdForceStopExec")
        (cur,) = self._call("GetQueuedCmdCurrentIndex")
        if cur < self._seen:
            self._restarted(f"the queue index went back from {self._seen} to {cur}")
            return
        self._settle_done(cur)
        for i, rec in sorted(self._own.items()):  # cancelled: they will not run
            cls = MotionInterrupted if i == cur + 1 and rec.target is not None \
                else MotionNotExecuted
            self._fail(rec, cls(f"{rec.kind or rec.name} (queue index {i}) was cancelled by "
                                "stop()"))
        self._own.clear()
        self._done_at_stop[self._epoch] = cur
        self._epoch += 1
        self._call("SetQueuedCmdClear")
        self._call("SetQueuedCmdStartExec")
        self._tail = self._learn_tail(register=True)  # the firmware may renumber after a clear
        self._seen = max(self._seen, self._call("GetQueuedCmdCurrentIndex")[0])
        self._planned = self.pose().joints

    # -- completion ---------------------------------------------------------------------------
    def is_done(self, motion: Motion) -> bool:
        """True once the arm has run *this* motion; a ``MotionError`` when it did not or may
        not have (module docstring), ``AlarmError`` while an alarm is active."""
        try:
            return self._is_done(motion)
        except NotRespondingError as exc:
            if isinstance(exc, MotionError):
                raise
            raise MotionLinkLost(f"{motion.kind} (queue index {motion.index}): {exc}") from None

    def _is_done(self, motion: Motion) -> bool:
        key = (motion.epoch, motion.index)
        if key in self._done:
            return True
        if key in self._failed:
            raise self._failed[key]
        if motion.epoch != self._epoch:
            if motion.index <= self._done_at_stop.get(motion.epoch, -1):
                return True
            raise MotionNotExecuted(
                f"{motion.kind} (queue index {motion.index}) was cancelled by stop()")
        cur = self._poll()
        if key in self._done:
            return True
        if key in self._failed:
            raise self._failed[key]
        if motion.epoch != self._epoch:  # a restart was found just now
            raise DeviceRestarted(f"{motion.kind} (queue index {motion.index}): the arm "
                                  "restarted", sent=UNCERTAIN)
        if cur >= motion.index:  # passed without being settled: not one of ours any more
            raise MotionUncertain(f"{motion.kind} (queue index {motion.index}): the queue "
                                  f"passed it (index {cur}) but its fate is unknown")
        self._check_alarms()
        self._stalled(motion, cur)
        if key in self._failed:
            raise self._failed[key]
        return False


def _is_reply(spec: p.CommandSpec, queued: bool, frame: p.Frame) -> bool:
    """A frame with the request's id and ctrl whose parameters decode (a frame that passes the
    checksum by chance but has the wrong size is not the answer)."""
    if not p.matches(spec, queued, frame):
        return False
    try:
        p.parse_reply(spec, frame, queued)
    except ProtocolError:
        return False
    return True


def _close(a: Sequence[float], b: Sequence[float], tol: float) -> bool:
    return all(abs(x - y) <= tol for x, y in zip(a, b))


def _fmt(j: Sequence[float]) -> str:
    return "(" + ", ".join(f"{v:.1f}" for v in j) + ")"


# ---------------------------------------------------------------------------------------------
# URI factories
# ---------------------------------------------------------------------------------------------
def _config_options(uri: DeviceUri, extra: dict) -> tuple[DobotConfig, dict, dict[str, str]]:
    spec = {
        "timeout": float,
        "retries": int,
        "tool": float,
        "speed": float,
        "clear": parse_bool,
        "dwell": float,
        "limits": str,
        **extra,
    }
    known, rest = uri.pop_options(spec)
    cfg = DobotConfig()
    if "timeout" in known:
        cfg.timeout = known.pop("timeout")
        if not cfg.timeout > 0:
            raise UriError(f"{uri.raw}: timeout must be > 0")
    if "retries" in known:
        cfg.retries = known.pop("retries")
        if cfg.retries < 0:
            raise UriError(f"{uri.raw}: retries must be >= 0")
    if "tool" in known:
        cfg.tool_mm = (known.pop("tool"), 0.0, 0.0)
    if "speed" in known:
        cfg.velocity_pct = known.pop("speed")
        if not 0 < cfg.velocity_pct <= 100:
            raise UriError(f"{uri.raw}: speed must be a percentage in (0, 100]")
    if "clear" in known:
        cfg.clear_on_connect = known.pop("clear")
    if "dwell" in known:
        cfg.grip_dwell_s = known.pop("dwell")
    if "limits" in known:
        name = known.pop("limits")
        if name not in LIMIT_PRESETS:
            raise UriError(f"{uri.raw}: limits must be one of {', '.join(LIMIT_PRESETS)}")
        cfg.limits = LIMIT_PRESETS[name]
    return cfg, known, rest


def open_serial(uri: DeviceUri) -> DobotArm:
    """``dobot+serial:///dev/ttyUSB0?baud=115200&timeout=0.5&retries=5&tool=59.7&speed=50``.

    The target may be any pyserial URL (``dobot+serial://socket://127.0.0.1:7777``,
    ``dobot+serial://spy:///dev/ttyUSB0?file=log.txt``); options this driver does not know are
    handed to that URL.
    """
    cfg, known, rest = _config_options(uri, {"baud": int})
    target = serial_target(uri, rest, "dobot+serial:///dev/ttyUSB0")
    link = SerialLink(target, baudrate=known.get("baud", 115200), timeout=cfg.timeout)
    try:
        return DobotArm(link, cfg)
    except BaseException:
        link.close()
        raise


def open_udp(uri: DeviceUri) -> DobotArm:
    """``dobot+udp://192.168.4.1:8899?timeout=0.4&retries=5`` (port defaults to 8899)."""
    cfg, _, rest = _config_options(uri, {})
    if rest:
        raise UriError(f"{uri.raw}: unknown option(s) {', '.join(sorted(rest))}")
    host, sep, port = uri.target.rpartition(":")
    if not sep:
        host, port = uri.target, "8899"
    if not host:
        raise UriError(f"{uri.raw}: no host given (e.g. dobot+udp://192.168.4.1:8899)")
    try:
        port_n = int(port)
        if not 0 < port_n < 65536:
            raise ValueError
    except ValueError:
        raise UriError(f"{uri.raw}: bad port {port!r}") from None
    link = UdpLink(host, port_n, timeout=cfg.timeout)
    try:
        return DobotArm(link, cfg)
    except BaseException:
        link.close()
        raise
