"""The in-process bus backend: every ``InprocBus`` of one cell name in this process shares a
hub; publishing puts the payload (the same JSON text as on the wire) on the queue of every bus
subscribed to the topic. Presence is explicit: ``announce``/``withdraw``/``close``."""

from __future__ import annotations

import threading

from armsm.bus import Bus

_LOCK = threading.Lock()
_HUBS: dict[str, _Hub] = {}


class _Hub:
    def __init__(self) -> None:
        self.buses: list[InprocBus] = []
        self.present: dict[tuple[str, str], InprocBus] = {}  # (role, sender) -> owner


def _hub(cell: str) -> _Hub:
    with _LOCK:
        return _HUBS.setdefault(cell, _Hub())


class InprocBus(Bus):
    """A bus shared by the objects of one process (see the module docstring)."""

    def __init__(self, cell: str, sender: str | None = None, role: str = "node") -> None:
        super().__init__(cell, sender, role)
        self._hub = _hub(cell)
        with _LOCK:
            self._hub.buses.append(self)

    def _put(self, topic: str, payload: str) -> None:
        with _LOCK:
            targets = [b for b in self._hub.buses if topic in b._topics and b is not self]
        for b in targets:
            b._queue.put(("msg", topic, payload))

    def _subscribe(self, topic: str) -> None:
        pass  # _put looks at _topics

    def _presence(self, role: str, alive: bool) -> None:
        with _LOCK:
            if alive:
                self._hub.present[(role, self.sender)] = self
            else:
                self._hub.present.pop((role, self.sender), None)
            watchers = [b for b in self._hub.buses if b._watching and b is not self]
        for b in watchers:
            b._queue.put(("presence", role, self.sender, alive))

    def _announce(self, role: str) -> None:
        self._presence(role, True)

    def _withdraw(self, role: str) -> None:
        self._presence(role, False)

    def _watch(self) -> None:
        with _LOCK:
            now = [k for k, owner in self._hub.present.items() if owner is not self]
        for role, sender in now:
            self._queue.put(("presence", role, sender, True))

    def _serve(self) -> None:
        pass  # _query reads the other buses' _retained

    def _query(self, topics: tuple[str, ...], timeout: float) -> list[tuple[str, str]]:
        with _LOCK:
            others = [b for b in self._hub.buses if b is not self]
        return [(t, b._retained[t]) for b in others for t in topics if t in b._retained]

    def _close(self) -> None:
        for role in list(self._roles):
            self.withdraw(role)
        with _LOCK:
            if self in self._hub.buses:
                self._hub.buses.remove(self)
