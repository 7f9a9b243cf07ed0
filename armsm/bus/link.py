"""Adapters between the bus and the single-threaded machines, all driven from the caller's loop.

``MachineLink(machine, bus)`` attaches to a ``PickAndPlace`` from outside, through its public
API: each ``pump()`` (once per loop iteration) drains the bus and

* applies the semaphore — edge-triggered: a repeated colour does nothing; the effective colour
  is red while a required peer is missing (a role in ``require``, and the role of whoever sent
  the last green unless an operator: a person's command does not stay), so when the carrier or
  a camera disappears the arm finishes its current motion and pauses (the reason is logged as
  a ``presence-lost`` decision), and it resumes when a peer of that role is back and the last
  semaphore is still green; a semaphore or command is taken only from a sender present under
  a role allowed to send it (``armsm.bus.security``);
* handles ``commands`` (``stop``; others go to the handlers in ``link.commands``, e.g.
  ``SimDock.handle`` for ``deliver``);
* publishes every transition and decision on ``events`` and the ``state`` on each transition
  and every ``state_period_s`` (wall seconds). What the machine reports while it reacts is
  queued and sent after the reaction, so an arm command goes out first: ``pump()`` sends what
  the machine reported since the last call (its ``step``s) and what its own handling caused;
  ``flush()`` sends it at once (call it after ``step`` to report with no delay).

``publish_detections`` and ``DetectionFeed`` carry a camera process's ``VisionResult`` — and,
when the camera process has the table calibration, its ``armsm.perceive.Observation`` — to arm
processes (a feed made with ``link=`` gets them from that link's ``pump``; ``take()`` hands each
new observation over once, for ``PickAndPlace.step``); ``SimDock`` lets a carrier put bricks
into a simulator's scene.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Iterable
from dataclasses import replace
from typing import Any

from armsm.bus import Bus, Message, Presence
from armsm.bus.security import AllowList

log = logging.getLogger("armsm.bus")

#: roles whose green does not make them required (they send a command and go)
STAYS_NOT = ("operator",)


class MachineLink:
    """A machine on the bus; see the module docstring. ``role`` is announced as present."""

    def __init__(self, machine: Any, bus: Bus, *, require: Iterable[str] = (),
                 role: str = "arm", state_period_s: float = 0.5) -> None:
        self.machine, self.bus = machine, bus
        self.require = set(require)
        self.state_period_s = state_period_s
        self.wanted = "red"  #: the last semaphore colour received
        self.applied = "red"  #: the colour last given to the machine
        self.green_role: str | None = None  #: role of the sender of the last green
        self.green_sender: str | None = None
        self.peers: dict[str, str] = {}  #: sender -> role of the peers present now
        self.pause_reason = ""
        #: the last semaphore received: {"color", "sender", "seq"} (None: none yet)
        self.last_semaphore: dict | None = None
        self.why = ""  #: why the machine is not moving now ("" when it is; see ``waiting_why``)
        self._told = ""  # the reason last given as a "why" decision
        self.commands: dict[str, Callable[[Message], None]] = {}
        #: who may send semaphores and commands (``armsm.bus.security.SENDERS``)
        self.allow = AllowList(machine)
        self.feed: DetectionFeed | None = None  #: gets the detections when set (``attach``)
        self._last_state_t = 0.0
        self._outbox: list[tuple[str, dict]] = []
        bus.subscribe("semaphore", "commands")
        bus.watch_presence()
        bus.announce(role)
        machine.on_transition(self._on_event)
        machine.on_decision(self._on_event)
        self._explain()
        self.flush()

    # -- the loop ------------------------------------------------------------------------------
    def pump(self, timeout: float = 0.0) -> int:
        """Drain the bus (waiting up to ``timeout`` s for the first item) and act on it; returns
        how many items were handled. Call it from the machine's thread only."""
        self.flush()
        items = self.bus.poll(timeout)
        for item in items:
            if isinstance(item, Presence):
                self._presence(item)
            elif item.topic == "semaphore":
                self._semaphore(item)
            elif item.topic == "commands":
                self._command(item)
            elif item.topic == "detections" and self.feed is not None:
                self.feed.accept(item)
        self._apply()
        self._explain()
        if time.time() - self._last_state_t >= self.state_period_s:
            self.publish_state()
        self.flush()
        return len(items)

    def flush(self) -> None:
        """Send what the machine reported (events, state) and is still queued, in order."""
        out, self._outbox = self._outbox, []
        for topic, body in out:
            self.bus.publish(topic, body)

    def missing(self) -> list[str]:
        """Required roles with no peer present now: those of ``require`` and the role of the
        last green's sender (a carrier that turned it green must stay while the arm works;
        an operator's green, a command that ends, needs nobody to stay)."""
        need = set(self.require)
        if self.green_role is not None and self.green_role not in STAYS_NOT:
            need.add(self.green_role)
        have = set(self.peers.values())
        return sorted(need - have)

    def waiting_why(self) -> str:
        """Why the machine is not moving now, in words ("" while it works): the semaphore it
        waits for (and who turned it red), the roles a green waits for, why it is paused,
        stale observations."""
        m, last = self.machine, self.last_semaphore
        state = m.state
        if state == "waiting":
            if self.wanted == "green" and self.missing():
                return (f"green from {self.green_sender}, waiting for "
                        f"{', '.join(self.missing())} (not present)")
            if last is None:
                return "waiting for the semaphore (none received yet)"
            if last["color"] == "red":
                return f"waiting for the semaphore: red from {last['sender']}"
            return ""
        if state == "paused":
            return "paused: " + (self.pause_reason or (
                f"semaphore red from {last['sender']}" if last else "semaphore red"))
        return getattr(m, "perceiving_why", "")

    def _explain(self) -> None:
        """A ``why`` decision (logged, printed, published) whenever the reason changes."""
        why = self.waiting_why()
        if why != self._told:
            self._told = why
            if why:
                self.machine.decide("why", why)
            self.publish_state()

    def publish_state(self) -> None:
        """Queue the machine's state and summary (sent by ``flush``, ``pump``)."""
        self._last_state_t = time.time()
        self.why = self.waiting_why()
        self._outbox.append(("state", {"machine": self.machine.NAME,
                                       "state": self.machine.state,
                                       "summary": _plain(self.machine.summary()),
                                       "semaphore": self.applied, "missing": self.missing(),
                                       "why": self.why,
                                       "last_semaphore": self.last_semaphore}))

    # -- handlers ------------------------------------------------------------------------------
    def _semaphore(self, msg: Message) -> None:
        if not self.allow.allows(msg, self.peers.get(msg.sender)):
            return  # refused: not from a role that may (logged once per sender)
        color = msg.body.get("color")
        if color not in ("green", "red"):
            log.warning("bus: ignored a semaphore from %s: colour %r", msg.sender, color)
            return
        self.wanted = color
        self.last_semaphore = {"color": color, "sender": msg.sender, "seq": msg.seq}
        if color == "green":
            self.green_sender = msg.sender
            self.green_role = self.peers.get(msg.sender)

    def _presence(self, p: Presence) -> None:
        if p.alive:
            new = p.sender not in self.peers
            self.peers[p.sender] = p.role
            if p.sender == self.green_sender:
                self.green_role = p.role
            log.info("bus: %s %s is present", p.role, p.sender)
            if new:
                self.publish_state()  # a newcomer learns where the machine is at once
            return
        if self.peers.pop(p.sender, None) is None:
            return
        log.info("bus: %s %s is gone", p.role, p.sender)
        if p.role in self.missing() and self.wanted == "green":
            self.pause_reason = f"{p.role} {p.sender} gone (liveliness lost)"
            self.machine.decide("presence-lost", self.pause_reason + ": pausing after the "
                                "current motion", role=p.role, sender=p.sender)

    def _apply(self) -> None:
        color = "green" if self.wanted == "green" and not self.missing() else "red"
        if color == self.applied:
            return
        self.applied = color
        if color == "green" and self.pause_reason:
            self.machine.decide("presence-back", f"resuming: {self.pause_reason} before, "
                                "now back")
            self.pause_reason = ""
        self.machine.semaphore(color)
        self.publish_state()

    def _command(self, msg: Message) -> None:
        if not self.allow.allows(msg, self.peers.get(msg.sender)):
            return  # refused: not from a role that may (logged once per sender)
        cmd = msg.body.get("cmd")
        if cmd == "stop":
            self.machine.stop(f"stop from {msg.sender}: {msg.body.get('reason', '')}".strip())
        elif isinstance(cmd, str) and cmd in self.commands:
            self.commands[cmd](msg)
        else:
            log.info("bus: ignored command %r from %s", cmd, msg.sender)

    def _on_event(self, ev: Any) -> None:
        self._outbox.append(("events", ev.as_dict()))
        if ev.kind == "transition":
            self.publish_state()


class SimDock:
    """The simulator's loading bay: a ``deliver`` command adds its bricks to ``world``'s scene
    and is acknowledged by a ``delivery`` event (``data``: ``bricks``, ``ref`` = the command's
    seq, ``to`` = its sender)."""

    def __init__(self, world: Any, link: MachineLink) -> None:
        self.world, self.link = world, link
        link.commands["deliver"] = self.handle

    def handle(self, msg: Message) -> None:
        from vision.render import Brick

        try:
            new = [Brick(str(b["color"]), float(b["x_mm"]), float(b["y_mm"]),
                         float(b.get("yaw_deg", 0.0))) for b in msg.body.get("bricks", [])]
        except (KeyError, TypeError, ValueError) as exc:
            log.warning("bus: ignored a bad deliver command from %s: %s", msg.sender, exc)
            return
        scene = self.world.scene
        self.world.scene = replace(scene, bricks=list(scene.bricks) + new)
        m = self.link.machine
        self.link.bus.publish("events", {
            "time": round(m.now, 6), "kind": "delivery", "from": m.state, "to": m.state,
            "trigger": "delivered", "reason": f"{len(new)} bricks from {msg.sender}",
            "data": {"bricks": len(new), "ref": msg.seq, "to": msg.sender}})


def detections_body(result: Any, observation: Any = None) -> dict:
    """The ``detections`` body of a ``vision.pipeline.VisionResult`` (pixels, px/s), with the
    frame's ``armsm.perceive.Observation`` (arm frame, mm) as ``located`` when given."""
    body = {"frame_t": result.timestamp,
            "tags": [{"id": _plain(d.id), "center": _plain(d.center),
                      "corners": _plain(d.corners)} for d in result.detections],
            "tracks": [{"id": _plain(t.tag_id), "serial": t.serial, "center": _plain(t.center),
                        "velocity": _plain(t.velocity), "stationary": bool(t.stationary)}
                       for t in result.tracks]}
    if observation is not None:
        body["located"] = observation.as_dict()
    return body


def publish_detections(bus: Bus, result: Any, observation: Any = None,
                       latency_s: float | None = None) -> int:
    """Publish one camera step's detections (and its observation); ``latency_s``: how long
    the camera process took to make them (wall seconds, added to their age on the other side).
    Returns the message's seq."""
    body = detections_body(result, observation)
    if latency_s is not None:
        body["latency_s"] = round(float(latency_s), 6)
    return bus.publish("detections", body)


class DetectionFeed:
    """The consumer side: ``update()`` drains the bus and keeps the newest detections (older or
    duplicated frames are dropped by the bus); ``latest`` is that body or None, ``sender`` its
    sender. Latest wins: of each camera's observations (``located``) only the newest is kept
    until ``take()`` (at most ``keep`` cameras, the longest silent dropped first), so a machine
    that fell behind, or a burst from many cameras, never queues stale frames; ``take()`` hands
    each over once with its ``age_s``: the wall-clock time since its camera sent it (the
    envelope's ``t``; clocks of other machines must be in step, e.g. NTP) plus the camera's own
    processing time (``latency_s`` in the body). A malformed observation is logged and dropped
    (``rejected`` counts them); ``replaced`` counts observations superseded before a take."""

    def __init__(self, bus: Bus, link: MachineLink | None = None, keep: int = 16) -> None:
        self.bus, self.link, self.keep = bus, link, keep
        self.latest: dict | None = None
        self.sender: str | None = None
        self.received = 0
        self.rejected = 0
        self.replaced = 0
        self.unlocated = 0  #: bodies without ``located`` (pixels only)
        self._pending: dict[str, tuple[float, Any]] = {}  # sender -> (sent at, observation)
        self._taking = self._warned = False  # warn a consumer of observations, once
        #: detections only from cameras (``armsm.bus.security.SENDERS``)
        self.allow = AllowList(link.machine if link is not None else None)
        bus.subscribe("detections")
        if link is not None:  # the link drains the bus and hands detections over
            link.feed = self

    def update(self, timeout: float = 0.0) -> dict | None:
        """Drain the bus (only without a link) and return the newest detections body."""
        if self.link is None:
            for item in self.bus.poll(timeout):
                if isinstance(item, Message) and item.topic == "detections":
                    self.accept(item)
        return self.latest

    def accept(self, msg: Message) -> None:
        """Keep ``msg``'s body if it is a detections body from a camera: its role announced
        as present (with a link; without one, that its sender id is a camera's,
        ``camera-...``: as self-declared as presence on a bus without credentials). Others
        are refused (``allow``; logged once per sender)."""
        role = (self.link.peers.get(msg.sender) if self.link is not None
                else msg.sender.partition("-")[0] or None)
        if not self.allow.allows(msg, role):
            return
        if not isinstance(msg.body.get("tags"), list):
            log.warning("bus: ignored detections from %s without tags", msg.sender)
            return
        self.latest, self.sender = msg.body, msg.sender
        self.received += 1
        if "located" not in msg.body:
            self.unlocated += 1
            if self._taking and not self._warned:
                self._warned = True
                log.warning("bus: detections from %s carry no located objects (a camera "
                            "process without --table): nothing to plan from", msg.sender)
        else:
            from armsm.perceive import Observation, ObservationError

            try:
                obs = Observation.from_dict(msg.body["located"])
            except ObservationError as exc:
                self.rejected += 1
                log.warning("bus: ignored detections from %s: %s", msg.sender, exc)
                return
            latency = msg.body.get("latency_s", 0.0)
            latency = float(latency) if isinstance(latency, (int, float)) and \
                0 <= latency < 3600 else 0.0
            if self._pending.pop(msg.sender, None) is not None:
                self.replaced += 1
            self._pending[msg.sender] = (msg.t - latency, obs)
            while len(self._pending) > self.keep:
                self._pending.pop(next(iter(self._pending)))

    @property
    def pending(self) -> int:
        """Observations waiting for ``take()`` (at most one per camera)."""
        return len(self._pending)

    def take(self) -> list:
        """The newest observation of each camera received since the last call, oldest first,
        each with its ``age_s`` now."""
        self._taking = True
        now = time.time()
        out = sorted(self._pending.values(), key=lambda p: p[0])
        self._pending = {}
        return [replace(obs, age_s=max(0.0, now - sent)) for sent, obs in out]


def _plain(value: Any) -> Any:
    from armsm.core import jsonable  # lazily: the bus does not need transitions

    return jsonable(value)
