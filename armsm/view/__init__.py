"""A live web view of a machine, a camera or a whole bus cell (``pip install armsm[view]``):
the annotated camera image, the machine's diagram with the current state and the path taken,
the event log, the plan with what was placed and skipped, the arm's pose, who is present and
why the arm waits. Served by aiohttp from a thread of this process, all assets in the package.

Embedding, with the run loop (``armsm.run``)::

    from armsm.view import serve_machine

    view = serve_machine(machine, "127.0.0.1:8080")    # open view.url in a browser
    try:
        result = run(machine, camera, on_step=view.on_step)
    finally:
        view.close()

Parts: ``model`` (what the page shows, shared between threads), ``watch`` (feeding it from a
machine or a bus cell), ``annotate`` (the image overlays), ``server`` (the web server and the
page's protocol), ``preview`` (a camera on its own: tags, and with a table calibration bricks
and arm-frame mm). Nothing is drawn or encoded while no page watches."""

from __future__ import annotations

import secrets
from dataclasses import dataclass
from typing import Any


def parse_listen(text: str | int, default_host: str = "127.0.0.1") -> tuple[str, int]:
    """``[HOST:]PORT`` (``8080``, ``0.0.0.0:8080``, ``[::1]:8080``; port 0: any free one) ->
    (host, port); ValueError naming the problem."""
    s = str(text).strip()
    host, sep, port = s.rpartition(":")
    if not sep:
        host, port = default_host, s
    host = host.strip("[]") or default_host
    try:
        number = int(port)
    except ValueError:
        raise ValueError(f"view address {text!r}: the port must be a number "
                         "([HOST:]PORT, e.g. 8080 or 0.0.0.0:8080)") from None
    if not 0 <= number <= 65535:
        raise ValueError(f"view address {text!r}: port {number} is not in 0..65535")
    return host, number


@dataclass
class View:
    """A running view: ``url`` to open, ``on_step`` for the run loop (a machine's view;
    a cell's is fed by ``watcher.pump``), ``token`` that controls from another machine need
    (None: loopback only), ``close()``."""

    server: Any
    watcher: Any
    token: str | None = None

    @property
    def url(self) -> str:
        return self.server.url

    @property
    def model(self) -> Any:
        return self.server.model

    def on_step(self, machine: Any, item: Any) -> None:
        self.watcher.on_step(machine, item)

    def close(self) -> None:
        self.server.close()


def diagram_of(name: str | None) -> str | None:
    """The SVG diagram of the machine named ``name`` (``MachineBase.NAME``), or None when the
    machine is unknown or Graphviz's dot is not installed."""
    from armsm.graph import GraphvizMissing, render, table_of

    cls = table_of(name)
    if cls is None:
        return None
    try:
        return render(cls, "svg").decode()
    except (GraphvizMissing, RuntimeError, OSError):
        return None


def remote_token(host: str) -> str | None:
    """A fresh control token when ``host`` is not loopback (a page from another machine must
    carry it to use the controls), else None."""
    from armsm.view.server import is_loopback

    return None if is_loopback(host) else secrets.token_urlsafe(16)


def serve_machine(machine: Any, listen: str | int = "127.0.0.1:8080", *, title: str = "",
                  max_fps: float = 10.0, controls: tuple[str, ...] | None = None,
                  frame_budget: float = 0.05) -> View:
    """Serve a view of ``machine`` (this process) on ``listen`` (``[HOST:]PORT``) and return
    it started; feed it with ``view.on_step`` as the run loop's hook. Controls from the page
    are applied on the machine's thread before its next step. ``max_fps``: frames to a page
    per second at most; ``frame_budget``: the share of the machine thread's time that getting
    frames for pages may take (``MachineWatcher.frame_budget``: it matters only where a frame
    costs more than a reference to get, as on a simulator that renders on demand)."""
    from armsm.view.model import ViewModel
    from armsm.view.server import ViewServer
    from armsm.view.watch import MachineWatcher

    host, port = parse_listen(listen)
    model = ViewModel(machine.NAME or "machine", title or f"armsm {machine.NAME}",
                      max_fps=max_fps)
    model.diagram_svg = diagram_of(machine.NAME)
    watcher = MachineWatcher(machine, model, controls=controls, frame_budget=frame_budget)
    token = remote_token(host)
    server = ViewServer(model, host, port, on_control=watcher.request, token=token).start()
    return View(server, watcher, token)


def serve_cell(bus: Any, listen: str | int = "127.0.0.1:8080", *, title: str = "",
               max_fps: float = 10.0) -> View:
    """Serve a view of the bus cell that ``bus`` (an ``armsm.bus.Bus``, opened with the role
    ``operator``) is in, on ``listen``, and return it started; the caller's loop feeds it with
    ``view.watcher.pump(timeout)``. Controls publish on the cell."""
    from armsm.view.model import ViewModel
    from armsm.view.server import ViewServer
    from armsm.view.watch import CellWatcher

    host, port = parse_listen(listen)
    model = ViewModel("cell", title or "armsm cell", max_fps=max_fps)
    watcher = CellWatcher(bus, model)
    token = remote_token(host)
    server = ViewServer(model, host, port, on_control=watcher.request, token=token).start()
    return View(server, watcher, token)
