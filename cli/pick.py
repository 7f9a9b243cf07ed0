"""``armsm pick``: run the pick-and-place machine on an arm and a camera — by default on the
closed-loop simulator with the bundled table scene (no hardware). With ``--bus`` the semaphore
comes from the bus and the state and events go to it (``armsm.bus.link``); on the simulator the
bus can also deliver bricks (``armsm carrier``). With ``--perception bus`` the machine plans
from the located observations of a camera process (``armsm camera --table ...``) instead of a
camera of its own, and pauses while no camera is present.

Time: on the simulator, and on a ``fake://`` arm (virtual clock), the clock moves one frame
period (``1/--fps``) per loop; with ``--bus`` it is paced to the wall clock (``--speed``
simulated seconds per wall second)."""

from __future__ import annotations

import click

from cli.options import POSITIVE, Finite, LazyOutput, check_outputs, to_json, uri_paths
from cli.recording import open_recorder, read_text, record_options
from cli.status import RunReporter
from cli.viewopt import start_view, view_option


def _annotate(frame, machine):
    from vision.bricks import detect_bricks, tag_exclusions
    from vision.detect import DetectorConfig, TagDetector
    from vision.overlay import draw_bricks, draw_tags, draw_text

    dets = TagDetector(DetectorConfig(quad_decimate=1.0)).detect(frame.image)
    img = draw_tags(frame.image, dets)
    img = draw_bricks(img, detect_bricks(frame.image, machine.config.bricks,
                                         tag_exclusions(dets)))
    return draw_text(img, [f"t={machine.now:7.2f} s  {machine.state}",
                           f"placed {len(machine.placed)}"])


@click.command()
@click.option("--hal", "hal_uri", default=None, metavar="URI",
              help="Arm URI (default: the simulator's arm).")
@click.option("--camera", "camera_uri", default=None, metavar="URI",
              help="Camera URI (default: the simulator's overhead camera).")
@click.option("--table", "table_path", default=None, metavar="FILE",
              help="Table calibration (armsm calibrate table); the simulator makes its own.")
@click.option("--scene", "scene_path", default=None, metavar="FILE",
              help="Scene for the simulator (default: the bundled seed table).")
@click.option("--go", is_flag=True, help="Turn the semaphore green at once.")
@click.option("--config", "config_path", default=None, metavar="FILE",
              help="Pick-and-place configuration YAML.")
@click.option("--log", "log_path", default=None, type=click.Path(dir_okay=False),
              help="Write the event log as JSON lines.")
@click.option("--save-frames", "frames_dir", default=None, type=click.Path(file_okay=False),
              help="Save annotated frames (perception and every transition) here.")
@click.option("--max-time", type=POSITIVE, default=600.0, show_default=True, metavar="S",
              help="Give up after this long (clock time: virtual on the simulator).")
@click.option("--bus", "bus_uri", default=None, metavar="URI",
              help="Take the semaphore from this bus and publish state and events "
                   "(inproc://CELL, zenoh://CELL?listen=...&connect=...).")
@click.option("--require", multiple=True, metavar="ROLE",
              help="With --bus: pause (after the current motion) while no peer of this role "
                   "(carrier, camera...) is present. The sender of a green is required too, "
                   "unless it is an operator.")
@click.option("--speed", type=Finite(min=0.01, max=1e6), default=1.0, show_default=True,
              help="With --bus or --view on the simulator: simulated seconds per wall second.")
@click.option("--empty-table", is_flag=True,
              help="Simulator: start without the scene's bricks (a carrier delivers them).")
@click.option("--perception", type=click.Choice(["camera", "bus"]), default="camera",
              show_default=True,
              help="Where the bricks and tags come from: this process's camera, or the located "
                   "observations of a camera process on --bus (then no --camera or --table).")
@click.option("--fps", type=Finite(min=0.1, max=1000), default=30.0, show_default=True,
              help="Loop rate: frames per second of a virtual clock (simulator, fake://) and "
                   "of the wait for observations with --perception bus.")
@record_options
@view_option
def pick(hal_uri: str | None, camera_uri: str | None, table_path: str | None,
         scene_path: str | None, go: bool, config_path: str | None, log_path: str | None,
         frames_dir: str | None, max_time: float, bus_uri: str | None,
         require: tuple[str, ...], speed: float, empty_table: bool, perception: str,
         fps: float, record_path: str | None, record_images: str,
         record_fps: float, view_at: str | None) -> None:
    """Carry each brick to the drop-off tag of its colour once the semaphore is green."""
    from armsm.config import load_pick_config
    from armsm.core import EventLog
    from armsm.pick import PickAndPlace
    from armsm.run import is_virtual, run
    from armsm.sim import bricks_on_their_tags
    from calib.table import load_table
    from cli.main import exit_for

    if perception == "bus":
        _check_bus_perception(bus_uri, hal_uri, camera_uri, table_path, frames_dir)
        require = tuple(sorted({*require, "camera"}))
    elif (hal_uri is None) != (camera_uri is None):
        raise click.UsageError("give both --hal and --camera, or neither (simulator)")
    elif hal_uri is not None and table_path is None:
        raise click.UsageError("--table is required with a real arm and camera")
    check_outputs({"--log": log_path, "--save-frames": frames_dir, "--record": record_path},
                  [config_path, table_path, scene_path, *uri_paths(hal_uri),
                   *uri_paths(camera_uri)])
    config = load_pick_config(config_path) if config_path else None
    if perception == "bus":  # the camera is another process: wait for it, saying why
        from armsm.pick import PickMachineConfig

        config = (config or PickMachineConfig()).waiting_for_cameras()
    table = load_table(table_path) if table_path else None
    rig = _Rig(hal_uri, camera_uri, scene_path, empty_table)
    recorder = result = None
    try:
        if rig.world is not None and table is None:
            from armsm.sim import calibrate_world

            table = calibrate_world(rig.world)
        rig.sink = LazyOutput(log_path, "--log") if log_path else None  # rig closes it
        machine = PickAndPlace(rig.arm, table, config, clock=rig.arm.clock,
                               log=EventLog(rig.sink))
        report = RunReporter(machine, _status_text, frames_dir=frames_dir, annotate=_annotate,
                             also=("perceiving",), decisions=lambda ev: ev.trigger in (
                                 "skip", "presence-lost", "presence-back", "why", "stale",
                                 "refused"))
        recorder = open_recorder(
            record_path, machine, kind="pick", images=record_images, fps=record_fps,
            arm=rig.arm, table=table, metadata={
                "hal": hal_uri, "camera_uri": camera_uri, "scene": scene_path,
                "simulator": rig.world is not None, "go": go, "fps": fps,
                "config": read_text(config_path)})
        report.watch(recorder and recorder.on_step)
        rig.view = start_view(machine, view_at, simulated=rig.world is not None)
        report.watch(rig.view and rig.view.on_step)
        link, feed = rig.join(machine, bus_uri, require, perception == "bus")
        if rig.view is not None and link is not None:
            rig.view.watcher.attach(link)
        if go:
            machine.semaphore("green")
        elif link is not None:
            click.echo(f"waiting for the semaphore on {bus_uri}", err=True)
        elif rig.world is not None:
            click.echo("waiting for the semaphore (use --go to start)", err=True)
        paced = (link is not None or rig.view is not None) and is_virtual(rig.arm.clock)
        result = run(machine, rig.camera, feed=feed, link=link, until="cycle",
                     max_time=max_time, fps=fps, speed=speed if paced else None,
                     on_step=report.on_step)
        report.close(machine)
        summary = result.as_dict()
        if link is not None:
            link.publish_state()
            link.flush()
            summary["pause_reason"] = link.pause_reason
            summary["why"] = link.why
        if rig.world is not None:
            summary["bricks_on_their_tags"] = bricks_on_their_tags(rig.world,
                                                                   machine.pick.drop_tags)
        click.echo(to_json(summary))
        if result.nothing_to_do:
            click.echo("armsm: nothing to do: no brick can be moved"
                       + (f" ({len(result.skipped)} skipped)" if result.skipped else ""),
                       err=True)
        code = exit_for(result, "pick")
        if code:
            raise click.exceptions.Exit(code)
    finally:
        if recorder is not None:
            recorder.close(result)
        rig.close()


def _check_bus_perception(bus_uri, hal_uri, camera_uri, table_path, frames_dir) -> None:
    if bus_uri is None:
        raise click.UsageError("--perception bus needs --bus")
    if hal_uri is None or camera_uri is not None or table_path is not None:
        raise click.UsageError("--perception bus takes --hal only: the camera process "
                               "has the camera and its table calibration")
    if frames_dir is not None:
        raise click.UsageError("--save-frames needs this process's camera: with "
                               "--perception bus there are no frames here")


class _Rig:
    """The arm, camera (simulator or URIs), log file and bus of one ``armsm pick``; ``close``
    releases what was opened."""

    def __init__(self, hal_uri, camera_uri, scene_path, empty_table) -> None:
        import hal

        self.world = self.camera = self.sink = self.bus = self.view = None
        if hal_uri is None:
            from armsm.sim import BUNDLED_SCENE
            from hal.simworld import world_from_file

            self.world = world_from_file(scene_path or BUNDLED_SCENE)
            if empty_table:
                self.world.scene.bricks[:] = []
            self.arm, self.camera = self.world.arm, self.world.camera
            return
        self.arm = hal.open_arm(hal_uri)
        if camera_uri is not None:
            try:
                self.camera = hal.open_camera(camera_uri)
            except BaseException:
                self.arm.close()
                raise

    def join(self, machine, bus_uri, require, from_bus):
        """(link, feed) of the machine on ``bus_uri`` (None, None without a bus)."""
        if bus_uri is None:
            return None, None
        from armsm.bus import open_bus
        from armsm.bus.link import DetectionFeed, MachineLink, SimDock

        self.bus = open_bus(bus_uri, role="arm")
        link = MachineLink(machine, self.bus, require=require)
        if self.world is not None:
            SimDock(self.world, link)
        return link, DetectionFeed(self.bus, link) if from_bus else None

    def close(self) -> None:
        for part in (self.view, self.bus, self.sink, self.camera, self.arm):
            if part is not None:
                part.close()


def _status_text(machine, t: float) -> str:
    """The live status line: time, state, plan progress."""
    plan = machine.plan
    steps = f"  step {machine.index + 1}/{len(plan.steps)}" if plan and plan.steps else ""
    skipped = len(plan.skipped) if plan else 0
    return (f"{t:8.2f} s  {machine.state}{steps}  placed {len(machine.placed)}"
            f"  skipped {skipped}")
