"""A program's window on a view (``armsm.view.server``): ``ViewClient(url)`` connects to its
WebSocket on a thread of its own, as a page does — it takes every status and every frame,
acknowledging each frame as shown — and keeps what came: the statuses, the events with the
wall time each arrived, and the JPEG frames (``keep_frames``). For scripts that watch a run,
tests and benchmarks. Needs aiohttp."""

from __future__ import annotations

import asyncio
import json
import threading
import time


class ViewClient:
    """Connected once constructed (``timeout_s`` to connect, else ConnectionError);
    ``close()`` disconnects. ``statuses``: every status message (``ViewModel.snapshot``
    form); ``events`` and ``arrived``: every event and the wall time (s since the epoch) it
    arrived; ``frames``: the JPEG bytes of each frame (only the count, ``frame_count``, unless
    ``keep_frames``)."""

    def __init__(self, url: str, *, keep_frames: bool = True, timeout_s: float = 5.0) -> None:
        self.url = url.rstrip("/") + "/ws"
        self.keep_frames = keep_frames
        self.statuses: list[dict] = []
        self.events: list[dict] = []
        self.arrived: list[float] = []
        self.frames: list[bytes] = []
        self.frame_count = 0
        self._connected = threading.Event()
        self._stop = threading.Event()
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name="armsm-view-client", daemon=True)
        self._thread.start()
        if not self._connected.wait(timeout_s):
            self.close()
            raise ConnectionError(f"could not connect to {self.url}: {self._error}")

    @property
    def status(self) -> dict | None:
        """The newest status (``snapshot()["status"]``), None before the first."""
        return self.statuses[-1]["status"] if self.statuses else None

    def _run(self) -> None:
        try:
            asyncio.run(self._main())
        except Exception as exc:  # noqa: BLE001 - reported by the constructor
            self._error = exc

    async def _main(self) -> None:
        import aiohttp

        async with aiohttp.ClientSession() as s, s.ws_connect(self.url) as ws:
            self._connected.set()
            seq = 0
            while not self._stop.is_set():
                try:
                    msg = await ws.receive(timeout=0.1)
                except asyncio.TimeoutError:
                    continue
                if msg.type == aiohttp.WSMsgType.TEXT:
                    doc = json.loads(msg.data)
                    if doc.get("type") == "frame":
                        seq = doc["seq"]
                        continue
                    now = time.time()
                    self.statuses.append(doc)
                    self.events += doc["events"]
                    self.arrived += [now] * len(doc["events"])
                elif msg.type == aiohttp.WSMsgType.BINARY:
                    self.frame_count += 1
                    if self.keep_frames:
                        self.frames.append(msg.data)
                    await ws.send_str(json.dumps({"ack": seq}))  # shown, as a page says
                else:
                    return

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5)
