"""``armsm view``: a live web page of a whole bus cell (``--bus``), or the preview of one camera
for aiming it (``--camera``: tags with their ids; with ``--table``, bricks and arm-frame mm).
Runs until Ctrl-C (or ``--max-time``). ``--view`` on ``pick``, ``track`` and ``camera`` shows
that process's own run the same way."""

from __future__ import annotations

import click

from cli.options import Finite, lower_priority, priority_option
from cli.viewopt import serving, start_view


@click.command()
@click.option("--bus", "bus_uri", default=None, metavar="URI",
              help="Watch this cell (zenoh://CELL...): the arm's state, events, who is present, "
                   "why it waits; the page's controls send the semaphore as an operator.")
@click.option("--camera", "camera_uri", default=None, metavar="URI",
              help="Preview this camera instead (no arm): tags found, and with --table bricks "
                   "and their arm-frame mm.")
@click.option("--table", "table_path", default=None, metavar="FILE",
              help="With --camera: a table calibration, to locate tags and bricks (mm).")
@click.option("--config", "config_path", default=None, metavar="FILE",
              help="With --camera: pick configuration YAML (detector, brick colours).")
@click.option("--intrinsics", "intrinsics_path", default=None, metavar="FILE",
              help="With --camera: its camera file (armsm calibrate camera), to show each "
                   "tag's distance from the camera (needs --tag-size).")
@click.option("--tag-size", type=Finite(min=1, max=5000), default=None, metavar="MM",
              help="With --intrinsics: the tags' black-square edge, mm.")
@click.option("--listen", default="127.0.0.1:8080", show_default=True, metavar="[HOST:]PORT",
              help="Where the page is served (0.0.0.0:PORT: other machines too; their "
                   "controls need the token printed).")
@click.option("--fps", type=Finite(min=0.1, max=240), default=30.0,
              show_default=True, help="With --camera: frames read per second at most.")
@click.option("--max-time", type=Finite(min=0, max=1e7), default=0.0, metavar="S",
              help="End after this many seconds (0: run until Ctrl-C).")
@priority_option("low")
def view(bus_uri: str | None, camera_uri: str | None, table_path: str | None,
         config_path: str | None, intrinsics_path: str | None, tag_size: float | None,
         listen: str, fps: float, max_time: float, priority: str) -> None:
    """Serve a live page of a bus cell (--bus) or a camera preview (--camera)."""
    if (bus_uri is None) == (camera_uri is None):
        raise click.UsageError("give --bus URI (a cell) or --camera URI (a preview), one of them")
    if camera_uri is None and (table_path or config_path or intrinsics_path):
        raise click.UsageError("--table, --config and --intrinsics go with --camera")
    if (intrinsics_path is None) != (tag_size is None):
        raise click.UsageError("give --intrinsics and --tag-size together")
    from armsm.view import parse_listen

    try:
        parse_listen(listen)
    except ValueError as exc:
        raise click.BadParameter(str(exc), param_hint="--listen") from None
    lower_priority(priority)
    if bus_uri is not None:
        _cell(bus_uri, listen, max_time)
    else:
        _preview(camera_uri, table_path, config_path, intrinsics_path, tag_size, listen, fps,
                 max_time)


def _cell(bus_uri: str, listen: str, max_time: float) -> None:
    import time

    from armsm.bus import open_bus

    with open_bus(bus_uri, role="operator") as b:
        view = serving(lambda v: v.serve_cell(b, listen, title=f"armsm cell {bus_uri}"),
                       listen, "armsm view")
        end = time.monotonic() + max_time if max_time else None
        try:
            while end is None or time.monotonic() < end:
                view.watcher.pump(timeout=0.05)
        except KeyboardInterrupt:
            pass
        finally:
            view.close()


def _preview(camera_uri: str, table_path: str | None, config_path: str | None,
             intrinsics_path: str | None, tag_size: float | None, listen: str, fps: float,
             max_time: float) -> None:
    import hal
    from armsm.config import load_pick_config
    from armsm.pick import PickMachineConfig
    from armsm.run import is_virtual, run
    from armsm.view.preview import Preview
    from calib.table import load_table
    from cli.main import exit_for

    config = load_pick_config(config_path) if config_path else PickMachineConfig()
    table = load_table(table_path) if table_path else None
    if intrinsics_path is not None:
        from dataclasses import replace

        from hal.camerainfo import load_camera

        params = load_camera(intrinsics_path).params
        config = replace(config, vision=replace(config.vision, camera=params,
                                                tag_size_mm=tag_size))
    cam = hal.open_camera(camera_uri)
    try:
        machine = Preview(config, table, clock=getattr(cam, "clock", None))
        view = start_view(machine, listen, title=f"armsm preview {camera_uri}")
        try:
            paced = 1.0 if is_virtual(machine.clock) else None  # a simulator: real time
            result = run(machine, cam, until="stopped", max_time=max_time or None, rate=fps,
                         fps=fps, speed=paced, stop_when_no_frame=True,
                         on_step=view.on_step)
        finally:
            view.close()
    finally:
        cam.close()
    code = exit_for(result, "view") if result.reason not in ("max-time", "no-frame") else 0
    if code:
        raise click.exceptions.Exit(code)

