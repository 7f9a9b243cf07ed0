"""``armsm track``: follow an AprilTag with the wrist camera, grasp it once it rests, place it and
return — by default on the track-and-grasp simulator (``hal.simtrack``, no hardware). A
``fake://`` arm's virtual clock moves one frame period (``1/--fps``) per camera frame."""

from __future__ import annotations

import click

from armsm.config import load_track_config
from cli.options import POSITIVE, Finite, LazyOutput, check_outputs, to_json, uri_paths
from cli.recording import open_recorder, read_text, record_options
from cli.status import RunReporter
from cli.viewopt import start_view, view_option


def _annotate(frame, machine):
    """The saved frame: every tag found, the followed track, the centring error and the depth
    (``armsm.view.annotate.track_overlay``, as the view draws it)."""
    from armsm.view.annotate import track_overlay

    return track_overlay(machine)(frame.image)


def _status_text(machine, t: float) -> str:
    """The live status line: time, state, centring error, depth, motion, grasps."""
    parts = [f"{t:8.2f} s  {machine.state}"]
    if machine.error_px is not None:
        parts.append(f"error {machine.error_px[0]:+6.1f} {machine.error_px[1]:+6.1f} px")
    tr = machine.track
    if tr is not None and tr.depth is not None and tr.depth.valid:
        parts.append(f"depth {tr.depth.mm:.0f} mm")
    motion = machine.tag_motion
    if motion is not None:
        parts.append(f"moving {motion.lateral:.1f} mm/s across, {motion.axial:.1f} along")
    parts.append(f"grasps {machine.grasps}")
    return "  ".join(parts)


@click.command()
@click.option("--hal", "hal_uri", default=None, metavar="URI",
              help="Arm URI, a DOFBOT (default: the simulator's fake DOFBOT).")
@click.option("--camera", "camera_uri", default=None, metavar="URI",
              help="Wrist camera URI with depth (default: the simulator's).")
@click.option("--config", "config_path", default=None, metavar="FILE",
              help="Track-and-grasp configuration YAML (TrackConfig fields).")
@click.option("--hand-eye", "hand_eye_path", default=None, metavar="FILE",
              help="Hand-eye file (armsm calibrate hand-eye) replacing the configuration's "
                   "hand-eye numbers.")
@click.option("--log", "log_path", default=None, type=click.Path(dir_okay=False),
              help="Write the event log as JSON lines.")
@click.option("--save-frames", "frames_dir", default=None, type=click.Path(file_okay=False),
              help="Save annotated frames (every transition) here.")
@click.option("--max-time", type=POSITIVE, default=60.0, show_default=True, metavar="S",
              help="Give up after this long (clock time: virtual on the simulator).")
@click.option("--block", nargs=2, type=Finite(), default=(25.0, 255.0), show_default=True,
              metavar="X Y", help="Simulator: where the tag block starts (mm, DOFBOT frame).")
@click.option("--fps", type=Finite(min=0.1, max=1000), default=30.0, show_default=True,
              help="Frame rate of a virtual clock (fake:// arm with a camera of its own).")
@click.option("--speed", type=Finite(min=0.01, max=1e6), default=1.0, show_default=True,
              help="With --view on the simulator: simulated seconds per wall second.")
@view_option
@record_options
def track(hal_uri: str | None, camera_uri: str | None, config_path: str | None,
          log_path: str | None, frames_dir: str | None, max_time: float,
          block: tuple[float, float], fps: float, speed: float, view_at: str | None,
          record_path: str | None, record_images: str, record_fps: float,
          hand_eye_path: str | None = None) -> None:
    """Follow a tag until centred and still, grasp it, place it and return (one cycle)."""
    import hal
    from armsm.core import EventLog
    from armsm.run import is_virtual, run
    from armsm.track import TrackAndGrasp
    from cli.main import exit_for
    from hal.simtrack import Block, TrackWorld

    if (hal_uri is None) != (camera_uri is None):
        raise click.UsageError("give both --hal and --camera, or neither (simulator)")
    check_outputs({"--log": log_path, "--save-frames": frames_dir, "--record": record_path},
                  [config_path, hand_eye_path, *uri_paths(hal_uri), *uri_paths(camera_uri)])
    config = load_track_config(config_path, hal_uri is None)
    if hand_eye_path is not None:
        from calib.handeye import load_hand_eye

        config = config.with_hand_eye(load_hand_eye(hand_eye_path))
    world = camera = None
    if hal_uri is None:
        world = TrackWorld(Block(x=block[0], y=block[1]))
        arm, camera = world.arm, world.camera
    else:
        arm = hal.open_arm(hal_uri)
    sink = view = recorder = result = None
    try:
        if world is None:
            camera = hal.open_camera(camera_uri)
        sink = LazyOutput(log_path, "--log") if log_path else None  # closed below
        machine = TrackAndGrasp(arm, config, clock=arm.clock, log=EventLog(sink))
        report = RunReporter(machine, _status_text, frames_dir=frames_dir, annotate=_annotate)
        view = start_view(machine, view_at, simulated=world is not None)
        report.watch(view and view.on_step)
        recorder = open_recorder(
            record_path, machine, kind="track", images=record_images, fps=record_fps,
            arm=arm, intrinsics=(config.intrinsics(), [0.0] * 5, "plumb_bob"), metadata={
                "hal": hal_uri, "camera_uri": camera_uri, "simulator": world is not None,
                "block": list(block) if world is not None else None, "fps": fps,
                "config": read_text(config_path)})
        report.watch(recorder and recorder.on_step)
        machine.go()
        paced = view is not None and is_virtual(arm.clock)
        result = run(machine, camera, until="cycle", max_time=max_time, fps=fps,
                     speed=speed if paced else None, on_step=report.on_step)
        report.close(machine)
        summary = result.as_dict()
        if world is not None:
            summary["block_xy_mm"] = [round(v, 1) for v in world.block_xy()]
        click.echo(to_json(summary))
        code = exit_for(result, "track")
        if code:
            raise click.exceptions.Exit(code)
    finally:
        if recorder is not None:
            recorder.close(result)
        if view is not None:
            view.close()
        if sink is not None:
            sink.close()
        if camera is not None:
            camera.close()
        arm.close()
