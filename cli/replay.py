"""``armsm replay run.mcap``: feed the camera frames of a run recorded with ``--record``
(``armsm.record_mcap``) back through the machine that recorded it (``pick`` or ``track``, from
the file's metadata), on a ``fake://`` arm by default, with the recorded table calibration,
configuration and intrinsics; the recorded semaphore is given again at its times (pick), and
the track machine is started as ``armsm track`` starts it. The camera is ``mcap://run.mcap``
(``hal.mcapcam``) following the arm's virtual clock, so the machine steps at the recorded
times. Prints the run's JSON summary, as pick and track do, with ``recorded``: what the
recorded run reported; exit codes as theirs."""

from __future__ import annotations

import os
import tempfile

import click

from cli.options import POSITIVE, LazyOutput, check_outputs, to_json
from cli.status import RunReporter


@click.command()
@click.argument("path", type=click.Path(dir_okay=False))
@click.option("--hal", "hal_uri", default=None, metavar="URI",
              help="Arm URI (default: a fake arm like the recorded one, where it started).")
@click.option("--log", "log_path", default=None, type=click.Path(dir_okay=False),
              help="Write the replay's event log as JSON lines.")
@click.option("--max-time", type=POSITIVE, default=None, metavar="S",
              help="Give up after this long on the clock (default: the recording's length "
                   "plus 10 s).")
def replay(path: str, hal_uri: str | None, log_path: str | None,
           max_time: float | None) -> None:
    """Replay a recorded run's camera through the machine that recorded it."""
    import hal
    from armsm.core import EventLog
    from armsm.record_mcap import ScriptedSemaphore, read_run
    from armsm.run import is_virtual, run
    from cli.main import exit_for
    from hal.mcapcam import McapCamera

    check_outputs({"--log": log_path}, [path])
    rec = read_run(path)
    kind = rec.machine
    if kind not in ("pick", "track"):
        raise ValueError(f"{path}: recorded by armsm {kind or '?'}, which has no arm to "
                         f"replay; its frames play as a camera: --camera mcap://{path}")
    arm = hal.open_arm(hal_uri) if hal_uri else _fake_arm(rec)
    camera = sink = None
    try:
        virtual = is_virtual(arm.clock)
        camera = McapCamera(path, clock=arm.clock, sync=virtual, realtime=not virtual)
        sink = LazyOutput(log_path, "--log") if log_path else None
        machine, status = _machine(rec, arm, EventLog(sink))
        report = RunReporter(machine, status)
        source = camera
        if kind == "pick":
            source = ScriptedSemaphore(camera, machine, rec.semaphore())
        else:
            machine.go()
        start = arm.clock.now()
        limit = max_time or max(rec.end_s - start, 0.0) + 10.0
        result = run(machine, source, until="cycle", max_time=limit,
                     fps=float(rec.value("fps", 30.0)), on_step=report.on_step)
        report.close(machine)
        summary = result.as_dict()
        summary["frames"] = camera.frames
        summary["recorded"] = rec.recorded_result()
        click.echo(to_json(summary))
        code = exit_for(result, "replay")
        if code:
            raise click.exceptions.Exit(code)
    finally:
        for part in (sink, camera, arm):
            if part is not None:
                part.close()


def _fake_arm(rec):
    """The default arm: ``fake://`` for pick (a Magician at home, as the simulator's starts),
    a fake DOFBOT where the recorded arm started for track."""
    import hal

    if rec.machine == "pick":
        return hal.open_arm("fake://")
    from hal.clock import ManualClock
    from hal.dofbot.fake import FakeDofbot

    start = rec.value("arm_start_joints")
    if not isinstance(start, list) or len(start) != 6:
        return hal.open_arm("fake://?model=dofbot")
    return FakeDofbot(clock=ManualClock(), start=tuple(float(v) for v in start))


def _machine(rec, arm, log):
    """The recorded machine, configured as recorded, and its status line."""
    if rec.machine == "pick":
        from armsm.config import load_pick_config
        from armsm.pick import PickAndPlace
        from calib.table import load_table
        table_doc = rec.value("table")
        if not isinstance(table_doc, dict):
            raise ValueError(f"{rec.path}: no table calibration in the recording's metadata")
        table = _load(load_table, to_json(table_doc))
        text = rec.value("config")
        config = _load(load_pick_config, text) if isinstance(text, str) else None
        return PickAndPlace(arm, table, config, clock=arm.clock, log=log), _status
    from armsm.config import load_track_config
    from armsm.track import TrackAndGrasp
    text = rec.value("config")
    sim = bool(rec.value("simulator", False))
    config = _load(load_track_config, text, sim) if isinstance(text, str) else \
        load_track_config(None, sim)
    return TrackAndGrasp(arm, config, clock=arm.clock, log=log), _status


def _status(machine, t: float) -> str:
    """The live status line: time and state."""
    return f"{t:8.2f} s  {machine.state}  (replay)"


def _load(loader, text: str, *args):
    """``loader(FILE, *args)`` of ``text`` (the loaders read files: a temporary one)."""
    with tempfile.TemporaryDirectory(prefix="armsm-replay-") as folder:
        name = os.path.join(folder, "doc.yaml")
        with open(name, "w", encoding="utf-8") as fh:
            fh.write(text)
        return loader(name, *args)
