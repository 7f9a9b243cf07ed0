"""What a view page shows, held between the thread that runs a machine (or reads a bus cell) and
the web server's thread (``armsm.view.server``).

The status is one small JSON-able dict (state, path taken, plan, placed and skipped, the arm's
pose, presence, why the arm waits...), plus the newest events (a bounded deque) and the newest
camera frame. Every change bumps ``version`` and calls the listeners (the server wakes its
pages). Frames cost nothing while no page watches: ``wants_frame()`` is False, so the machine's
thread neither copies nor draws; while pages watch it is True at most ``max_fps`` times a
second, and drawing and JPEG encoding happen on the server's side (``take_frame``)."""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Any

#: fields every status has (a page can rely on them)
STATUS_FIELDS = ("kind", "title", "machine", "states", "state", "path", "t", "summary", "plan",
                 "step", "placed", "skipped", "pose", "presence", "why", "semaphore", "track",
                 "controls", "note")


class ViewModel:
    """The shared state of one view. ``kind``: ``pick``, ``track``, ``camera`` (a camera
    process), ``preview`` (``armsm view --camera``) or ``cell`` (``armsm view --bus``);
    ``max_fps``: frames handed to pages per second at most; ``events_kept``: the newest events
    kept for a page that opens late; ``path_kept``: states of the path taken kept."""

    def __init__(self, kind: str, title: str = "", *, max_fps: float = 10.0,
                 events_kept: int = 200, path_kept: int = 60) -> None:
        if not (max_fps > 0 and max_fps < float("inf")):
            raise ValueError(f"max_fps must be a finite number > 0, got {max_fps!r}")
        self._lock = threading.Lock()
        self.status: dict[str, Any] = {name: None for name in STATUS_FIELDS}
        self.status.update(kind=kind, title=title or kind, states=[], path=[], placed=0,
                           skipped=[], presence=[], why="", controls=[], note="")
        self.events: deque[dict] = deque(maxlen=events_kept)
        self.events_total = 0
        self.path_kept = path_kept
        self.version = 0
        self.viewers = 0  #: pages that take frames now (the server counts them)
        self.period_s = 1.0 / max_fps
        self.frame_seq = 0  #: frames handed to the server so far
        self._frame: tuple[int, Any, Any] | None = None
        self._frame_wall = -float("inf")
        self._listeners: list[Callable[[], None]] = []
        #: set by the server every status period while a page watches (and when the next frame
        #: falls due), cleared by the machine's watcher when it has looked: between two ticks a
        #: watched machine's quiet frame costs what an unwatched one does (no clock read)
        self.due = False
        self.diagram_svg: str | None = None  #: the machine's diagram (``armsm.graph.render``)

    # -- changes (any thread) --------------------------------------------------------------------
    def listen(self, listener: Callable[[], None]) -> None:
        """Call ``listener()`` after every change (from the changing thread: keep it short)."""
        self._listeners.append(listener)

    def patch(self, **fields: Any) -> None:
        """Set status fields; listeners are told only when something changed."""
        with self._lock:
            changed = {k: v for k, v in fields.items() if self.status.get(k) != v}
            if not changed:
                return
            self.status.update(changed)
            self.version += 1
        self._notify()

    def enter(self, state: str) -> None:
        """The machine entered ``state``: the current state and the path taken (bounded)."""
        with self._lock:
            path = [*self.status["path"], state][-self.path_kept:]
            self.status.update(state=state, path=path)
            self.version += 1
        self._notify()

    def add_event(self, event: dict) -> None:
        """One event (``armsm.core.Event.as_dict()`` form) for the page's log."""
        with self._lock:
            self.events.append(event)
            self.events_total += 1
            self.version += 1
        self._notify()

    def _notify(self) -> None:
        for listener in list(self._listeners):
            listener()

    # -- reading (the server) --------------------------------------------------------------------
    def snapshot(self, events_since: int = 0) -> dict[str, Any]:
        """The status, the events numbered ``events_since`` and later (numbered from 0 over the
        whole run; those no longer kept are left out), ``events_total``, ``version``,
        ``frame_seq`` and the wall time ``sent_at`` (s since the epoch, for latency)."""
        with self._lock:
            first = self.events_total - len(self.events)
            skip = max(0, events_since - first)
            events = list(self.events)[skip:]
            return {"status": dict(self.status), "events": events,
                    "events_from": first + skip, "events_total": self.events_total,
                    "version": self.version, "frame_seq": self.frame_seq,
                    "sent_at": time.time()}

    # -- frames ----------------------------------------------------------------------------------
    @property
    def frame_wall(self) -> float:
        """Wall time (``time.monotonic``) the last frame was handed over (-inf before any)."""
        return self._frame_wall

    def wants_frame(self) -> bool:
        """True when a page watches and the last frame was handed over at least one period ago
        (wall clock): only then should the machine's thread call ``put_frame``."""
        return self.viewers > 0 and time.monotonic() - self._frame_wall >= self.period_s

    def put_frame(self, image: Any, draw: Callable[[Any], Any] | None = None) -> None:
        """The newest frame: ``image`` (BGR or grey, a copy the caller will not change) and
        ``draw(image) -> image`` (the overlay, run on the server's side; None: as it is)."""
        with self._lock:
            self._frame_wall = time.monotonic()
            self.frame_seq += 1
            self._frame = (self.frame_seq, image, draw)
        self._notify()

    def take_frame(self) -> tuple[int, Any, Any] | None:
        """``(seq, image, draw)`` of the newest frame, or None before the first."""
        with self._lock:
            return self._frame
