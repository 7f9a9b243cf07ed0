"""``armsm camera``: a camera process on the bus. Each frame's tag detections and tracks go to
``armsm/<cell>/detections``; with ``--table`` the frame's tags and bricks located in the arm
frame go with them (``located``), which is what ``armsm pick --perception bus`` plans from."""

from __future__ import annotations

import click

from cli.bus import DEFAULT_BUS
from cli.options import Finite, check_outputs, to_json, uri_paths
from cli.recording import open_recorder, read_text, record_options
from cli.status import chain
from cli.viewopt import start_view, view_option


@click.command()
@click.option("--bus", "uri", default=DEFAULT_BUS, show_default=True, metavar="URI",
              help="Bus URI (inproc://CELL or zenoh://CELL?listen=...&connect=...).")
@click.option("--camera", "camera_uri", required=True, metavar="URI",
              help="Camera URI (opencv://0, recorded://DIR?speed=recorded&loop=1, sim://...).")
@click.option("--table", "table_path", default=None, metavar="FILE",
              help="Table calibration (armsm calibrate table): also publish the tags and bricks "
                   "located in the arm frame.")
@click.option("--config", "config_path", default=None, metavar="FILE",
              help="Pick-and-place configuration YAML (detector, brick colours and height).")
@click.option("--fps", type=Finite(min=0.1, max=1000), default=30.0, show_default=True,
              help="Publish at most this many frames per second (wall clock).")
@click.option("--count", type=click.IntRange(min=0), default=0, metavar="N",
              help="Stop after N frames (0: when the camera ends).")
@click.option("--max-time", type=Finite(min=0), default=0.0, metavar="S",
              help="Stop after S wall seconds (0: never).")
@record_options
@view_option
def camera(uri: str, camera_uri: str, table_path: str | None, config_path: str | None,
           fps: float, count: int, max_time: float, record_path: str | None,
           record_images: str, record_fps: float, view_at: str | None) -> None:
    """Publish what the camera sees on the bus, announced as role "camera"."""
    import hal
    from armsm.bus import open_bus
    from armsm.bus.camera import CameraNode
    from armsm.config import load_pick_config
    from armsm.pick import PickMachineConfig
    from armsm.run import run
    from calib.table import load_table
    from cli.main import exit_for

    check_outputs({"--record": record_path},
                  [table_path, config_path, *uri_paths(camera_uri)])
    config = load_pick_config(config_path) if config_path else PickMachineConfig()
    table = load_table(table_path) if table_path else None
    cam = hal.open_camera(camera_uri)
    recorder = result = view = None
    try:
        with open_bus(uri, role="camera") as b:
            node = CameraNode(b, config, table)
            recorder = open_recorder(
                record_path, node, kind="camera", images=record_images, fps=record_fps,
                table=table, metadata={"camera_uri": camera_uri, "bus": uri,
                                       "config": read_text(config_path)})
            view = start_view(node, view_at)
            click.echo(f"camera: publishing {camera_uri} on {uri}", err=True)
            result = run(node, cam, until=(lambda n: n.frames >= count) if count else None,
                         max_time=max_time or None, rate=fps, stop_when_no_frame=True,
                         on_step=chain(recorder and recorder.on_step, view and view.on_step))
    finally:
        if view is not None:
            view.close()
        if recorder is not None:
            recorder.close(result)
        cam.close()
    click.echo(to_json(result.as_dict()))
    code = exit_for(result, "camera")
    if code:
        raise click.exceptions.Exit(code)
