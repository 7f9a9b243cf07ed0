"""Runs recorded as MCAP (``--record``, ``armsm.record_mcap``) read back with the ``mcap``
readers and protobuf decoding, and replayed (``mcap://``, ``armsm replay``) through the machine
that recorded them."""

from __future__ import annotations

import json
import math
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("mcap")
pytest.importorskip("mcap_protobuf")
pytest.importorskip("foxglove_schemas_protobuf")

from mcap.reader import make_reader  # noqa: E402
from mcap_protobuf.decoder import DecoderFactory  # noqa: E402

import hal  # noqa: E402
from armsm.record_mcap import McapRecorder, read_run  # noqa: E402
from hal.mcapcam import McapCamera, decode_image  # noqa: E402
from tests.helpers import invoke  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def channels(path) -> dict[str, tuple[str, int]]:
    """topic -> (schema name, message count), from the file's summary."""
    with open(path, "rb") as fh:
        s = make_reader(fh).get_summary()
    assert s is not None, "no summary: the file was not closed"
    return {ch.topic: (s.schemas[ch.schema_id].name, s.statistics.channel_message_counts[cid])
            for cid, ch in s.channels.items()}


def decoded(path, topic: str) -> list:
    """(log time s, decoded message) of every message on ``topic``, in log-time order."""
    with open(path, "rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        return [(m.log_time * 1e-9, d) for _, _, m, d in reader.iter_decoded_messages(
            topics=[topic], log_time_order=True)]


def events(path) -> list[dict]:
    return [json.loads(line) for line in Path(path).read_text().splitlines() if line]


@pytest.fixture(scope="module")
def pick_run(tmp_path_factory):
    """``armsm pick --go --record`` on the simulator (1 image and pose a second besides the
    perceiving frames): (file, the printed summary, the event log)."""
    d = tmp_path_factory.mktemp("pick")
    out, log = d / "run.mcap", d / "events.jsonl"
    r = invoke("pick", "--go", "--record", out, "--record-fps", 1, "--log", log)
    assert r.exit_code == 0, r.output
    return out, json.loads(r.stdout), events(log)


@pytest.fixture(scope="module")
def track_run(tmp_path_factory):
    """``armsm track --record --record-images png`` on the wrist-camera simulator."""
    d = tmp_path_factory.mktemp("track")
    out, log = d / "track.mcap", d / "events.jsonl"
    r = invoke("track", "--record", out, "--record-images", "png", "--record-fps", 2,
               "--log", log)
    assert r.exit_code == 0, r.output
    return out, json.loads(r.stdout), events(log)


# -- what a pick recording holds ------------------------------------------------------------
@pytest.mark.slow
def test_a_pick_recording_has_foxglove_schemas_metadata_and_counts(pick_run):
    path, summary, _ = pick_run
    ch = channels(path)
    assert {t: s for t, (s, _) in ch.items()} == {
        "/camera/image": "foxglove.CompressedImage",
        "/camera/calibration": "foxglove.CameraCalibration",
        "/camera/annotations": "foxglove.ImageAnnotations",
        "/tf": "foxglove.FrameTransforms", "/log": "foxglove.Log"}
    rec = read_run(path)
    assert rec.machine == "pick" and rec.metadata["armsm_version"]
    assert rec.metadata["clock"] == "virtual" and rec.value("simulator") is True
    table = rec.value("table")
    assert table["method"] == "projective" and "camera" in table
    counts = {k: int(v) for k, v in rec.result.items() if k != "result"}
    assert counts["steps"] == summary["steps"]
    images = ch["/camera/image"][1]
    assert images == counts["images"] == ch["/camera/annotations"][1] \
        == ch["/camera/calibration"][1]
    # every perceiving frame (5) and at most 1 more a second of the run's 18 s
    assert 5 + summary["time_s"] * 0.8 <= images <= 5 + summary["time_s"] + 2
    assert images < summary["steps"]
    t, img = decoded(path, "/camera/image")[0]
    assert img.format == "jpeg" and img.frame_id == "camera"
    frame = decode_image("foxglove.CompressedImage", img.SerializeToString())[0]
    assert frame.shape == (480, 640, 3)
    _, cal = decoded(path, "/camera/calibration")[0]
    assert (cal.width, cal.height) == (640, 480)
    assert np.allclose(cal.K, np.ravel(table["camera"]["camera_matrix"]["data"]))
    assert rec.recorded_result()["placed"] == summary["placed"] == 3


@pytest.mark.slow
def test_the_log_holds_every_transition_of_the_event_log(pick_run):
    path, _, log = pick_run
    want = [(e["time"], e["from"], e["to"], e["trigger"], e["reason"]) for e in log
            if e["kind"] == "transition"]
    got = read_run(path).transitions()
    assert [g[1:] for g in got] == [w[1:] for w in want]
    assert all(abs(g[0] - w[0]) < 1e-6 for g, w in zip(got, want))
    logs = decoded(path, "/log")
    decisions = [e for e in log if e["kind"] == "decision"]
    assert len(logs) == len(want) + len(decisions)
    assert any(m.message == "decided plan: 3 bricks, 24 steps, 0 skipped" for _, m in logs)


@pytest.mark.slow
def test_frame_transforms_carry_the_arm_pose_the_camera_and_the_tags(pick_run):
    path, _, log = pick_run
    rec = read_run(path)
    table = rec.value("table")
    tfs = decoded(path, "/tf")
    tool = [(t, tf) for t, m in tfs for tf in m.transforms if tf.child_frame_id == "tool"]
    assert tool and all(tf.parent_frame_id == "arm" for _, tf in tool)
    first = tool[0][1].translation
    assert (first.x, first.y, first.z) == pytest.approx((0.200, 0.0, 0.050), abs=1e-6)  # home
    # the arm rests at each brick and drop tag while the gripper works (0.5 s): those targets
    # are among the poses (sampled 10 times a second)
    plan = next(e for e in log if e["trigger"] == "plan")["data"]["plan"]["steps"]
    targets = [s["target"] for s, nxt in zip(plan, plan[1:])
               if s["kind"] == "move" and nxt["kind"] in ("grip", "release")]
    assert len(targets) == 6
    seen = np.array([(tf.translation.x, tf.translation.y, tf.translation.z)
                     for _, tf in tool]) * 1000.0
    reached = [np.min(np.linalg.norm(seen - np.array(tg[:3]), axis=1)) for tg in targets]
    assert max(reached) < 1e-3, reached
    cam = next(tf for _, m in tfs for tf in m.transforms if tf.child_frame_id == "camera")
    t_wc = np.array(table["camera_pose"]["t_wc_mm"]) / 1000.0
    assert np.allclose([cam.translation.x, cam.translation.y, cam.translation.z], t_wc)
    tags = {tf.child_frame_id: tf for _, m in tfs for tf in m.transforms
            if tf.child_frame_id.startswith("tag_")}
    for t in table["layout"]["tags"]:
        tf = tags[f"tag_{t['id']}"].translation
        assert math.hypot(tf.x * 1000 - t["x_mm"], tf.y * 1000 - t["y_mm"]) < 3.0, t


@pytest.mark.slow
def test_annotations_outline_the_tags_and_bricks_on_perceiving_frames(pick_run):
    path, _, _ = pick_run
    ann = [m for _, m in decoded(path, "/camera/annotations")]
    seen = [a for a in ann if a.points]
    assert len(seen) >= 5  # the perceiving frames
    layout = {t["id"] for t in read_run(path).value("table")["layout"]["tags"]}
    texts = {x.text for x in seen[0].texts}
    assert {str(i) for i in layout} <= texts
    assert {"red", "black", "white"} <= texts
    loops = [p for p in seen[0].points if p.type == p.LINE_LOOP]
    assert all(len(p.points) == 4 for p in loops)
    assert len(loops) >= len(layout) + 3  # tag outlines and brick boxes
    assert any(not a.points and not a.texts for a in ann)  # frames the vision did not run on


# -- the mcap:// camera and the replay ------------------------------------------------------
@pytest.mark.slow
def test_the_mcap_camera_yields_the_recorded_frames_and_timestamps(pick_run):
    path, _, _ = pick_run
    assert "mcap" in hal.backends("camera")
    stamps = [img.timestamp.seconds + img.timestamp.nanos * 1e-9
              for _, img in decoded(path, "/camera/image")]
    with hal.open_camera(f"mcap://{path}") as cam:
        frames = list(cam)
    assert [f.timestamp for f in frames] == pytest.approx(stamps, abs=1e-9)
    assert all(f.image.shape == (480, 640, 3) and f.depth is None for f in frames)
    assert [f.index for f in frames] == sorted(f.index for f in frames)


@pytest.mark.slow
def test_replaying_a_pick_run_on_a_fake_arm_makes_the_same_decisions(pick_run, tmp_path):
    path, summary, log = pick_run
    r = invoke("replay", path, "--log", tmp_path / "replay.jsonl")
    assert r.exit_code == 0, r.output
    out = json.loads(r.stdout)
    assert out["placed"] == summary["placed"] == 3 and out["ok"] and out["ended"] == "cycle"
    assert out["recorded"]["placed"] == 3
    again = events(tmp_path / "replay.jsonl")

    def path_of(evs):
        return [(e["from"], e["to"], e["trigger"]) for e in evs if e["kind"] == "transition"]

    assert path_of(again) == path_of(log)
    plan = [e["data"]["plan"] for e in again if e["trigger"] == "plan"]
    want = [e["data"]["plan"] for e in log if e["trigger"] == "plan"]
    assert [[s["brick"] for s in p["steps"]] for p in plan] == \
        [[s["brick"] for s in p["steps"]] for p in want]
    for p, w in zip(plan[0]["steps"], want[0]["steps"]):
        assert np.allclose(p["target"], w["target"], atol=1.0)  # JPEG frames: within 1 mm


@pytest.mark.slow
def test_a_track_recording_replays_to_the_same_grasp(track_run, tmp_path):
    path, summary, log = track_run
    ch = channels(path)
    assert ch["/camera/depth"][0] == "foxglove.RawImage"
    assert ch["/camera/depth"][1] == ch["/camera/image"][1]
    _, depth = decoded(path, "/camera/depth")[0]
    assert depth.encoding == "16UC1" and depth.step == 2 * depth.width
    tfs = decoded(path, "/tf")
    frames = {tf.child_frame_id for _, m in tfs for tf in m.transforms}
    assert {"tool", "camera", "tag_0"} <= frames
    rec = read_run(path)
    start = rec.value("arm_start_joints")
    assert len(start) == 6
    r = invoke("replay", path, "--log", tmp_path / "replay.jsonl")
    assert r.exit_code == 0, r.output
    out = json.loads(r.stdout)
    assert out["placed"] == summary["placed"] == 1
    # PNG frames and the same fake DOFBOT: the very same grasp, at the same time
    assert out["target"] == summary["target"]
    again = events(tmp_path / "replay.jsonl")
    assert [(e["time"], e["to"]) for e in again if e["kind"] == "transition"] == \
        [(e["time"], e["to"]) for e in log if e["kind"] == "transition"]


# -- refusals, faults, Ctrl-C ---------------------------------------------------------------
def test_the_record_path_may_not_be_an_input(tmp_path):
    table = ROOT / "armsm" / "scenes" / "table.calibration.yaml"
    before = table.read_bytes()
    r = invoke("pick", "--go", "--table", table, "--hal", "fake://", "--camera",
               "sim://armsm/scenes/table.yaml", "--record", table)
    assert r.exit_code == 2
    assert "--record" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert table.read_bytes() == before


def test_replay_refuses_what_it_cannot_replay(tmp_path):
    bad = tmp_path / "bad.mcap"
    bad.write_text("not mcap")
    r = invoke("replay", bad)
    assert r.exit_code == 1 and "not a readable MCAP file" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
    r = invoke("replay", tmp_path / "missing.mcap")
    assert r.exit_code == 1 and "no such file" in r.stderr


def test_a_run_that_stops_on_a_fault_still_leaves_a_complete_file(tmp_path):
    """The arm stops answering mid-run: the machine stops, the recorder closes in the end and
    the file has its summary, the last frames and the stop logged as a warning."""
    from foxglove_schemas_protobuf.Log_pb2 import Log

    from armsm.pick import PickAndPlace
    from armsm.run import run
    from armsm.sim import BUNDLED_SCENE, calibrate_world
    from cli.status import chain
    from hal.simworld import world_from_file

    world = world_from_file(BUNDLED_SCENE)
    table = calibrate_world(world)
    machine = PickAndPlace(world.arm, table, clock=world.arm.clock)
    out = tmp_path / "fault.mcap"
    rec = McapRecorder(out, machine, kind="pick", arm=world.arm, table=table, image_fps=1.0)

    def pull_the_plug(m, frame):
        if m.state == "executing_grip":
            world.arm.disconnect()

    try:
        machine.semaphore("green")
        result = run(machine, world.camera, until="cycle", max_time=30,
                     on_step=chain(rec.on_step, pull_the_plug))
    finally:
        rec.close()
    assert result.state == "stopped" and result.faults
    assert not Path(str(out) + ".part").exists()
    logs = [m for _, m in decoded(out, "/log")]
    assert logs[-1].level == Log.WARNING and "-> stopped" in logs[-1].message
    assert channels(out)["/camera/image"][1] >= 5


@pytest.mark.slow
def test_ctrl_c_leaves_a_complete_file_and_a_killed_run_a_readable_part(tmp_path):
    def start(out, *extra, size=0):
        p = subprocess.Popen([sys.executable, "-m", "cli.main", "pick", "--go", "--record",
                              str(out), *extra], cwd=ROOT, stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True)
        part = Path(str(out) + ".part")
        deadline = time.monotonic() + 60
        while not (part.exists() and part.stat().st_size > size):
            assert p.poll() is None and time.monotonic() < deadline, p.communicate()
            time.sleep(0.02)
        return p, part

    out = tmp_path / "int.mcap"
    p, part = start(out)
    time.sleep(0.5)  # into the run loop
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=60)
    assert p.returncode == 130, err
    assert out.exists() and not part.exists()
    assert channels(out)["/camera/image"][1] > 0
    assert "interrupted" in read_run(out).transitions()[-1][4]

    killed = tmp_path / "kill.mcap"  # raw frames: a chunk reaches the disk every frame or two
    p, part = start(killed, "--record-images", "raw", size=1_000_000)
    p.send_signal(signal.SIGKILL)
    p.communicate(timeout=60)
    assert not killed.exists() and part.exists()
    assert read_run(part).machine == "pick"  # the metadata is written first
    with McapCamera(part) as cam:
        assert len(list(cam)) > 0
