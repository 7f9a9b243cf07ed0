"""``armsm arm``: the command line over the fake arm and the simulator."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
from click.testing import CliRunner

from cli.main import cli
from tests.helpers import invoke as run


def test_move_on_fake_waits_and_reports_pose():
    r = run("arm", "--hal", "fake://", "move", "200", "0", "50")
    assert r.exit_code == 0, r.output
    assert "done" in r.output and "x=200.00" in r.output and "z=50.00" in r.output


def test_json_output():
    r = run("arm", "--hal", "fake://", "--json", "move", "150", "-150", "20", "30", "--mode",
            "movl")
    assert r.exit_code == 0, r.output
    data = json.loads(r.output)
    assert data["done"] is True
    assert data["pose"]["y"] == pytest.approx(-150)
    assert data["pose"]["r"] == pytest.approx(30)


def test_no_wait():
    r = run("arm", "--hal", "fake://", "--json", "move", "200", "0", "50", "--no-wait")
    assert r.exit_code == 0
    assert json.loads(r.output)["done"] is False


@pytest.mark.parametrize(
    ("args", "code", "text"),
    [
        (("move", "500", "0", "50"), 3, "too far"),
        (("move", "200", "0", "nan"), 2, "not a finite number"),  # refused when parsed
        (("joints", "0", "95", "0", "0"), 3, "J2"),
        (("--hal", "warp://", "pose"), 1, "unknown arm scheme"),
        (("--hal", "dobot+udp://127.0.0.1:9?timeout=0.02&retries=0", "pose"), 4, "did not answer"),
    ],
)
def test_errors_are_one_line(args, code, text):
    hal = [] if args[0] == "--hal" else ["--hal", "fake://"]
    r = CliRunner().invoke(cli, ["arm", *hal, *args])
    assert r.exit_code == code, r.output
    lines = [ln for ln in r.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith(("armsm: error:", "armsm: usage error:"))
    assert text in lines[0]
    assert "Traceback" not in r.output


def test_subcommands_on_the_simulator(serve_sim, device):
    _, uri = serve_sim("udp", device)
    for args in (("info",), ("pose",), ("home",), ("grip", "close"), ("grip", "off"),
                 ("suction", "on"), ("suction", "off"), ("joints", "10", "20", "30", "0"),
                 ("stop",), ("alarms",)):
        r = run("arm", "--hal", uri, "--json", *args)
        assert r.exit_code == 0, (args, r.output)
        json.loads(r.output)
    assert device.gripper == (0, 0) and device.suction == (0, 0)


def test_alarms_exit_code_and_clear(serve_sim, device):
    _, uri = serve_sim("udp", device)
    device.raise_alarm(0x11)
    r = run("arm", "--hal", uri, "alarms")
    assert r.exit_code == 5 and "no inverse-kinematics solution" in r.output
    r = run("arm", "--hal", uri, "move", "200", "0", "50")
    assert r.exit_code == 5 and r.output.startswith("armsm: error: arm alarm active")
    r = run("arm", "--hal", uri, "--json", "alarms", "--clear")
    assert r.exit_code == 0 and json.loads(r.output)["cleared"] is True
    assert device.alarms == set()


@pytest.mark.slow
def test_console_script_runs_in_a_subprocess():
    """The installed entry point, not just the click object (no traceback on errors)."""
    exe = [sys.executable, "-c", "from cli.main import main; main()"]
    ok = subprocess.run([*exe, "arm", "--hal", "fake://", "move", "200", "0", "50"],
                        capture_output=True, text=True, timeout=60)
    assert ok.returncode == 0, ok.stderr
    bad = subprocess.run([*exe, "arm", "--hal", "fake://", "move", "999", "0", "0"],
                         capture_output=True, text=True, timeout=60)
    assert bad.returncode == 3
    assert bad.stderr.count("\n") == 1 and "Traceback" not in bad.stderr


@pytest.mark.slow
def test_a_reader_that_goes_away_ends_the_command_quietly():
    """``armsm ... | head``: a closed stdout is no error message and no traceback."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    p = subprocess.Popen([sys.executable, "-m", "cli.main", "graph", "pick", "--format", "dot"],
                         cwd=root, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         env={**os.environ, "PYTHONPATH": str(root)})
    p.stdout.close()  # before the command writes anything
    err = p.stderr.read().decode()
    p.wait(timeout=60)
    assert err == "" and p.returncode == 1
