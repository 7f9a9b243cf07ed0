"""``--view [HOST:]PORT`` on ``armsm pick``, ``track`` and ``camera``: a live web view of the
run (``armsm.view``), started once the machine exists and closed with the command."""

from __future__ import annotations

from typing import Any

import click


def _check(ctx: click.Context, param: click.Parameter, value: str | None) -> str | None:
    if value is None:
        return None
    from armsm.view import parse_listen

    try:
        parse_listen(value)
    except ValueError as exc:
        raise click.BadParameter(str(exc)) from None
    return value


def view_option(f: Any) -> Any:
    """The ``--view`` option (parsed and checked before anything is opened)."""
    return click.option(
        "--view", "view_at", default=None, metavar="[HOST:]PORT", callback=_check,
        help="Serve a live web view of the run at this address (8080: this machine only; "
             "0.0.0.0:8080: others too, whose controls need the token printed). On the "
             "simulator the run is then paced to the wall clock (--speed).")(f)


def start_view(machine: Any, view_at: str | None, simulated: bool = False,
               title: str = "") -> Any:
    """The started ``armsm.view.View`` of ``machine`` at ``view_at`` (None: no view); its
    address (and a remote control token) on stderr. ``simulated``: a simulator paced to the
    wall clock, whose frames are rendered on demand: the view may spend up to a quarter of the
    loop's time on them (the pacing has far more slack than that), else 5 %."""
    if view_at is None:
        return None
    return serving(lambda view: view.serve_machine(
        machine, view_at, title=title, frame_budget=0.25 if simulated else 0.05), view_at)


def serving(start: Any, view_at: str, what: str = "--view") -> Any:
    """``start(armsm.view)`` -> a started view, announced; a missing aiohttp or a port that
    cannot be served is one line (``click.ClickException``)."""
    try:
        import aiohttp  # noqa: F401 - only to say what is missing

        import armsm.view
    except ImportError:
        raise click.ClickException(f"{what} needs aiohttp: pip install 'armsm[view]'") from None
    try:
        view = start(armsm.view)
    except OSError as exc:
        raise click.ClickException(f"cannot serve the view at {view_at}: {exc}") from None
    announce(view)
    return view


def announce(view: Any) -> None:
    """``view: URL`` on stderr (with ``?token=...`` when the view takes remote controls)."""
    click.echo(f"view: {view.url}" + (f"?token={view.token}" if view.token else ""), err=True)
