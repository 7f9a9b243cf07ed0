"""What a process imports on its way up (issue 15): commands that track nothing load neither
filterpy (nor the scipy it brings) nor OpenCV, and the tracker loads filterpy when it is made,
before its first frame. Checked on ``sys.modules`` of a fresh interpreter — behaviour, not time
(``benchmarks/bench_startup.py`` measures the time)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
HEAVY = ("filterpy", "scipy", "cv2", "numpy")

#: runs the commands in one interpreter, in order, and prints after each which of HEAVY it had
COMMANDS = r"""
import json, sys
from click.testing import CliRunner
import cli.main

heavy = sys.argv[1].split(",")
def loaded():
    return [m for m in heavy if m in sys.modules]

out = [{"args": "import cli.main", "code": 0, "loaded": loaded()}]
for args in json.loads(sys.argv[2]):
    result = CliRunner().invoke(cli.main.cli, args)
    out.append({"args": " ".join(args), "code": result.exit_code, "loaded": loaded(),
                "output": result.output[:300], "error": repr(result.exception)})
print(json.dumps(out))
"""


def loaded_after(commands: list[list[str]], heavy: tuple[str, ...] = HEAVY) -> list[dict]:
    done = subprocess.run([sys.executable, "-c", COMMANDS, ",".join(heavy), json.dumps(commands)],
                          cwd=ROOT, capture_output=True, text=True, timeout=60, check=True)
    return json.loads(done.stdout)


def test_commands_that_track_nothing_load_no_filterpy_scipy_or_opencv():
    steps = loaded_after([
        ["--help"], ["arm", "--help"], ["arm", "--hal", "fake://", "pose"],
        ["bus", "--help"], ["bus", "echo", "--help"], ["sim", "--help"],
        ["sim", "dobot", "--help"], ["graph", "--help"], ["print", "--help"],
        ["print", "tags", "--help"], ["view", "--help"], ["replay", "--help"],
    ])
    assert [s for s in steps if s["code"]] == []
    assert [s for s in steps if s["loaded"]] == []  # not even numpy

    # the DOFBOT's kinematics needs numpy, but no tracker and no OpenCV
    steps = loaded_after([["arm", "--hal", "fake://?model=dofbot", "info"]])
    assert [s for s in steps if s["code"]] == [] and steps[-1]["loaded"] == ["numpy"]


def test_graph_draws_from_the_tables_without_loading_a_machine():
    """``armsm graph`` reads ``armsm.tables``: no machine module, not transitions, not numpy."""
    steps = loaded_after([["graph", "pick"], ["graph", "track", "--format", "dot"],
                          ["graph", "pick", "--state", "executing_move"]],
                         heavy=(*HEAVY, "transitions", "armsm.core", "armsm.pick",
                                "armsm.track"))
    assert [s for s in steps if s["code"]] == [], steps
    assert "stateDiagram" in steps[1]["output"] and "digraph TrackAndGrasp" in steps[2]["output"]
    assert [s["loaded"] for s in steps] == [[]] * 4


def test_printing_targets_loads_no_tracker(tmp_path):
    """``armsm print`` draws with OpenCV but loads neither filterpy nor scipy."""
    steps = loaded_after([["print", "tags", "0-3", "--size", "30", "--dpi", "72", "-o",
                           str(tmp_path / "t.png")],
                          ["print", "board", "--board", "9x6", "--square", "20", "-o",
                           str(tmp_path / "b.svg")]])
    assert [s for s in steps if s["code"]] == []
    assert all("filterpy" not in s["loaded"] and "scipy" not in s["loaded"] for s in steps)


def test_the_arm_process_of_a_cell_loads_no_tracker():
    """``pick --perception bus`` plans from a camera process's observations: no filterpy, no
    OpenCV (it gives up after 0.2 s of its clock without a camera process: exit 6)."""
    steps = loaded_after([["pick", "--bus", "inproc://startup", "--hal", "fake://",
                           "--perception", "bus", "--max-time", "0.2"]])
    assert steps[-1]["code"] == 6, steps[-1]
    assert "filterpy" not in steps[-1]["loaded"] and "cv2" not in steps[-1]["loaded"]
    assert "scipy" not in steps[-1]["loaded"]


def test_the_tracker_imports_filterpy_before_its_first_frame():
    script = (
        "import sys\n"
        "from vision.pipeline import VisionConfig\n"
        "from vision.tracks import TagTracker, TrackerConfig\n"
        "print('filterpy' in sys.modules)\n"
        "tracker = TagTracker(TrackerConfig())\n"
        "print('filterpy.kalman' in sys.modules)\n"
        "tracker.update([(7, (100.0, 50.0))], 0.0)\n"
        "print(tracker.get(7).center == (100.0, 50.0))\n"
    )
    done = subprocess.run([sys.executable, "-c", script], cwd=ROOT, capture_output=True,
                          text=True, timeout=60, check=True)
    assert done.stdout.split() == ["False", "True", "True"]
