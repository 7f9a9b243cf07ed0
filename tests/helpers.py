"""What several test modules share: the recorded table fixture and its calibration, the CLI
invoked in-process, fresh in-process bus cells, and the simulated pick machine on a bus driven
by the library's run loop (``armsm.run``). Fixtures (device simulators on a pty and on UDP)
are in ``conftest.py``."""

from __future__ import annotations

import itertools
from pathlib import Path

from click.testing import CliRunner, Result

ROOT = Path(__file__).resolve().parents[1]
TABLE_RECORDING = ROOT / "fixtures" / "recorded" / "table"
_cells = itertools.count(1)


def recorded_table_calibration():
    """The projective table calibration of the recorded table fixture's first frame, with the
    intrinsics the frame was rendered with (its truth)."""
    import numpy as np

    import hal
    from calib.files import CameraModel
    from calib.table import calibrate_table, load_layout
    from vision.detect import DetectorConfig, TagDetector

    f = hal.open_camera(f"recorded://{TABLE_RECORDING}").read()
    c = f.truth["camera"]
    k = np.array([[c["fx"], 0, c["cx"]], [0, c["fy"], c["cy"]], [0, 0, 1.0]])
    cam = CameraModel(k, np.asarray(c["dist"]), c["width"], c["height"])
    dets = TagDetector(DetectorConfig(quad_decimate=1.0)).detect(f.image)
    return calibrate_table(dets, load_layout("seed"), f.size, camera=cam)


def invoke(*args) -> Result:
    """``armsm ARGS...`` in this process (click's test runner; stdout and stderr apart)."""
    from cli.main import cli

    return CliRunner().invoke(cli, [str(a) for a in args])


def inproc_cell(prefix: str = "test") -> str:
    """A bus URI of a fresh in-process cell."""
    return f"inproc://{prefix}-{next(_cells)}"


def raw(bus, topic: str, payload) -> None:
    """A payload arriving on an in-process bus as it is (as if from the wire)."""
    bus._queue.put(("msg", topic, payload))


def sim_arm(uri: str, empty: bool = True, require=()):
    """(world, machine, link): the closed-loop simulator's pick machine on the bus ``uri``
    (its table without bricks unless ``empty`` is false, a carrier can deliver them)."""
    from armsm.bus import open_bus
    from armsm.bus.link import MachineLink, SimDock
    from armsm.pick import PickAndPlace
    from armsm.sim import BUNDLED_SCENE, calibrate_world
    from hal.simworld import world_from_file

    world = world_from_file(BUNDLED_SCENE)
    if empty:
        world.scene.bricks[:] = []
    m = PickAndPlace(world.arm, calibrate_world(world), clock=world.clock)
    link = MachineLink(m, open_bus(uri, role="arm"), require=require)
    SimDock(world, link)
    return world, m, link


def drive(world, m, link, until=None, others=(), max_time=4000 / 30):
    """The library's run loop on the world's camera and the link, with ``others`` (agents in
    this process: a carrier's ``step``) after every step, until ``until()``; without
    ``until``: for ``max_time`` of the world's clock."""
    from armsm.run import run

    def each(_m, _frame):
        for other in others:
            other()

    r = run(m, world.camera, link=link, until=(lambda _m: until()) if until else None,
            max_time=max_time, on_step=each)
    assert r.reason == ("until" if until else "max-time"), f"still {m.state}"
    return r
