"""The view's web server: aiohttp (``pip install armsm[view]``) on a thread of its own, serving
the page and its assets from the package (nothing from the network), and pushing the model's
changes to every open page over a WebSocket.

Routes::

    GET  /                 the page (armsm/view/static/index.html)
    GET  /static/NAME      its script and style sheet
    GET  /api/status       the model's snapshot (JSON; ``ViewModel.snapshot``)
    GET  /api/diagram.svg  the machine's diagram (``armsm.graph.render``), 404 without one
    GET  /frame.jpg        the newest annotated frame (JPEG), 404 before the first
    GET  /ws               WebSocket: JSON text messages ``{"type": "status", ...snapshot}``
                           (events only those not yet sent), and frames: ``{"type": "frame",
                           "seq": N}`` then a binary message, the JPEG with its overlay drawn;
                           the page answers ``{"ack": N}`` once it has shown frame N
    POST /api/control      {"action": "green" | "red" | "stop"} (JSON)

Cost: while no page is connected nothing is drawn or encoded and the model's listener returns at
once; with pages, a new event (a transition, a decision) goes out at once, other changes (time,
pose, counts) at most ``status_hz`` times a second, and frames at most the model's ``max_fps``,
drawn and JPEG-encoded on a worker thread once for all pages.

Controls are refused (403) unless the request comes from loopback (127.0.0.0/8, ::1) or carries
the view's ``token`` (header ``X-Armsm-Token``, which the page sends when opened with
``?token=...``); a request with an ``Origin`` that is not this server (another web site in the
same browser) is refused too, and only JSON bodies are taken (so a cross-site form cannot post
one without a CORS preflight, which this server does not grant)."""

from __future__ import annotations

import asyncio
import hmac
import ipaddress
import json
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from armsm.view.model import ViewModel

STATIC = Path(__file__).with_name("static")


def is_loopback(host: str | None) -> bool:
    """True for a loopback address (``127.0.0.0/8``, ``::1``; an IPv4-mapped one too)."""
    if not host:
        return False
    try:
        addr = ipaddress.ip_address(host.split("%", 1)[0])
    except ValueError:
        return host == "localhost"
    mapped = getattr(addr, "ipv4_mapped", None)
    return (mapped or addr).is_loopback


class ViewServer:
    """Serves ``model`` on ``host``:``port`` (port 0: any free one; ``port`` then tells which)
    once ``start()``-ed; ``on_control(action)`` carries out a page's control (None: the page
    has none). ``token``: what a control from another machine must carry (None: loopback
    only). ``status_hz``: status messages per second at most; ``jpeg_quality``: 0-100."""

    def __init__(self, model: ViewModel, host: str = "127.0.0.1", port: int = 8080, *,
                 on_control: Callable[[str], None] | None = None, token: str | None = None,
                 status_hz: float = 20.0, jpeg_quality: int = 75) -> None:
        self.model, self.host, self.port = model, host, int(port)
        self.on_control, self.token = on_control, token
        self.status_period_s = 1.0 / status_hz
        self.jpeg_quality = int(jpeg_quality)
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._clients: set[asyncio.Event] = set()
        self._sockets: set[Any] = set()
        self._sent: dict[int, int] = {}  # id of a page's socket -> the model version sent
        self._jpeg: tuple[int, bytes] | None = None
        self._jpeg_lock: asyncio.Lock | None = None
        self._error: BaseException | None = None
        self.frames_encoded = 0  #: frames drawn and encoded so far (for tests and benchmarks)
        self._woken_for = -1  # model.events_total when the pages were last woken for events
        self._poller: asyncio.Task | None = None
        self._watched: asyncio.Event | None = None
        model.listen(self._changed)

    # -- life ------------------------------------------------------------------------------------
    @property
    def url(self) -> str:
        host = self.host if ":" not in self.host else f"[{self.host}]"
        if host in ("0.0.0.0", "[::]"):
            host = "127.0.0.1"
        return f"http://{host}:{self.port}/"

    def start(self, timeout_s: float = 10.0) -> ViewServer:
        """Start serving; returns when the port is bound (OSError when it cannot be)."""
        ready = threading.Event()
        self._thread = threading.Thread(target=self._serve, args=(ready,), name="armsm-view",
                                        daemon=True)
        self._thread.start()
        if not ready.wait(timeout_s):
            raise OSError(f"the view did not start within {timeout_s:g} s")
        if self._error is not None:
            raise self._error
        return self

    def close(self, timeout_s: float = 5.0, linger_s: float = 1.0) -> None:
        """Stop serving (closes every page's socket), after the open pages were sent the
        model's last version (waiting up to ``linger_s``: the end of a run reaches them)."""
        import time

        end = time.monotonic() + linger_s
        while self._sent and time.monotonic() < end and (
                min(self._sent.values()) < self.model.version):
            time.sleep(0.01)
        loop, self._loop = self._loop, None
        if loop is not None and loop.is_running():
            loop.call_soon_threadsafe(loop.stop)
        if self._thread is not None:
            self._thread.join(timeout_s)
            self._thread = None

    def __enter__(self) -> ViewServer:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _serve(self, ready: threading.Event) -> None:
        from aiohttp import web

        loop = asyncio.new_event_loop()
        asyncio.set_event_loop(loop)
        runner = web.AppRunner(self._app(), access_log=None, handle_signals=False)
        try:
            loop.run_until_complete(runner.setup())
            site = web.TCPSite(runner, self.host, self.port)
            loop.run_until_complete(site.start())
            if runner.addresses:
                self.port = int(runner.addresses[0][1])
        except BaseException as exc:  # noqa: BLE001 - handed to start()
            self._error = exc if isinstance(exc, OSError) else OSError(str(exc))
            loop.run_until_complete(runner.cleanup())
            loop.close()
            ready.set()
            return
        self._jpeg_lock = asyncio.Lock()
        self._watched = asyncio.Event()  # set while a page is open (``_poll``)
        self._loop = loop
        self._poller = loop.create_task(self._poll())  # cancelled with the loop's tasks
        ready.set()
        try:
            loop.run_forever()
        finally:
            for ws in list(self._sockets):
                loop.run_until_complete(ws.close())
            pending = asyncio.all_tasks(loop)
            for task in pending:
                task.cancel()
            loop.run_until_complete(asyncio.gather(*pending, return_exceptions=True))
            loop.run_until_complete(runner.cleanup())
            loop.close()

    def _app(self) -> Any:
        from aiohttp import web

        app = web.Application()
        app.router.add_get("/", self._index)
        app.router.add_static("/static/", STATIC, show_index=False)
        app.router.add_get("/api/status", self._status)
        app.router.add_get("/api/diagram.svg", self._diagram)
        app.router.add_get("/frame.jpg", self._frame)
        app.router.add_get("/ws", self._ws)
        app.router.add_post("/api/control", self._control)
        return app

    # -- changes ---------------------------------------------------------------------------------
    def _changed(self) -> None:
        """The model's listener (the machine's thread): a new event (a transition, a
        decision) wakes the pages at once; any other change (times, pose, a frame) is left to
        ``_poll``, so a quiet frame costs the machine's thread no wake-up of the server's
        loop (a system call, and the loop's thread taking the interpreter lock meanwhile)."""
        loop = self._loop
        if not self._clients or loop is None:
            return
        events = self.model.events_total
        if events == self._woken_for:
            return
        self._woken_for = events
        try:
            loop.call_soon_threadsafe(self._wake)
        except RuntimeError:  # the loop closed meanwhile
            pass

    def _wake(self) -> None:
        for ev in self._clients:
            ev.set()

    async def _poll(self) -> None:
        """While a page watches: every status period, or sooner when the next frame falls due
        (``ViewModel.period_s`` after the last), tick the model (``ViewModel.due``: the
        machine's watcher looks at the status, pose and frame on its next step), and wake the
        pages when the model changed (version or frame) since the last look. With no page open
        it sleeps until one comes."""
        seen = (-1, -1)
        model = self.model
        while True:
            if not self._clients:
                await self._watched.wait()
            wait = self.status_period_s
            frame_due = model.frame_wall + model.period_s - time.monotonic()
            if 0.0 < frame_due < wait:  # (an overdue frame: taken at the next tick)
                wait = frame_due
            await asyncio.sleep(wait)
            model.due = True
            now = (model.version, model.frame_seq)
            if now != seen:
                seen = now
                self._wake()

    # -- handlers --------------------------------------------------------------------------------
    async def _index(self, request: Any) -> Any:
        from aiohttp import web

        return web.FileResponse(STATIC / "index.html",
                                headers={"Cache-Control": "no-cache"})

    async def _status(self, request: Any) -> Any:
        from aiohttp import web

        return web.json_response(self.model.snapshot(), dumps=_dumps)

    async def _diagram(self, request: Any) -> Any:
        from aiohttp import web

        svg = self.model.diagram_svg
        if not svg:
            raise web.HTTPNotFound(text="no diagram: no machine yet, or Graphviz's dot missing")
        return web.Response(text=svg, content_type="image/svg+xml")

    async def _frame(self, request: Any) -> Any:
        from aiohttp import web

        jpeg = await self._encoded()
        if jpeg is None:
            raise web.HTTPNotFound(text="no frame yet")
        return web.Response(body=jpeg[1], content_type="image/jpeg",
                            headers={"Cache-Control": "no-store"})

    async def _encoded(self) -> tuple[int, bytes] | None:
        """The newest frame drawn and JPEG-encoded, once per frame for all pages."""
        taken = self.model.take_frame()
        if taken is None:
            return None
        async with self._jpeg_lock:
            if self._jpeg is not None and self._jpeg[0] >= taken[0]:
                return self._jpeg
            seq, image, draw = taken
            data = await asyncio.get_running_loop().run_in_executor(
                None, _encode, image, draw, self.jpeg_quality)
            self.frames_encoded += 1
            self._jpeg = (seq, data)
            return self._jpeg

    async def _ws(self, request: Any) -> Any:
        from aiohttp import WSMsgType, web

        ws = web.WebSocketResponse(heartbeat=20.0)
        await ws.prepare(request)
        changed = asyncio.Event()
        page = _Page()
        self._clients.add(changed)
        self._watched.set()
        self._sockets.add(ws)
        self.model.viewers += 1
        sender = asyncio.create_task(self._push(ws, changed, page))
        try:
            async for msg in ws:  # the page acknowledges each frame shown: {"ack": seq}
                if msg.type == WSMsgType.ERROR:
                    break
                if msg.type == WSMsgType.TEXT:
                    try:
                        page.acked = max(page.acked, int(json.loads(msg.data)["ack"]))
                    except (ValueError, KeyError, TypeError):
                        continue
                    changed.set()
        finally:
            sender.cancel()
            self._clients.discard(changed)
            if not self._clients:
                self._watched.clear()
            self._sockets.discard(ws)
            self._sent.pop(id(ws), None)
            self.model.viewers -= 1
        return ws

    async def _push(self, ws: Any, changed: asyncio.Event, page: _Page) -> None:
        """Send the page what changed: the status (at most ``status_hz``) and the newest frame
        once the page has shown the one before (its ``ack``; after ``ACK_WAIT_S`` without one,
        anyway), so a slow page gets fewer frames instead of a backlog of old ones."""
        events_sent = 0
        frame_sent = 0
        frame_wall = 0.0
        version_sent = -1
        loop = asyncio.get_running_loop()
        try:
            while not ws.closed:
                snap = self.model.snapshot(events_since=events_sent)
                if snap["version"] != version_sent:
                    version_sent = snap["version"]
                    events_sent = snap["events_total"]
                    await ws.send_str(_dumps({"type": "status", **snap}))
                    self._sent[id(ws)] = version_sent
                ready = page.acked >= frame_sent or loop.time() - frame_wall > ACK_WAIT_S
                if snap["frame_seq"] > frame_sent and ready:
                    jpeg = await self._encoded()
                    if jpeg is not None and jpeg[0] > frame_sent:
                        frame_sent, frame_wall = jpeg[0], loop.time()
                        await ws.send_str(_dumps({"type": "frame", "seq": frame_sent}))
                        await ws.send_bytes(jpeg[1])
                sent_at = loop.time()
                try:
                    await asyncio.wait_for(changed.wait(), ACK_WAIT_S)
                except asyncio.TimeoutError:
                    pass
                changed.clear()
                # other changes wait out the status period; a new event (a transition, a
                # decision) ends the wait at once
                deadline = sent_at + self.status_period_s
                while self.model.events_total == events_sent:
                    remaining = deadline - loop.time()
                    if remaining <= 0:
                        break
                    try:
                        await asyncio.wait_for(changed.wait(), remaining)
                    except asyncio.TimeoutError:
                        break
                    changed.clear()
        except (ConnectionError, RuntimeError):  # the page went away mid-send
            return

    async def _control(self, request: Any) -> Any:
        from aiohttp import web

        if self.on_control is None:
            raise web.HTTPNotFound(text="this view has no controls")
        given = request.headers.get("X-Armsm-Token", "")
        trusted = is_loopback(request.remote) or (
            self.token is not None and hmac.compare_digest(given.encode(), self.token.encode()))
        if not trusted:
            raise web.HTTPForbidden(text="controls only from this machine, or with the view's "
                                         "token")
        origin = request.headers.get("Origin")
        if origin is not None and origin not in (f"http://{request.host}",
                                                 f"https://{request.host}"):
            raise web.HTTPForbidden(text=f"controls only from this view's page, not {origin}")
        if request.content_type != "application/json":
            raise web.HTTPUnsupportedMediaType(text="send JSON: {\"action\": ...}")
        try:
            body = await request.json()
            action = body["action"]
            self.on_control(action)
        except (ValueError, KeyError, TypeError) as exc:
            raise web.HTTPBadRequest(text=f"bad control: {exc}") from None
        return web.json_response({"ok": True, "action": action})


#: seconds a page may take to show a frame before it is sent the next one anyway
ACK_WAIT_S = 2.0


class _Page:
    """What the server knows of one open page: the last frame it said it showed."""

    acked = 0


def _dumps(doc: Any) -> str:
    """Strict JSON (a browser's parser takes no NaN): non-finite numbers become null
    (``armsm.core.jsonable``, only when there are any)."""
    try:
        return json.dumps(doc, allow_nan=False, default=str)
    except ValueError:
        from armsm.core import jsonable

        return json.dumps(jsonable(doc), allow_nan=False, default=str)


def _encode(image: Any, draw: Callable[[Any], Any] | None, quality: int) -> bytes:
    import cv2

    img = draw(image) if draw is not None else image
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise ValueError("the frame could not be encoded as JPEG")
    return buf.tobytes()
