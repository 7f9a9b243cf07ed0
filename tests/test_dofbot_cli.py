"""``armsm arm --hal dofbot+serial://<pty>``: the command line against the pty board emulator,
and the buzzer / torque commands on arms without those capabilities."""

from __future__ import annotations

import json
import threading
import time

import pytest
from click.testing import CliRunner

from cli.main import cli
from hal.dofbot.emulator import DofbotBoard, SerialPeer


@pytest.fixture
def peer():
    p = SerialPeer(DofbotBoard(time_scale=20.0)).start()
    yield p
    p.close()


def run(*args: str):
    return CliRunner().invoke(cli, ["arm", *args])


def _uri(peer) -> str:
    return peer.uri + "?speed=2000&timeout=0.2"


def _eventually(pred, timeout: float = 2.0) -> bool:
    """Writes return before the peer thread has read them: poll a little."""
    end = time.monotonic() + timeout
    while not pred():
        if time.monotonic() > end:
            return False
        threading.Event().wait(0.002)
    return True


def _one_error_line(r, code: int, text: str) -> None:
    assert r.exit_code == code, r.output
    lines = [ln for ln in r.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("armsm: error:") and text in lines[0], lines
    assert "Traceback" not in r.output


def test_pose_joints_grip_buzzer_move_torque(peer):
    uri = _uri(peer)
    r = run("--hal", uri, "pose")
    assert r.exit_code == 0, r.output
    assert "x=-0.60 y=-2.15 z=456.35" in r.output

    r = run("--hal", uri, "joints", "90", "120", "0", "0", "90", "30")
    assert r.exit_code == 0, r.output
    assert "joints: done" in r.output and "y=116.28 z=91.18" in r.output
    assert peer.board.angles() == pytest.approx((90, 120, 0, 0, 90, 30), abs=0.1)

    r = run("--hal", uri, "--json", "grip", "close")
    assert r.exit_code == 0, r.output
    assert json.loads(r.output)["done"] is True
    assert peer.board.angle(6) == pytest.approx(125.0, abs=0.1)

    r = run("--hal", uri, "buzzer", "1")
    assert r.exit_code == 0 and "buzzer: 1 s" in r.output
    assert _eventually(lambda: [c for _, c in peer.board.log.buzzer] == [10])

    r = run("--hal", uri, "--json", "move", "0", "200", "50", "0")
    assert r.exit_code == 0, r.output
    pose = json.loads(r.output)["pose"]
    assert abs(pose["y"] - 200) < 1.5 and abs(pose["z"] - 50) < 1.5 and abs(pose["x"]) < 1.5

    r = run("--hal", uri, "torque", "off")
    assert r.exit_code == 0 and "torque: off" in r.output
    assert _eventually(lambda: peer.board.torque is False)

    r = run("--hal", uri, "--json", "info")
    assert r.exit_code == 0
    info = json.loads(r.output)
    assert info["model"] == "dofbot-se" and "buzzer" in info["capabilities"]


@pytest.mark.parametrize(
    ("args", "code", "text"),
    [
        (("suction", "on"), 1, "the DOFBOT has no suction cup"),
        (("move", "0", "400", "100"), 3, "too far"),
        (("joints", "90", "90", "90", "90", "300"), 3, "servo 5 angle 300 deg is above"),
        (("buzzer", "9"), 1, "at most 5 s"),
        (("move", "0", "200", "50", "--mode", "jump"), 1, "movj"),
    ],
)
def test_dofbot_errors_are_one_line(peer, args, code, text):
    _one_error_line(run("--hal", _uri(peer), *args), code, text)
    assert peer.board.log.moves == []


def test_board_not_answering_is_exit_4(peer):
    peer.board.responding = False
    _one_error_line(run("--hal", peer.uri + "?timeout=0.05&retries=0", "pose"), 4,
                    "did not answer")


def test_stuck_servo_is_exit_7_sent_not_executed(peer):
    """A servo that never left its start: the motion did not run (exit 7), named, never done."""
    peer.board.stuck.add(2)
    r = run("--hal", peer.uri + "?speed=2000&arrive=0.2", "joints", "90", "120", "90", "90", "90")
    _one_error_line(r, 7, "servo 2 reads 90.0 deg, commanded 120.0 deg")
    assert "[sent, not executed]" in r.output


@pytest.mark.parametrize(
    ("args", "text"),
    [(("buzzer", "1"), "fake-magician has no buzzer"),
     (("torque", "on"), "fake-magician has no torque switch")],
)
def test_capabilities_missing_on_other_arms(args, text):
    _one_error_line(run("--hal", "fake://", *args), 1, text)
