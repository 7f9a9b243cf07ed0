"""The machinery every armsm state machine shares, on top of transitions' HierarchicalMachine.

A machine is declared as data — a ``STATES`` table and a ``TRANSITIONS`` table, as transitions
takes them — and behaviour is attached by name:

* ``step_<state>(self)`` runs once per camera frame while ``<state>`` (the full nested name,
  e.g. ``grasping_approach``; a parent's ``step_grasping`` is the fallback) is active;
* ``enter_<state>(self)`` runs once after the machine has entered ``<state>``.

Both run inside ``step(frame)``, never inside transitions' callbacks, so an exception from the
arm cannot leave the model half-way through a transition (transitions does not roll back): a
``HalError`` raised by a handler is turned into the ``fault`` trigger with the error as reason.
Nothing here sleeps or reads the wall clock: time comes from the injected ``Clock`` and
advances only between steps. Per-state timeouts compare the clock with the entry time.

Every transition is logged as an ``Event`` (time, from, to, trigger, reason, data) to an
``EventLog`` (optionally a JSON-lines file) and to the transition listeners; decisions (a grasp
target, a plan) go to the decision listeners and the log as well.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, ClassVar, TextIO

from transitions.extensions import HierarchicalMachine

from armsm.tables import COMMON, SEP, state_names
from hal.arm import Motion
from hal.clock import Clock, SystemClock
from hal.errors import HalError, NotRespondingError

_PLAIN_TRANSITION_KEYS = frozenset({"trigger", "source", "dest", "conditions", "unless"})
_PLAIN_STATE_KEYS = frozenset({"name", "children", "initial"})


def _build_routes(cls: type) -> dict[tuple[str, str], list[tuple[str, tuple, tuple]]] | None:
    """``MachineBase.routes`` for ``cls`` (None where the tables are not plain data)."""
    parents: dict[str, str] = {}  # state -> its parent's full name
    initial: dict[str, str] = {}  # parent -> its initial child's full name
    children: dict[str, list[str]] = {}  # parent -> its children's full names

    def walk(items: list, prefix: str) -> bool:
        for s in items:
            if isinstance(s, dict):
                if set(s) - _PLAIN_STATE_KEYS or not isinstance(s["name"], str):
                    return False
                name = prefix + s["name"]
                kids = s.get("children") or []
                if kids:
                    children[name] = [prefix + s["name"] + SEP + (k if isinstance(k, str)
                                                                   else k["name"]) for k in kids]
                    first = s.get("initial")
                    if not isinstance(first, str):
                        return False
                    initial[name] = name + SEP + first
                    for k in children[name]:
                        parents[k] = name
                    if not walk(kids, name + SEP):
                        return False
            elif not isinstance(s, str):
                return False
        return True

    if not walk(cls.STATES, ""):
        return None
    names = cls.state_names()
    if any(hasattr(cls, f"on_{w}_{n}") for n in names for w in ("enter", "exit")):
        return None  # transitions would call those on a transition
    declared: list[tuple[str, str, str, tuple, tuple]] = []  # trigger, source, dest, if, unless
    for t in list(cls.TRANSITIONS) + list(cls.COMMON_TRANSITIONS):
        if isinstance(t, dict):
            if set(t) - _PLAIN_TRANSITION_KEYS:
                return None
            trigger, source, dest = t["trigger"], t["source"], t.get("dest")
            conds, unless = t.get("conditions", ()), t.get("unless", ())
        elif isinstance(t, (list, tuple)) and len(t) == 3:
            (trigger, source, dest), conds, unless = t, (), ()
        else:
            return None
        conds = (conds,) if isinstance(conds, str) else tuple(conds)
        unless = (unless,) if isinstance(unless, str) else tuple(unless)
        if not isinstance(dest, str) or not all(isinstance(c, str) for c in conds + unless):
            return None
        sources = names if source == "*" else ([source] if isinstance(source, str)
                                               else list(source))
        for src in sources:
            declared.append((trigger, src, dest, conds, unless))
    routes: dict[tuple[str, str], list[tuple[str, tuple, tuple]]] = {}
    for state in names:
        chain = [state]
        while chain[-1] in parents:
            chain.append(parents[chain[-1]])
        for src in chain:  # the state's own transitions first, then its parents'
            for trigger, s, dest, conds, unless in declared:
                if s == src:
                    while dest in initial:
                        dest = initial[dest]
                    routes.setdefault((state, trigger), []).append((dest, conds, unless))
    return routes


def jsonable(value: Any) -> Any:
    """``value`` made JSON-serialisable: objects with ``as_dict()`` by their dict, dict keys as
    strings, tuples as lists, numpy scalars/arrays by ``tolist()``, non-finite floats as None;
    anything else unchanged. Units are kept as they are (no conversion)."""
    if hasattr(value, "as_dict"):
        return jsonable(value.as_dict())
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if hasattr(value, "tolist"):
        return value.tolist()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


@dataclass(frozen=True)
class Event:
    """One line of the event log. ``kind`` is ``transition`` or ``decision``; ``t`` is clock
    time in seconds."""

    t: float
    kind: str
    src: str
    dst: str
    trigger: str
    reason: str = ""
    data: dict = field(default_factory=dict)

    def as_dict(self) -> dict:
        return {"time": round(self.t, 6), "kind": self.kind, "from": self.src, "to": self.dst,
                "trigger": self.trigger, "reason": self.reason, "data": jsonable(self.data)}


class EventLog:
    """Events in memory and, with ``sink``, as JSON lines (flushed line by line)."""

    def __init__(self, sink: TextIO | None = None) -> None:
        self.events: list[Event] = []
        self.sink = sink

    def append(self, event: Event) -> None:
        self.events.append(event)
        if self.sink is not None:
            self.sink.write(json.dumps(event.as_dict()) + "\n")
            self.sink.flush()

    def states(self) -> list[str]:
        """The sequence of states entered, starting with the first transition's source."""
        tr = [e for e in self.events if e.kind == "transition"]
        return ([tr[0].src] if tr else []) + [e.dst for e in tr]

    def reasons(self, trigger: str | None = None) -> list[str]:
        return [e.reason for e in self.events
                if e.kind == "transition" and (trigger is None or e.trigger == trigger)]


class MachineBase:
    """Base of the armsm machines; subclasses define ``STATES``, ``TRANSITIONS`` and handlers.

    Every machine also has ``stop`` (from any state to ``stopped``) and ``fault`` (from any
    state but ``stopped`` to ``fault``); entering ``fault`` halts the arm, clears its alarms and
    fires ``recover`` (subclasses route it to ``RECOVERY_STATE``). ``timeouts`` maps a state
    name (full nested name or a parent) to seconds; exceeding it fires ``fault`` with a reason
    naming the state.

    What the machines' handlers share: a motion is started on entering a state and handed to
    ``begin_motion`` (its deadline: expected time + ``motion_margin_s``), and polled once per
    frame with ``motion_finished()`` (a motion past its deadline is a fault); a handler that
    needs frames takes this step's with ``frame_or_timeout()`` (no frame for
    ``camera_timeout_s`` is a fault; ``restart_camera_timeout()`` on entering such a state).
    """

    STATES: ClassVar[list] = []
    TRANSITIONS: ClassVar[list] = []
    #: the machine's short name (``armsm graph``, the view, the bus state)
    NAME: ClassVar[str] = ""
    INITIAL: ClassVar[str] = "idle"
    #: the state the ``recover`` trigger leads to from ``fault`` (see ``enter_fault``)
    RECOVERY_STATE: ClassVar[str] = ""
    arm: Any = None  #: the machine's ``hal.Arm`` (subclasses set it)
    fault_reason: str = ""
    #: stop from anywhere, fault from anywhere but stopped (``armsm.tables.COMMON``)
    COMMON_TRANSITIONS: ClassVar[list] = COMMON

    def __init__(self, clock: Clock | None = None, log: EventLog | None = None,
                 timeouts: dict[str, float] | None = None, *, motion_margin_s: float = 10.0,
                 camera_timeout_s: float = 2.0) -> None:
        self.clock = clock or SystemClock()
        self.log = log or EventLog()
        self.timeouts = dict(timeouts or {})
        self.now = self.clock.now()
        self.entered_at = self.now
        self.frame: Any = None
        self.steps = 0
        #: a motion may take its expected time plus this (s) before ``motion_finished`` faults
        self.motion_margin_s = float(motion_margin_s)
        #: no frame for longer than this (s) makes ``frame_or_timeout`` fault
        self.camera_timeout_s = float(camera_timeout_s)
        #: the motion the machine waits for (``begin_motion``) and when it must be done by
        #: (clock time, s: started + expected time + ``motion_margin_s``)
        self.motion: Motion | None = None
        self.deadline = 0.0
        #: clock time (s) of the last frame ``frame_or_timeout`` received, or of the last
        #: ``restart_camera_timeout``
        self.last_frame_t = self.now
        #: work cycles completed: the machine is back where a cycle starts (pick: homed after
        #: carrying out a plan, finding nothing to do, or recovering from a fault; track: back
        #: at the recognition posture after placing a tag, or at rest after a fault)
        self.cycles = 0
        #: ``stop()`` was called (a requested stop, not one caused by an error)
        self.stop_requested = False
        self._pending_entry: str | None = None
        self._transition_listeners: list[Callable[[Event], None]] = []
        self._decision_listeners: list[Callable[[Event], None]] = []
        self.machine = HierarchicalMachine(
            model=self, states=self.STATES,
            transitions=list(self.TRANSITIONS) + list(self.COMMON_TRANSITIONS),
            initial=self.INITIAL, auto_transitions=False, ignore_invalid_triggers=True,
        )

    # -- the machine as a value -------------------------------------------------------------
    @classmethod
    def state_names(cls) -> list[str]:
        """Every state, nested ones with their full name (``grasping_approach``)."""
        return state_names(cls.STATES)

    def is_in(self, name: str) -> bool:
        """True in ``name`` or in any of its substates."""
        return self.state == name or self.state.startswith(name + SEP)

    # -- listeners ----------------------------------------------------------------------------
    def on_transition(self, listener: Callable[[Event], None]) -> None:
        """Call ``listener(event)`` after every transition."""
        self._transition_listeners.append(listener)

    def on_decision(self, listener: Callable[[Event], None]) -> None:
        """Call ``listener(event)`` for every decision (``Event.kind == "decision"``)."""
        self._decision_listeners.append(listener)

    def decide(self, what: str, reason: str = "", **data: Any) -> None:
        """Record a decision (e.g. ``grasp``, ``plan``, ``skip``) and tell the listeners."""
        ev = Event(self.now, "decision", self.state, self.state, what, reason, data)
        self.log.append(ev)
        for cb in self._decision_listeners:
            cb(ev)

    # -- firing -------------------------------------------------------------------------------
    def _is_stopped(self) -> bool:
        return self.state == "stopped"

    @classmethod
    def routes(cls) -> dict[tuple[str, str], list[tuple[str, tuple, tuple]]] | None:
        """The machine's transitions as a table, built once per class from ``STATES`` and the
        transition tables: ``(state, trigger)`` (full nested state names) -> the candidate
        transitions in the order transitions' HierarchicalMachine tries them (the state's own
        first, then its parents', each in declaration order), as ``(dest, conditions,
        unless)`` with ``dest`` the full name of the state finally entered (a parent's initial
        child followed) and the conditions as names of model methods. ``None`` when a table
        uses anything else transitions offers (callbacks, state features, internal
        transitions): then ``fire`` goes through transitions' own trigger.

        ``fire`` uses it instead of transitions' trigger (about 0.2 ms a transition here; the
        table: a few µs); tests/test_machine_routes.py checks it against transitions' own
        answer for every state and trigger of every machine."""
        if "_routes_table" not in cls.__dict__:
            cls._routes_table = _build_routes(cls)
        return cls._routes_table

    def fire(self, trigger: str, reason: str = "", **data: Any) -> bool:
        """Fire ``trigger``; log and notify if the state changed. Returns whether it did."""
        src = self.state
        table = self.routes()
        if table is None:
            if trigger not in self.machine.get_triggers(src):
                return False
            if not self.trigger(trigger):
                return False
        else:
            for dest, conditions, unless in table.get((src, trigger), ()):
                if all(getattr(self, c)() for c in conditions) and \
                        not any(getattr(self, c)() for c in unless):
                    self.machine.set_state(dest)  # no callbacks to run: see ``routes``
                    break
            else:
                return False
        if self.state == src and trigger in ("stop", "fault"):
            return False  # already there: nothing to log (other self-transitions re-enter)
        self.entered_at = self.now
        self._pending_entry = self.state
        ev = Event(self.now, "transition", src, self.state, trigger, reason, data)
        self.log.append(ev)
        for cb in self._transition_listeners:
            cb(ev)
        return True

    def _handler(self, prefix: str) -> Callable[[], Any] | None:
        name = self.state
        while True:
            fn = getattr(self, prefix + name, None)
            if fn is not None:
                return fn
            if SEP not in name:
                return None
            name = name.rsplit(SEP, 1)[0]

    def _timeout(self) -> float | None:
        name = self.state
        while True:
            if name in self.timeouts:
                return self.timeouts[name]
            if SEP not in name:
                return None
            name = name.rsplit(SEP, 1)[0]

    # -- driving ------------------------------------------------------------------------------
    def step(self, frame: Any = None) -> str:
        """Advance by one camera frame (``None``: no frame this time). Returns the state."""
        self.now = self.clock.now()
        self.frame = frame
        self.steps += 1
        try:
            self._run_entries()
            limit = self._timeout()
            if limit is not None and self.now - self.entered_at > limit:
                self.on_timeout(limit)
            else:
                fn = self._handler("step_")
                if fn is not None:
                    fn()
            self._run_entries()
        except HalError as exc:
            self.handle_error(exc)
        return self.state

    def _run_entries(self) -> None:
        for _ in range(32):  # entry actions may move on at once; bounded
            state = self._pending_entry
            if state is None:
                return
            self._pending_entry = None
            fn = getattr(self, "enter_" + state, None)
            if fn is not None:
                fn()
        raise RuntimeError(f"{type(self).__name__}: entry actions keep changing state")

    # -- motions and frames: what every machine's handlers share ----------------------------
    def begin_motion(self, motion: Motion) -> Motion:
        """Wait for ``motion`` (just started on the arm) from now on: ``motion_finished`` polls
        it, and it must be done by now + its expected time + ``motion_margin_s`` (clock s).
        Returns ``motion``."""
        self.motion = motion
        self.deadline = self.now + motion.expected_s + self.motion_margin_s
        return motion

    def motion_finished(self, what: str | None = None) -> bool:
        """Poll the current motion: True once the arm has finished it. Past its deadline (see
        ``begin_motion``) the machine faults ("timeout: WHAT (KIND) did not finish by S s";
        ``what``: the state's name unless given, S: seconds after the motion started) and
        this returns False, as it does while the motion runs."""
        m = self.motion
        if self.arm.is_done(m):
            return True
        if self.now > self.deadline:
            self.fire("fault", f"timeout: {what or self.state} ({m.kind}) did not finish by "
                               f"{self.deadline - m.started:.1f} s")
        return False

    def restart_camera_timeout(self) -> None:
        """Count the camera timeout from now (on entering a state that needs frames)."""
        self.last_frame_t = self.now

    def frame_or_timeout(self, why: str = "") -> Any:
        """This step's frame, or None; with none for longer than ``camera_timeout_s`` since the
        last one (or ``restart_camera_timeout``), the machine faults ("camera stopped: no
        frame for S s while STATE", then ``why`` when given)."""
        f = self.frame
        if f is None:
            gone = self.now - self.last_frame_t
            if gone > self.camera_timeout_s:
                self.fire("fault", f"camera stopped: no frame for {gone:.1f} s while "
                                   f"{self.state}" + (f": {why}" if why else ""))
            return None
        self.last_frame_t = self.now
        return f

    def on_timeout(self, limit: float) -> None:
        """Called when the current state outlived its timeout; default: ``fault``."""
        self.fire("fault", f"timeout: {self.state} took more than {limit:g} s")

    def handle_error(self, exc: HalError) -> None:
        """A HAL error inside a handler: ``fault`` with the error as reason; an arm that does not
        answer, or an error while already in ``fault``, ends in ``stopped`` instead."""
        self._pending_entry = None
        if self.state == "fault" or isinstance(exc, NotRespondingError):
            self.fire("stop", f"{type(exc).__name__}: {exc}")
            return
        try:
            self.fire("fault", f"{type(exc).__name__}: {exc}")
            self._run_entries()
        except HalError as again:
            # the fault state's own entry failed (arm gone): stop, logging why
            self._pending_entry = None
            self.fire("stop", f"{type(again).__name__} while handling a fault: {again}")

    def stop(self, reason: str = "stop requested") -> None:
        """Halt the arm now and go to ``stopped`` (from any state); an arm that cannot be
        halted is noted in the reason."""
        self.now = self.clock.now()
        self.stop_requested = True
        if self.arm is not None:
            try:
                self.arm.stop()
            except HalError as exc:
                reason += f" (arm stop failed: {exc})"
        self.fire("stop", reason)

    def on_fault(self) -> None:  # noqa: B027 - optional hook
        """Called on entering ``fault``, before the arm is halted (subclasses drop plans)."""

    def enter_fault(self) -> None:
        """Halt the arm, clear its alarms and ``recover`` into ``RECOVERY_STATE`` (where the
        machine brings the arm back to a safe posture); a fault raised in ``RECOVERY_STATE``
        itself means the recovery failed, and the machine stops."""
        last = self.log.events[-1] if self.log.events else None
        self.fault_reason = last.reason if last else ""
        self.on_fault()
        if self.arm is None:
            return
        self.arm.stop()
        if last is not None and last.src == self.RECOVERY_STATE:
            self.fire("stop", f"recovery failed: {self.fault_reason}")
            return
        alarms = self.arm.alarms()
        if alarms:
            self.arm.clear_alarms()
            self.decide("recover", "alarm cleared", alarms=[str(a) for a in alarms])
        self.fire("recover", f"recovering from: {self.fault_reason}")
