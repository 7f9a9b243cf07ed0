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

import json
import time
from pathlib import Path

import click

from cli.status import StatusLine

BUNDLED_SCENE = Path(__file__).resolve().parents[1] / "armsm" / "scenes" / "table.yaml"


def _auto_table(world, frame):
    """Calibrate the simulator's table from its first frame: the scene's tags are the layout
    and the simulated camera's intrinsics are known (a user would run ``calibrate table``)."""
    import numpy as np

    from calib.files import CameraModel
    from calib.table import Layout, LayoutTag, calibrate_table
    from vision.detect import DetectorConfig, TagDetector

    scene, cm = world.scene, world.camera_model
    layout = Layout({t.id: LayoutTag(t.id, t.x_mm, t.y_mm, t.yaw_deg, t.size_mm)
                     for t in scene.tags}, table_z_mm=scene.table_z_mm)
    dets = TagDetector(DetectorConfig(quad_decimate=1.0)).detect(frame.image)
    camera = CameraModel(cm.K, np.asarray(cm.dist, float), cm.width, cm.height)
    return calibrate_table(dets, layout, frame.size, camera=camera)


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
@click.option("--max-time", type=float, default=600.0, show_default=True, metavar="S",
              help="Give up after this long (clock time: virtual on the simulator).")
@click.option("--bus", "bus_uri", default=None, metavar="URI",
              help="Take the semaphore from this bus and publish state and events "
                   "(inproc://CELL, zenoh://CELL?listen=...&connect=...).")
@click.option("--require", multiple=True, metavar="ROLE",
              help="With --bus: pause (after the current motion) while no peer of this role "
                   "(carrier, camera...) is present. The sender of a green is always required.")
@click.option("--speed", type=click.FloatRange(min=0.01), default=1.0, show_default=True,
              help="With --bus on the simulator: simulated seconds per wall second.")
@click.option("--empty-table", is_flag=True,
              help="Simulator: start without the scene's bricks (a carrier delivers them).")
@click.option("--perception", type=click.Choice(["camera", "bus"]), default="camera",
              show_default=True,
              help="Where the bricks and tags come from: this process's camera, or the located "
                   "observations of a camera process on --bus (then no --camera or --table).")
@click.option("--fps", type=click.FloatRange(min=0.1), default=30.0, show_default=True,
              help="Loop rate: frames per second of a virtual clock (simulator, fake://) and "
                   "of the wait for observations with --perception bus.")
def pick(hal_uri: str | None, camera_uri: str | None, table_path: str | None,
         scene_path: str | None, go: bool, config_path: str | None, log_path: str | None,
         frames_dir: str | None, max_time: float, bus_uri: str | None,
         require: tuple[str, ...], speed: float, empty_table: bool, perception: str,
         fps: float) -> None:
    """Carry each brick to the drop-off tag of its colour once the semaphore is green."""
    import cv2

    import hal
    from armsm.config import load_pick_config
    from armsm.core import EventLog
    from armsm.pick import PickAndPlace
    from calib.table import load_table
    from hal.clock import ManualClock
    from hal.simworld import world_from_file

    from_bus = perception == "bus"
    if from_bus:
        if bus_uri is None:
            raise click.UsageError("--perception bus needs --bus")
        if hal_uri is None or camera_uri is not None or table_path is not None:
            raise click.UsageError("--perception bus takes --hal only: the camera process "
                                   "has the camera and its table calibration")
        if frames_dir is not None:
            raise click.UsageError("--save-frames needs this process's camera: with "
                                   "--perception bus there are no frames here")
        require = tuple(sorted({*require, "camera"}))
    elif (hal_uri is None) != (camera_uri is None):
        raise click.UsageError("give both --hal and --camera, or neither (simulator)")
    config = load_pick_config(config_path) if config_path else None
    world = camera = None
    if hal_uri is None:
        world = world_from_file(scene_path or BUNDLED_SCENE)
        if empty_table:
            from dataclasses import replace

            world.scene = replace(world.scene, bricks=[])
        arm, camera = world.arm, world.camera
    elif from_bus:
        arm = hal.open_arm(hal_uri)
    else:
        if table_path is None:
            raise click.UsageError("--table is required with a real arm and camera")
        arm, camera = hal.open_arm(hal_uri), hal.open_camera(camera_uri)
    # a virtual clock that no simulated camera moves: one frame period per loop
    tick = 1.0 / fps if isinstance(arm.clock, ManualClock) and world is None else 0.0
    out = Path(frames_dir) if frames_dir else None
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
    sink = open(log_path, "w") if log_path else None  # noqa: SIM115 - closed below
    bus = link = feed = None
    try:
        first = None
        if camera is not None:
            first = camera.read()
            if first is None:
                raise hal.HalError("the camera gave no frame")
        if table_path:
            table = load_table(table_path)
        else:
            table = _auto_table(world, first) if world is not None else None
        machine = PickAndPlace(arm, table, config, clock=arm.clock, log=EventLog(sink))

        line = StatusLine()

        def status(ev):
            line.say(f"{ev.t:8.2f} s  {ev.src} -> {ev.dst}  ({ev.trigger}"
                     f"{': ' + ev.reason if ev.reason else ''})")

        machine.on_transition(status)
        machine.on_decision(lambda ev: ev.trigger in ("skip", "presence-lost", "presence-back")
                            and line.say(f"{ev.t:8.2f} s  {ev.trigger}: {ev.reason}"))
        if bus_uri is not None:
            from armsm.bus import open_bus
            from armsm.bus.link import DetectionFeed, MachineLink, SimDock

            bus = open_bus(bus_uri, role="arm")
            link = MachineLink(machine, bus, require=require)
            if world is not None:
                SimDock(world, link)
            if from_bus:
                feed = DetectionFeed(bus, link)
        if go:
            machine.semaphore("green")
        elif bus is not None:
            click.echo(f"waiting for the semaphore on {bus_uri}", err=True)
        elif world is not None:
            click.echo("waiting for the semaphore (use --go to start)", err=True)
        start, frame, saved, cycle = arm.clock.now(), first, 0, False
        wall0 = time.monotonic()
        while arm.clock.now() - start < max_time:
            if link is not None and (world is not None or tick):
                due = wall0 + (arm.clock.now() - start) / speed  # virtual time, paced
                link.pump(max(0.0, due - time.monotonic()))
                while time.monotonic() < due:
                    link.pump(due - time.monotonic())
            elif link is not None:  # real time: wait for an observation, or drain
                link.pump(1.0 / fps if from_bus else 0.0)
            before = machine.state
            for item in (feed.take() or [None]) if feed is not None else [frame]:
                machine.step(item)
            if link is not None:
                link.flush()  # what the step reported, after its arm commands
            if line.live:  # nothing to build for a pipe or a log file
                line.show(_status_text(machine, arm.clock.now() - start))
            if out is not None and frame is not None and (
                    machine.state != before or machine.state == "perceiving"):
                cv2.imwrite(str(out / f"{saved:05d}.png"), _annotate(frame, machine))
                saved += 1
            cycle = cycle or machine.state not in ("waiting",)
            if machine.state == "stopped" or (cycle and machine.state == "waiting"):
                break
            if tick:
                arm.clock.advance(tick)
            frame = camera.read() if camera is not None else None
        if line.live:
            line.show(_status_text(machine, arm.clock.now() - start), force=True)
        line.close()
        summary = machine.summary()
        summary["time_s"] = round(arm.clock.now() - start, 2)
        if link is not None:
            link.publish_state()
            link.flush()
            summary["pause_reason"] = link.pause_reason
        if world is not None:
            summary["bricks_on_their_tags"] = _scored(world, machine)
        click.echo(json.dumps(summary))
        if machine.state == "stopped":
            raise click.exceptions.Exit(5)
    finally:
        if bus is not None:
            bus.close()
        if sink is not None:
            sink.close()
        if camera is not None:
            camera.close()
        arm.close()


def _status_text(machine, t: float) -> str:
    """The live status line: time, state, plan progress."""
    plan = machine.plan
    steps = f"  step {machine.index + 1}/{len(plan.steps)}" if plan and plan.steps else ""
    skipped = len(plan.skipped) if plan else 0
    return (f"{t:8.2f} s  {machine.state}{steps}  placed {len(machine.placed)}"
            f"  skipped {skipped}")


def _scored(world, machine) -> int:
    """Bricks whose centre ended within 3 mm of their colour's drop tag (simulator truth)."""
    import math

    tags = {t.id: t for t in world.scene.tags}
    n = 0
    for b in world.scene.bricks:
        tag = tags.get(machine.pick.drop_tags.get(b.color, -1))
        if tag is not None and math.hypot(b.x_mm - tag.x_mm, b.y_mm - tag.y_mm) <= 3.0:
            n += 1
    return n
