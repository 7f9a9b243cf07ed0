"""Feeding a view from a machine in this process (``MachineWatcher``) or from a bus cell
(``CellWatcher``).

``MachineWatcher`` listens to the machine's transitions and decisions (cheap: a dict per
event) and is the run loop's ``on_step`` hook: after each step it refreshes the status when
something changed, reads the arm's pose at most ``pose_hz`` times a second and only while a
page watches (a pose is a round trip on a real arm), and hands over a frame with its overlay
only when the model wants one (``ViewModel.wants_frame``). Controls from the page (semaphore,
stop) are queued by the server's thread and applied here, on the machine's thread, before the
next step — the machine is never touched from two threads.

``CellWatcher`` reads a bus cell (``armsm.bus.Bus``): the arm's published state and events,
who is present, the semaphore; it recalls the retained state of a cell it joins late. Its
controls publish on the cell as an operator."""

from __future__ import annotations

import queue
import time
from typing import Any

from armsm.core import jsonable
from armsm.view.annotate import OVERLAYS
from armsm.view.model import ViewModel

#: what a page can ask for
CONTROLS = ("green", "red", "stop")


def _pose(arm: Any) -> dict | None:
    try:
        p = arm.pose()
    except Exception:  # noqa: BLE001 - the view never fails the run: no pose shown
        return None
    return {"x": round(p.x, 2), "y": round(p.y, 2), "z": round(p.z, 2), "r": round(p.r, 2)}


def _plan(machine: Any, cache: dict) -> list | None:
    """The plan's steps as dicts, made once per plan (``cache``: the last plan and its list)."""
    plan = getattr(machine, "plan", None)
    if plan is None or not hasattr(plan, "steps"):
        return None
    if cache.get("plan") is not plan:
        cache.update(plan=plan, steps=[s.as_dict() for s in plan.steps])
    return cache["steps"]


def _track(machine: Any) -> dict | None:
    if not hasattr(machine, "error_px"):
        return None
    track = machine.track
    depth = None if track is None else track.depth
    return {"target_id": jsonable(machine.target_id),
            "error_px": None if machine.error_px is None
            else [round(float(v), 1) for v in machine.error_px],
            "depth_mm": round(float(depth.mm), 1)
            if depth is not None and depth.valid else None,
            "grasps": machine.grasps}


class Controls:
    """The page's controls, queued by the server's thread (``request``) and taken on the
    thread that owns the machine or the bus (``pending``), so neither is touched from two."""

    def __init__(self) -> None:
        self._requests: queue.SimpleQueue = queue.SimpleQueue()

    def request(self, action: str) -> None:
        """A control from the page (any thread); ValueError for one that is not in
        ``CONTROLS``."""
        if action not in CONTROLS:
            raise ValueError(f"unknown control {action!r} (one of {', '.join(CONTROLS)})")
        self._requests.put(action)

    def pending(self) -> list[str]:
        """The controls requested since the last call, oldest first."""
        if self._requests.empty():  # the usual case, every frame: no exception raised
            return []
        out = []
        while True:
            try:
                out.append(self._requests.get_nowait())
            except queue.Empty:
                return out


class MachineWatcher(Controls):
    """Keeps ``model`` up to date with ``machine`` (an ``armsm.core.MachineBase``) in this
    process; ``on_step(machine, item)`` is the run loop's hook. The page's controls call the
    machine's own ``semaphore(colour)`` and ``stop(reason)``; ``controls``: which the page
    offers (default: those the machine has); ``frame_budget``: see the attribute."""

    def __init__(self, machine: Any, model: ViewModel, *, pose_hz: float = 2.0,
                 controls: tuple[str, ...] | None = None, frame_budget: float = 0.05) -> None:
        super().__init__()
        self.machine, self.model = machine, model
        self.pose_period_s = 1.0 / pose_hz
        self._pose_wall = -float("inf")
        self._overlay = OVERLAYS.get(machine.NAME)
        self._seen = -1
        self.link: Any = None
        self._plans: dict = {}
        #: the status (times, counts, the track figures) is refreshed this often (s) while a page
        #: watches; what the machine logs (transitions, decisions) goes out at once anyway
        self.refresh_s = 0.2
        self._refresh_wall = -float("inf")
        #: the share of the machine thread's wall time that taking frames for pages may use: a
        #: frame that took T s to get (a simulator renders on demand) delays the next by
        #: T / frame_budget (a real camera's frame costs a copy: the model's rate applies)
        self.frame_budget = frame_budget
        self._next_frame_wall = -float("inf")
        if controls is None:
            controls = CONTROLS if hasattr(machine, "semaphore") else ("stop",)
        model.patch(machine=machine.NAME, states=machine.state_names(), controls=list(controls),
                    t=round(machine.now, 3), summary=jsonable(machine.summary()))
        model.enter(machine.state)
        machine.on_transition(self._on_transition)
        machine.on_decision(self._on_decision)

    def _on_transition(self, ev: Any) -> None:
        self.model.add_event(ev.as_dict())
        self.model.enter(ev.dst)
        self._refresh()

    def _on_decision(self, ev: Any) -> None:
        self.model.add_event(ev.as_dict())

    def attach(self, link: Any) -> None:
        """Show the bus cell of ``link`` (an ``armsm.bus.link.MachineLink``) too: who is
        present, and why the arm waits."""
        self.link = link
        self._seen = -1  # refresh at the next step

    def _refresh(self) -> None:
        m = self.machine
        link = self.link
        if link is not None:
            self.model.patch(
                presence=[{"sender": s, "role": r} for s, r in
                          sorted(link.peers.items(), key=lambda kv: (kv[1], kv[0]))],
                why=link.why, semaphore=link.applied)
        summary = jsonable(m.summary())
        self.model.patch(t=round(m.now, 3), summary=summary, plan=_plan(m, self._plans),
                         step=getattr(m, "index", None), placed=summary.get("placed", 0),
                         skipped=summary.get("skipped", []), track=_track(m),
                         **({} if link is not None else {
                             "semaphore": getattr(m, "light", None),
                             "why": m.fault_reason if m.state in ("fault", "stopped") else ""}))

    def apply_requests(self) -> None:
        """Carry out the page's controls (the machine's thread)."""
        for action in self.pending():
            if action == "stop":
                self.machine.stop("stop from the view")
            else:
                self.machine.semaphore(action)

    def on_step(self, machine: Any, item: Any) -> None:
        """After a step: controls, the status (when the machine logged something, and every
        ``refresh_s`` while a page watches: times, counts, the track figures), the pose (while a
        page watches, at ``pose_hz``) and the frame (when the model wants one). Only what was
        logged, and the server's tick (``ViewModel.due``, every status period while a page
        watches), make it look: a frame with neither costs a few attribute reads, watched or
        not."""
        if not self._requests.empty():
            self.apply_requests()
        model = self.model
        events = len(machine.log.events)
        if events == self._seen and not model.due:
            return  # nothing logged, no tick: the whole cost of a quiet frame
        model.due = False
        wall = time.monotonic()
        if events != self._seen or wall - self._refresh_wall >= self.refresh_s:
            self._seen = events
            self._refresh_wall = wall
            self._refresh()
        if model.viewers <= 0:
            return
        if machine.arm is not None and wall - self._pose_wall >= self.pose_period_s:
            self._pose_wall = wall
            model.patch(pose=_pose(machine.arm), t=round(machine.now, 3))
        if item is not None and model.wants_frame() and wall >= self._next_frame_wall:
            t0 = time.perf_counter()
            image = getattr(item, "image", None)  # a simulator may render it only now
            if image is not None:
                draw = self._overlay(machine) if self._overlay is not None else None
                model.put_frame(image, draw)  # frames are never changed once delivered
            spent = time.perf_counter() - t0
            self._next_frame_wall = wall + spent / self.frame_budget
        elif item is not None and model.wants_frame():
            model.due = True  # the frame waits out its budget: look again next step


class CellWatcher(Controls):
    """Keeps ``model`` up to date with a bus cell: ``bus`` an ``armsm.bus.Bus`` of its own,
    opened with the role ``operator`` (the role that may send semaphores and commands,
    ``armsm.bus.security.SENDERS``; with a cell's credentials, the operator's certificate).
    ``pump(timeout)`` reads what arrived (the caller's loop). Controls publish a semaphore or a
    ``stop`` command on the cell; the arm decides whether to act on them."""

    def __init__(self, bus: Any, model: ViewModel, recall_s: float = 1.0) -> None:
        super().__init__()
        self.bus, self.model = bus, model
        self.present: dict[str, str] = {}  # sender -> role
        bus.subscribe("semaphore", "state", "events", "commands")
        bus.watch_presence()
        bus.announce()
        model.patch(machine=None, controls=list(CONTROLS), note="waiting for an arm's state")
        for msg in bus.recall(timeout=recall_s):
            self._message(msg)

    def pump(self, timeout: float = 0.0) -> int:
        """Publish the page's controls, then read what arrived (up to ``timeout`` s); returns
        the messages handled."""
        for action in self.pending():
            if action == "stop":
                self.bus.publish("commands", {"cmd": "stop", "reason": "stop from the view"})
            else:
                self.bus.publish("semaphore", {"color": action, "reason": "from the view"})
                self.model.patch(semaphore=action)
        items = self.bus.poll(timeout)
        for item in items:
            if hasattr(item, "topic"):
                self._message(item)
            else:
                self._presence(item)
        return len(items)

    def _presence(self, p: Any) -> None:
        if p.alive:
            self.present[p.sender] = p.role
        else:
            self.present.pop(p.sender, None)
        self.model.patch(presence=[{"sender": s, "role": r}
                                   for s, r in sorted(self.present.items(),
                                                      key=lambda kv: (kv[1], kv[0]))])

    def _message(self, msg: Any) -> None:
        body = msg.body
        if msg.topic == "state":
            summary = body.get("summary") or {}
            name = body.get("machine")
            fields: dict[str, Any] = dict(
                summary=summary, placed=summary.get("placed", 0),
                skipped=summary.get("skipped", []), why=body.get("why", ""),
                semaphore=body.get("semaphore"), note=f"state from {msg.sender}")
            if name and name != self.model.status.get("machine"):
                from armsm.view import diagram_of

                self.model.diagram_svg = diagram_of(name)
                fields["machine"] = name
                fields["states"] = _state_names(name)
            self.model.patch(**fields)
            if body.get("state") and body["state"] != self.model.status.get("state"):
                self.model.enter(body["state"])
        elif msg.topic == "events":
            self.model.add_event(body)
        elif msg.topic == "semaphore":
            self.model.patch(semaphore=body.get("color"))

    def close(self) -> None:
        self.bus.close()


def _state_names(name: str) -> list[str]:
    from armsm.graph import table_of

    cls = table_of(name)
    return cls.state_names() if cls is not None else []
