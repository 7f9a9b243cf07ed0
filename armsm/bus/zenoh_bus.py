"""The eclipse-zenoh bus backend (``zenoh://CELL?...``; options in ``armsm.bus``).

zenoh runs the subscriber callbacks on its own threads: they only put the raw payload on the
bus queue; decoding and everything else happens in ``Bus.poll`` on the caller's thread.
Presence is zenoh liveliness: a token ``armsm/<cell>/alive/<role>/<sender>`` per announced role,
which the other peers see vanish when the process closes the bus or dies (the kernel closes its
sockets).

Quality of service per topic (``TOPIC_QOS``): zenoh's publishers drop messages by default when
the outgoing queue is full. Detections are a stream where only the newest frame matters, so
they keep that (``DROP``, priority ``DATA``); the semaphore, commands, events and state must
not be lost, so they wait for room instead (``BLOCK``) and travel at ``INTERACTIVE_HIGH``, on
another pipeline than a flood of detections.
"""

from __future__ import annotations

import json
from typing import Any

from armsm.bus import Bus, BusError, key

#: the hub every process of a cell on one machine tries to listen on and connects to
DEFAULT_HUB = "tcp/127.0.0.1:7447"
#: topic -> (congestion control, priority) names of zenoh's enums; see the module docstring
TOPIC_QOS = {"detections": ("DROP", "DATA")}
CONTROL_QOS = ("BLOCK", "INTERACTIVE_HIGH")
#: how long a client (``mode=client``) waits for its router before it gives up, ms
CLIENT_TIMEOUT_MS = 10000
_OPTIONS = {"listen", "connect", "mode", "multicast", "hub", "tls"}
#: retry a listen or connect that failed (port taken, nobody there yet) every 0.1-0.5 s, forever
_RETRY = '{"period_init_ms": 100, "period_max_ms": 500, "period_increase_factor": 1.5}'


def _zenoh() -> Any:
    try:
        import zenoh
    except ImportError:
        raise BusError("the zenoh bus needs eclipse-zenoh: pip install 'armsm[zenoh]' "
                       "(or eclipse-zenoh>=1.0)") from None
    return zenoh


def _loopback(endpoint: str) -> bool:
    host = endpoint.partition("/")[2].rpartition(":")[0].strip("[]")
    return host in ("localhost", "::1") or host.startswith("127.")


def topology(opts: dict[str, list[str]]) -> tuple[str, list[str], list[str]]:
    """(mode, listen endpoints, connect endpoints) of a bus URI's options (see the module
    docstring): by default the hub arrangement on one machine; with ``connect`` and no
    ``listen``, a listener of our own on an ephemeral port (on every interface when a connect
    endpoint is another machine, else on loopback) so the peers we learn of can reach us."""
    unknown = set(opts) - _OPTIONS
    if unknown:
        raise BusError(f"unknown zenoh bus option(s) {', '.join(sorted(unknown))}; "
                       f"known: {', '.join(sorted(_OPTIONS))}")
    mode = (opts.get("mode") or ["peer"])[-1]
    if mode not in ("peer", "client"):
        raise BusError(f"zenoh bus mode must be peer or client, not {mode!r}")
    hub = opts.get("hub")
    if hub is not None and ("listen" in opts or "connect" in opts):
        raise BusError("give hub= or listen=/connect=, not both")
    for ep in [*(hub or []), *opts.get("listen", []), *opts.get("connect", [])]:
        if "/" not in ep or ":" not in ep.partition("/")[2]:
            raise BusError(f"bad zenoh endpoint {ep!r} (expected e.g. tcp/127.0.0.1:7447)")
    if "listen" in opts:
        listen, connect = list(opts["listen"]), list(opts.get("connect", []))
    elif "connect" in opts:
        connect = list(opts["connect"])
        everywhere = not all(_loopback(ep) for ep in connect)
        listen = ["tcp/0.0.0.0:0" if everywhere else "tcp/127.0.0.1:0"]
    else:
        h = (hub or [DEFAULT_HUB])[-1]
        listen, connect = [h, "tcp/127.0.0.1:0"], [h]
    if mode == "client":
        listen = []
    if "tls" in opts:  # the same arrangement over mutual TLS (armsm.bus.security)
        from armsm.bus.security import tls_endpoints

        listen, connect = tls_endpoints(listen), tls_endpoints(connect)
    return mode, listen, connect


def zenoh_config(opts: dict[str, list[str]], role: str = "node", cell: str | None = None
                 ) -> Any:
    """A ``zenoh.Config`` from bus URI options (see ``armsm.bus`` and ``topology``); with
    ``tls=DIR``, ``role``'s credentials in DIR (checked first: ``BusError`` naming the file)
    and the cell's access control (``armsm.bus.security``)."""
    mode, listen, connect = topology(opts)
    zenoh = _zenoh()
    conf = zenoh.Config()
    if "tls" in opts:
        from armsm.bus.security import access_control, check_credentials, tls_config

        if cell is None:
            raise BusError("tls= needs the cell's name (for its access control)")
        creds = check_credentials((opts["tls"] or [""])[-1], role, cell)
        conf.insert_json5("transport/link/tls", json.dumps(tls_config(creds)))
        conf.insert_json5("access_control", json.dumps(access_control(cell)))
    conf.insert_json5("mode", json.dumps(mode))
    conf.insert_json5("listen/endpoints", json.dumps(listen))
    conf.insert_json5("listen/exit_on_failure", "false")  # the hub's port taken: retry it
    conf.insert_json5("listen/timeout_ms", "0")  # no blocking wait (-1 hangs close())
    conf.insert_json5("listen/retry", _RETRY)
    conf.insert_json5("connect/endpoints", json.dumps(connect))
    conf.insert_json5("connect/exit_on_failure", "false")
    # a peer opens at once and keeps trying; a client is nothing without its router
    conf.insert_json5("connect/timeout_ms", str(CLIENT_TIMEOUT_MS) if mode == "client" else "-1")
    conf.insert_json5("connect/retry", _RETRY)
    multicast = (opts.get("multicast") or ["0"])[-1] in ("1", "true", "yes")
    conf.insert_json5("scouting/multicast/enabled", json.dumps(multicast))
    conf.insert_json5("scouting/gossip/enabled", "true")
    conf.insert_json5("scouting/gossip/autoconnect", '{"peer": ["router", "peer"]}')
    return conf


def open_router(listen: list[str], tls: str | None = None, cell: str | None = None) -> Any:
    """A zenoh router session listening on ``listen`` (close it to stop); ``BusError`` when
    it cannot start (a port taken, a bad endpoint, bad credentials). See ``router_config``."""
    config = router_config(listen, tls, cell)
    zenoh = _zenoh()
    try:
        return zenoh.open(config)
    except zenoh.ZError as exc:
        raise BusError(f"cannot start the zenoh router on {', '.join(listen)}: {exc}") from None


def router_config(listen: list[str], tls: str | None = None, cell: str | None = None) -> Any:
    """A ``zenoh.Config`` of a zenoh router listening on ``listen`` (``armsm bus router``):
    it forwards discovery (gossip) and, between peers that cannot reach each other (or
    clients, ``mode=client``), data. With ``tls=DIR``, for the cell ``cell`` only: the
    router's credentials in DIR (``ca.pem``, ``router.pem``, ``router.key``; checked first,
    ``BusError`` naming the file), mutual TLS on ``tls/`` endpoints, and the cell's access
    control on everything it receives (``armsm.bus.security``), so it passes on only what
    each sender's certificate may send."""
    zenoh = _zenoh()
    conf = zenoh.Config()
    if tls is not None:
        from armsm.bus.security import (
            ROUTER,
            access_control,
            check_credentials,
            tls_config,
            tls_endpoints,
        )

        if not cell:
            raise BusError("a router with credentials needs the cell's name (--cell)")
        listen = tls_endpoints(listen)
        creds = check_credentials(tls, ROUTER, cell)
        conf.insert_json5("transport/link/tls", json.dumps(tls_config(creds)))
        conf.insert_json5("access_control", json.dumps(access_control(cell)))
    conf.insert_json5("mode", '"router"')
    conf.insert_json5("listen/endpoints", json.dumps(listen))
    conf.insert_json5("scouting/multicast/enabled", "false")
    return conf


class ZenohBus(Bus):
    """One zenoh session per bus (see the module docstring)."""

    def __init__(self, cell: str, sender: str | None = None, role: str = "node",
                 opts: dict[str, list[str]] | None = None) -> None:
        super().__init__(cell, sender, role)
        zenoh = _zenoh()
        self._kind = zenoh.SampleKind
        config = zenoh_config(opts or {}, role, cell)
        try:
            self.session = zenoh.open(config)
        except zenoh.ZError as exc:
            mode, _, connect = topology(opts or {})
            if mode == "client" and "Unable to connect" in str(exc):
                raise BusError(f"cannot open the zenoh session: no zenoh router answered at "
                               f"{', '.join(connect)} within {CLIENT_TIMEOUT_MS / 1000:g} s "
                               "(mode=client needs one)") from None
            raise BusError(f"cannot open the zenoh session: {exc}") from None
        self._pubs: dict[str, Any] = {}
        self._subs: list[Any] = []
        self._tokens: dict[str, Any] = {}

    def _put(self, topic: str, payload: str) -> None:
        pub = self._pubs.get(topic)
        if pub is None:
            zenoh = _zenoh()
            congestion, priority = TOPIC_QOS.get(topic, CONTROL_QOS)
            pub = self._pubs[topic] = self.session.declare_publisher(
                key(self.cell, topic), congestion_control=getattr(zenoh.CongestionControl,
                                                                  congestion),
                priority=getattr(zenoh.Priority, priority))
        pub.put(payload)

    def _subscribe(self, topic: str) -> None:
        q = self._queue

        def on_sample(sample: Any) -> None:  # zenoh's thread: queue only
            q.put(("msg", topic, sample.payload.to_bytes()))

        self._subs.append(self.session.declare_subscriber(key(self.cell, topic), on_sample))

    def _alive_key(self, role: str) -> str:
        return f"{key(self.cell, 'alive')}/{role}/{self.sender}"

    def _announce(self, role: str) -> None:
        self._tokens[role] = self.session.liveliness().declare_token(self._alive_key(role))

    def _withdraw(self, role: str) -> None:
        token = self._tokens.pop(role, None)
        if token is not None:
            token.undeclare()

    def _watch(self) -> None:
        q, put_kind = self._queue, self._kind.PUT

        def on_token(sample: Any) -> None:  # zenoh's thread: queue only
            parts = str(sample.key_expr).split("/")
            if len(parts) == 5:
                q.put(("presence", parts[3], parts[4], sample.kind == put_kind))

        self._subs.append(self.session.liveliness().declare_subscriber(
            f"{key(self.cell, 'alive')}/**", on_token, history=True))

    def _retained_key(self) -> str:
        return f"{key(self.cell, 'retained')}/{self.sender}"

    def _serve(self) -> None:
        retained, mine = self._retained, self._retained_key()

        def on_query(query: Any) -> None:  # zenoh's thread: reads a dict, answers
            for topic, payload in list(retained.items()):
                query.reply(f"{mine}/{topic}", payload)

        self._subs.append(self.session.declare_queryable(f"{mine}/*", on_query))

    def _query(self, topics: tuple[str, ...], timeout: float) -> list[tuple[str, str]]:
        out = []
        for reply in self.session.get(f"{key(self.cell, 'retained')}/**", timeout=timeout):
            ok = getattr(reply, "ok", None)
            if ok is None:
                continue
            topic = str(ok.key_expr).rsplit("/", 1)[-1]
            if topic in topics and not str(ok.key_expr).startswith(self._retained_key() + "/"):
                out.append((topic, ok.payload.to_bytes()))
        return out

    def _close(self) -> None:
        for role in list(self._tokens):
            self._withdraw(role)
        for sub in self._subs:
            try:
                sub.undeclare()
            except Exception:  # noqa: BLE001 - closing anyway
                pass
        self.session.close()
