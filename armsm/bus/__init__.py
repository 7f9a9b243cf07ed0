"""A small message bus between the processes of one work cell: arms, cameras, a carrier, an
operator. Two backends with one interface (``Bus``):

* ``inproc://CELL`` — in this process only (the default; no extra dependency);
* ``zenoh://CELL`` — eclipse-zenoh peers (``pip install armsm[zenoh]``; imported only when such
  a URI is opened). Topology on one machine (the default): every process is a peer that tries
  to listen on the cell's hub endpoint (``hub=``, default ``tcp/127.0.0.1:7447``; one process
  holds it at a time, the others retry every 0.1-0.5 s) and on an ephemeral loopback port of
  its own, and connects to the hub. The hub's holder hands newcomers the others' locators
  (zenoh's gossip scouting) and every process links to every other directly, so the cell is a
  full mesh: the holder's death (the first process, say) splits nothing, and another process
  takes the hub port for later newcomers. Across machines: ``armsm bus router`` on one
  machine (a zenoh router on ``tcp/0.0.0.0:7447``) and ``zenoh://CELL?connect=tcp/HOST:7447``
  in every process (it then listens on an ephemeral port of every interface; the router passes
  discovery on and forwards between peers that cannot reach each other). Options: ``hub``,
  or ``listen`` and ``connect`` (endpoints, comma-separated or repeated) to lay it out
  yourself, ``mode`` (``peer``, default, or ``client``: through a router only), ``multicast``
  (``1`` to enable multicast scouting; off by default), ``tls=DIR`` (the cell's credentials,
  ``armsm bus keys``: every link mutual TLS and zenoh's access control by role; see
  ``armsm.bus.security``). Nothing listens on another interface
  than loopback unless a ``connect`` endpoint is another machine or a ``listen`` endpoint
  says so.

Key expressions, all under one cell name (letters, digits, ``-``, ``_``)::

    armsm/<cell>/semaphore    {"color": "green" | "red", "reason": str}
    armsm/<cell>/detections   {"frame_t": s, "tags": [{"id", "center": [u, v] px,
                               "corners": [[u, v] x 4] px}], "tracks": [{"id", "serial",
                               "center", "velocity" px/s, "stationary"}],
                               "located": {"t": s, "table_z_mm", "size": [w, h] px,
                                 "tags": [{"kind", "id", "x_mm", "y_mm", "z_mm", "yaw_deg"
                                           (null: unknown), "u", "v"}],
                                 "bricks": [{"kind", "color", "x_mm", ... "v"}]},
                               (``located``: arm frame, only from a camera process with a
                               table calibration; ``armsm.perceive.Observation``),
                               "latency_s": s (the camera's processing time)}
    armsm/<cell>/state        {"machine": "pick" | "track" | ..., "state": str,
                               "summary": {...}, "semaphore": str,
                               "missing": [role, ...], "why": str (why it is not moving;
                               "" while it works), "last_semaphore": {"color", "sender",
                               "seq"} | null}
    armsm/<cell>/events       an Event.as_dict(): {"time" s, "kind", "from", "to",
                               "trigger", "reason", "data"}
    armsm/<cell>/commands     {"cmd": "deliver", "bricks": [{"color", "x_mm", "y_mm",
                               "yaw_deg"}]} | {"cmd": "stop", "reason": str}
    armsm/<cell>/alive/<role>/<sender>   liveliness (zenoh tokens; in-process: presence)
    armsm/<cell>/retained/<sender>/<topic>  each sender's last semaphore and state, answered
                               to a late joiner's ``Bus.recall()`` (zenoh queryables)

Every payload is one JSON object, version 1::

    {"v": 1, "seq": 17, "t": 1765432100.25, "sender": "carrier-4242-9f1c", "body": {...}}

``seq`` counts up from 1 per sender (one counter over all topics); ``t`` is the sender's wall
clock in seconds; ``sender`` is unique per process run (role, pid, random suffix). A malformed
payload or one of another version is logged and dropped; a message whose ``seq`` is not newer
than the last one accepted from that sender on that topic (a duplicate, or late) is dropped, so
nothing acts on it twice. A bus does not deliver its own messages back to itself.

Threading: backends may receive on their own threads (zenoh does); they only put raw payloads
on a queue. ``Bus.poll()`` decodes, validates and returns them on the caller's thread, which is
where the (single-threaded) machines run.
"""

from __future__ import annotations

import json
import logging
import os
import queue
import re
import secrets
import time
from dataclasses import dataclass, field
from typing import Any
from urllib.parse import parse_qs, urlsplit

log = logging.getLogger("armsm.bus")

VERSION = 1
TOPICS = ("semaphore", "detections", "state", "events", "commands")
#: topics whose last message every sender keeps for late joiners (``Bus.recall``)
RETAINED = ("semaphore", "state")
_CELL = re.compile(r"^[A-Za-z0-9_-]+$")


class BusError(ValueError):
    """A bus URI or option is wrong, or a backend cannot be used."""


def check_name(name: str) -> bool:
    """Whether ``name`` may name a cell or a role (letters, digits, ``-``, ``_``)."""
    return isinstance(name, str) and bool(_CELL.match(name))


def check_cell(cell: str) -> str:
    """``cell`` if it is a cell name (letters, digits, ``-``, ``_``), else ``BusError``."""
    if not check_name(cell):
        raise BusError(f"bad cell name {cell!r}: use letters, digits, '-' and '_'")
    return cell


@dataclass(frozen=True)
class Message:
    """A validated message: ``topic`` (one of ``TOPICS``), the envelope fields and ``body``."""

    topic: str
    seq: int
    t: float
    sender: str
    body: dict = field(default_factory=dict)


@dataclass(frozen=True)
class Presence:
    """A peer appeared (``alive``) or disappeared: its ``role`` and ``sender`` id."""

    role: str
    sender: str
    alive: bool


def key(cell: str, topic: str) -> str:
    """The key expression of ``topic`` in ``cell``."""
    return f"armsm/{cell}/{topic}"


def new_sender(role: str) -> str:
    """A sender id unique to this process run: ``<role>-<pid>-<4 hex>``."""
    return f"{role}-{os.getpid()}-{secrets.token_hex(2)}"


def encode(seq: int, sender: str, body: dict, t: float | None = None) -> str:
    """The JSON payload of one message (``t``: wall-clock seconds, default now)."""
    return json.dumps({"v": VERSION, "seq": seq, "t": time.time() if t is None else t,
                       "sender": sender, "body": body}, separators=(",", ":"))


def decode(topic: str, payload: bytes | str) -> Message | None:
    """The message in ``payload``, or None (logged) when it is malformed or of another
    version."""
    try:
        doc = json.loads(payload)
    except (ValueError, UnicodeDecodeError) as exc:
        log.warning("bus: dropped a malformed payload on %s: %s", topic, exc)
        return None
    if not isinstance(doc, dict):
        log.warning("bus: dropped a payload on %s: not a JSON object", topic)
        return None
    if doc.get("v") != VERSION:
        log.warning("bus: dropped a payload on %s: version %r (this armsm reads %d)",
                    topic, doc.get("v"), VERSION)
        return None
    seq, t, sender, body = doc.get("seq"), doc.get("t"), doc.get("sender"), doc.get("body")
    problems = []
    if not isinstance(seq, int) or isinstance(seq, bool) or seq < 0:
        problems.append(f"seq {seq!r}")
    if not isinstance(t, (int, float)) or isinstance(t, bool):
        problems.append(f"t {t!r}")
    if not isinstance(sender, str) or not sender:
        problems.append(f"sender {sender!r}")
    if not isinstance(body, dict):
        problems.append("body not an object")
    if problems:
        log.warning("bus: dropped a payload on %s: bad %s", topic, ", ".join(problems))
        return None
    return Message(topic, seq, float(t), sender, body)


class Bus:
    """The interface every backend has; see the module docstring.

    Backends implement ``_put(topic, payload)``, ``_subscribe(topic)``, ``_announce(role)``,
    ``_withdraw(role)``, ``_watch()`` and ``_close()``, and feed ``self._queue`` with
    ``("msg", topic, payload)`` and ``("presence", role, sender, alive)`` tuples from any
    thread.
    """

    def __init__(self, cell: str, sender: str | None = None, role: str = "node") -> None:
        self.cell, self.role = check_cell(cell), role
        self.sender = sender or new_sender(role)
        self._seq = 0
        self._queue: queue.Queue = queue.Queue()
        self._last: dict[tuple[str, str], int] = {}
        self._topics: set[str] = set()
        self._roles: set[str] = set()
        self._watching = False
        self.closed = False
        self.dropped = 0  #: messages dropped (malformed, other version, duplicate or late)
        self._retained: dict[str, str] = {}  # topic -> the last payload sent (RETAINED)

    # -- sending --------------------------------------------------------------------------------
    def publish(self, topic: str, body: dict) -> int:
        """Send ``body`` on ``topic``; returns its ``seq``."""
        _check_topic(topic)
        self._seq += 1
        payload = encode(self._seq, self.sender, body)
        if topic in RETAINED:
            if not self._retained:
                self._serve()
            self._retained[topic] = payload
        self._put(topic, payload)
        return self._seq

    def recall(self, topics: tuple[str, ...] = RETAINED, timeout: float = 1.0) -> list[Message]:
        """The last message each peer sent on each of ``topics`` (of ``RETAINED``), asked of
        the peers present now (a late joiner learns the current state and semaphore), oldest
        first; ``timeout``: how long to wait for the answers (s). They pass the same checks
        as ``poll``'s (a later duplicate of one is dropped there)."""
        for topic in topics:
            if topic not in RETAINED:
                raise BusError(f"{topic!r} is not retained; retained topics: "
                               f"{', '.join(RETAINED)}")
        out = []
        for topic, payload in self._query(tuple(topics), timeout):
            got = self._accept(("msg", topic, payload))
            if isinstance(got, Message):
                out.append(got)
        return sorted(out, key=lambda m: m.t)

    def subscribe(self, *topics: str) -> None:
        """Receive these topics (``"*"``: all of ``TOPICS``) through ``poll``."""
        for topic in TOPICS if "*" in topics else topics:
            _check_topic(topic)
            if topic not in self._topics:
                self._topics.add(topic)
                self._subscribe(topic)

    def announce(self, role: str | None = None) -> None:
        """Declare this process present in the cell as ``role`` (default: the bus's role)
        until ``withdraw`` or ``close`` (or the process dies, with zenoh)."""
        role = role or self.role
        if role not in self._roles:
            self._roles.add(role)
            self._announce(role)

    def withdraw(self, role: str | None = None) -> None:
        """No longer present as ``role``."""
        role = role or self.role
        if role in self._roles:
            self._roles.discard(role)
            self._withdraw(role)

    def watch_presence(self) -> None:
        """Deliver ``Presence`` items through ``poll``: the peers present now, then changes."""
        if not self._watching:
            self._watching = True
            self._watch()

    # -- receiving ------------------------------------------------------------------------------
    def poll(self, timeout: float = 0.0, max_items: int = 1000) -> list[Message | Presence]:
        """What arrived since the last call, in order, on the caller's thread. Waits up to
        ``timeout`` seconds for the first item when nothing is queued."""
        out: list[Message | Presence] = []
        block = timeout > 0
        while len(out) < max_items:
            try:
                item = self._queue.get(block, timeout) if block else self._queue.get_nowait()
            except queue.Empty:
                break
            block = False
            got = self._accept(item)
            if got is not None:
                out.append(got)
        return out

    def _accept(self, item: tuple) -> Message | Presence | None:
        if item[0] == "presence":
            _, role, sender, alive = item
            return None if sender == self.sender else Presence(role, sender, alive)
        _, topic, payload = item
        msg = decode(topic, payload)
        if msg is None:
            self.dropped += 1
            return None
        if msg.sender == self.sender:
            return None
        last = self._last.get((msg.sender, topic))
        if last is not None and msg.seq <= last:
            self.dropped += 1
            log.info("bus: dropped %s seq %d from %s (last seen %d)", topic, msg.seq,
                     msg.sender, last)
            return None
        self._last[(msg.sender, topic)] = msg.seq
        return msg

    def close(self) -> None:
        """Withdraw, stop receiving, release the backend."""
        if not self.closed:
            self.closed = True
            self._close()

    def __enter__(self) -> Bus:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    # -- backend hooks ---------------------------------------------------------------------------
    def _put(self, topic: str, payload: str) -> None:
        raise NotImplementedError

    def _subscribe(self, topic: str) -> None:
        raise NotImplementedError

    def _announce(self, role: str) -> None:
        raise NotImplementedError

    def _withdraw(self, role: str) -> None:
        raise NotImplementedError

    def _watch(self) -> None:
        raise NotImplementedError

    def _close(self) -> None:
        raise NotImplementedError

    def _serve(self) -> None:
        """Start answering recalls of ``self._retained`` (called before the first one)."""
        raise NotImplementedError

    def _query(self, topics: tuple[str, ...], timeout: float) -> list[tuple[str, str]]:
        """(topic, payload) of the other peers' retained messages on ``topics``."""
        raise NotImplementedError


def _check_topic(topic: str) -> None:
    if topic not in TOPICS:
        raise BusError(f"unknown topic {topic!r}; topics: {', '.join(TOPICS)}")


def parse_uri(uri: str) -> tuple[str, str, dict[str, list[str]]]:
    """``(scheme, cell, options)`` of a bus URI; options map a name to its values
    (comma-separated values split)."""
    parts = urlsplit(uri)
    if parts.scheme not in ("inproc", "zenoh") or not parts.netloc:
        raise BusError(f"bad bus URI {uri!r}: use inproc://CELL or zenoh://CELL?options")
    opts: dict[str, list[str]] = {}
    for name, values in parse_qs(parts.query, keep_blank_values=True).items():
        opts[name] = [v for value in values for v in value.split(",") if v]
    return parts.scheme, parts.netloc, opts


def open_bus(uri: str, *, role: str = "node", sender: str | None = None) -> Bus:
    """The bus of ``uri`` (see the module docstring), as ``role`` (``arm``, ``carrier``,
    ``camera``, ``operator``...)."""
    scheme, cell, opts = parse_uri(uri)
    if scheme == "inproc":
        if opts:
            raise BusError(f"inproc:// takes no options, got {', '.join(opts)}")
        from armsm.bus.inproc import InprocBus

        return InprocBus(cell, sender, role)
    from armsm.bus.zenoh_bus import ZenohBus

    return ZenohBus(cell, sender, role, opts)


__all__ = ["RETAINED", "TOPICS", "VERSION", "Bus", "BusError", "Message", "Presence", "decode",
           "check_cell", "check_name", "encode", "key", "new_sender", "open_bus", "parse_uri"]
