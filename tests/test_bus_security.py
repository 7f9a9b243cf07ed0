"""No stranger moves the arm: the cell's credentials (``armsm bus keys``), mutual TLS and zenoh's
access control per role on a cell opened with ``tls=DIR``, and the machines' own allow-list on
any bus. Credentials are made per test session in tmp folders; every zenoh session and process
is on loopback, on free ports."""

from __future__ import annotations

import importlib.util
import json
import logging
import os
import socket
import stat
import subprocess
import sys
import time
from pathlib import Path

import pytest

import hal
from armsm.bus import BusError, Message, encode, open_bus
from armsm.bus.link import DetectionFeed, MachineLink
from armsm.bus.security import (
    SENDERS,
    access_control,
    check_credentials,
    make_keys,
    may_send,
    tls_endpoints,
)
from armsm.pick import PickAndPlace
from hal.clock import ManualClock
from tests.helpers import inproc_cell, invoke, raw

pytest.importorskip("cryptography", reason="cryptography is not installed (armsm[secure])")
needs_zenoh = pytest.mark.skipif(importlib.util.find_spec("zenoh") is None,
                                 reason="eclipse-zenoh is not installed (armsm[zenoh])")

ROOT = Path(__file__).resolve().parents[1]
CELL = "sec"


@pytest.fixture(scope="module")
def creds(tmp_path_factory):
    """(the cell's credentials folder, another CA's folder for a cell of the same name)."""
    base = tmp_path_factory.mktemp("creds")
    make_keys(CELL, base / "cell")
    make_keys(CELL, base / "stranger")
    return base / "cell", base / "stranger"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_listening(port: int, timeout: float = 10.0) -> None:
    end = time.monotonic() + timeout
    while True:
        try:
            socket.create_connection(("127.0.0.1", port), timeout=0.5).close()
            return
        except OSError:
            assert time.monotonic() < end, f"nothing listens on {port}"
            time.sleep(0.05)


def machine():
    """A pick machine on a fake arm (no table: it only has to leave ``waiting`` on a green)."""
    clock = ManualClock()
    arm = hal.open_arm("fake://", clock=clock)
    return PickAndPlace(arm, None, clock=clock), arm


def moved(m, arm) -> bool:
    """Whether the machine left waiting or the arm was sent a motion."""
    motions = [c for c in arm.commands if c.name not in ("pose", "alarms", "info")]
    return m.state != "waiting" or bool(m.log.reasons("green")) or bool(motions)


def refusals(m) -> list:
    return [e for e in m.log.events if e.kind == "decision" and e.trigger == "refused"]


# -- credentials ---------------------------------------------------------------------------------
def test_keys_command_writes_a_ca_and_role_certificates_and_refuses_to_overwrite(tmp_path):
    from cryptography import x509
    from cryptography.x509.oid import NameOID

    out = tmp_path / "keys"
    res = invoke("bus", "keys", "--cell", "cell7", "-o", out, "--roles", "arm,camera")
    assert res.exit_code == 0, res.output
    assert "arm:" in res.stdout and "ca.key" in res.stdout  # what to copy where
    names = sorted(p.name for p in out.iterdir())
    assert names == ["arm.key", "arm.pem", "ca.key", "ca.pem", "camera.key", "camera.pem"]
    for p in out.iterdir():
        mode = stat.S_IMODE(p.stat().st_mode)
        assert mode == 0o600 if p.suffix == ".key" else not mode & 0o022, (p.name, oct(mode))
    assert stat.S_IMODE(out.stat().st_mode) == 0o700
    ca = x509.load_pem_x509_certificate((out / "ca.pem").read_bytes())
    assert ca.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
    for role in ("arm", "camera"):
        cert = x509.load_pem_x509_certificate((out / f"{role}.pem").read_bytes())
        assert cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value == role
        cert.verify_directly_issued_by(ca)  # raises when not
        assert check_credentials(out, role, "cell7").cert == out / f"{role}.pem"
    before = (out / "ca.pem").read_bytes()
    again = invoke("bus", "keys", "--cell", "cell7", "-o", out)
    assert again.exit_code == 1 and "exists" in again.stderr
    assert len(again.stderr.strip().splitlines()) == 1
    assert (out / "ca.pem").read_bytes() == before and not (out / "carrier.pem").exists()
    forced = invoke("bus", "keys", "--cell", "cell7", "-o", out, "--roles", "arm", "--force")
    assert forced.exit_code == 0, forced.output
    assert (out / "ca.pem").read_bytes() != before
    assert stat.S_IMODE((out / "arm.key").stat().st_mode) == 0o600
    assert [p.name for p in out.iterdir() if p.name.startswith(".")] == []  # no temp files


def _break(folder: Path, how: str, stranger: Path) -> None:
    if how == "missing key":
        (folder / "operator.key").unlink()
    elif how == "unreadable":
        (folder / "operator.pem").unlink()
        (folder / "operator.pem").mkdir()  # unreadable as a file, even by root
    elif how == "not PEM":
        (folder / "ca.pem").write_text("hello\n")
    elif how == "another role's certificate":
        (folder / "operator.pem").write_bytes((folder / "camera.pem").read_bytes())
    elif how == "another role's key":
        (folder / "operator.key").write_bytes((folder / "camera.key").read_bytes())
    elif how == "another CA's certificate":
        (folder / "operator.pem").write_bytes((stranger / "operator.pem").read_bytes())


@needs_zenoh
@pytest.mark.parametrize("how, says", [
    ("missing key", "operator.key is missing"),
    ("unreadable", "cannot read"),
    ("not PEM", "ca.pem is not a PEM certificate"),
    ("another role's certificate", "operator.pem is a certificate of 'camera'"),
    ("another role's key", "operator.key is not the key of"),
    ("another CA's certificate", "operator.pem is not signed by the cell CA"),
])
def test_wrong_credentials_are_one_line_naming_the_file_and_exit_1(creds, tmp_path, how, says):
    import shutil

    folder = tmp_path / "c"
    shutil.copytree(creds[0], folder)
    _break(folder, how, creds[1])
    res = invoke("bus", "echo", "--bus", f"zenoh://{CELL}?hub=tcp/127.0.0.1:{free_port()}"
                 f"&tls={folder}", "--timeout", "1")
    assert res.exit_code == 1, res.output
    assert says in res.stderr and str(folder) in res.stderr
    assert len(res.stderr.strip().splitlines()) == 1 and "Traceback" not in res.output


def test_without_cryptography_a_cell_still_opens_and_keys_say_what_to_install(creds, tmp_path,
                                                                              monkeypatch,
                                                                              caplog):
    import shutil

    folder = tmp_path / "c"
    shutil.copytree(creds[0], folder)
    (folder / "arm.key").chmod(0o644)
    monkeypatch.setitem(sys.modules, "cryptography", None)  # import cryptography fails
    with pytest.raises(BusError, match=r"pip install 'armsm\[secure\]'"):
        make_keys(CELL, tmp_path / "new")
    assert not (tmp_path / "new").exists()
    with caplog.at_level(logging.WARNING, "armsm.bus"):
        assert check_credentials(folder, "arm", CELL).key == folder / "arm.key"
    assert "can be read by other users" in caplog.text
    (folder / "arm.pem").write_text("not a certificate\n")
    with pytest.raises(BusError, match="arm.pem is not a PEM certificate"):
        check_credentials(folder, "arm", CELL)


@needs_zenoh
@pytest.mark.slow  # a process of its own: ~0.6-0.9 s
def test_no_credentials_folder_is_one_line_and_exit_1_from_the_armsm_process():
    p = subprocess.run([sys.executable, "-m", "cli.main", "bus", "echo", "--bus",
                        "zenoh://c?tls=/nope", "--timeout", "1"], cwd=ROOT, capture_output=True,
                       text=True, timeout=30, env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert p.returncode == 1 and p.stdout == ""
    assert p.stderr.splitlines() == ["armsm: error: tls: no credentials folder /nope (make one "
                                     "with armsm bus keys)"]


@needs_zenoh
@pytest.mark.parametrize("uri, says", [
    ("zenoh://c?tls=", "tls= needs the folder"),
    ("zenoh://other?tls={cell}", "is the CA of cell 'sec', not of 'other'"),
    ("zenoh://sec?tls={cell}&listen=udp/127.0.0.1:7000", "tcp/ or tls/"),
])
def test_other_credential_mistakes_on_the_command_line(creds, uri, says):
    res = invoke("bus", "semaphore", "green", "--bus", uri.format(cell=creds[0]))
    assert res.exit_code == 1 and says in res.stderr, res.output
    assert len(res.stderr.strip().splitlines()) == 1


def test_a_cell_with_credentials_is_tls_with_the_role_table_as_access_control(creds):
    from armsm.bus.zenoh_bus import topology

    opts = {"tls": [str(creds[0])], "hub": ["tcp/127.0.0.1:7500"]}
    assert topology(opts) == ("peer", ["tls/127.0.0.1:7500", "tls/127.0.0.1:0"],
                              ["tls/127.0.0.1:7500"])
    assert topology({"tls": ["d"], "connect": ["tcp/10.0.0.2:7447"]})[1:] == (
        ["tls/0.0.0.0:0"], ["tls/10.0.0.2:7447"])
    with pytest.raises(BusError, match="tcp/ or tls/"):
        tls_endpoints(["quic/127.0.0.1:1"])
    assert may_send("carrier", "semaphore") and may_send("operator", "commands")
    assert not may_send("camera", "semaphore") and not may_send(None, "semaphore")
    assert may_send("camera", "detections") and not may_send("arm", "detections")
    acl = access_control(CELL)
    assert acl["enabled"] and acl["default_permission"] == "deny"
    rules = {r["id"]: r for r in acl["rules"]}
    assert rules["send-camera"]["key_exprs"] == [f"armsm/{CELL}/detections",
                                                 f"armsm/{CELL}/retained/*/detections"]
    assert rules["alive-arm"]["key_exprs"] == [f"armsm/{CELL}/alive/arm/**"]
    assert all(r["flows"] == ["ingress"] for r in acl["rules"] if r["id"] != "egress")
    assert {s["id"]: s.get("cert_common_names") for s in acl["subjects"]}["role-arm"] == ["arm"]
    assert set(SENDERS) == {"semaphore", "commands", "detections", "state", "events"}


# -- the machines' allow-list (any bus) ----------------------------------------------------------
def test_a_green_from_a_camera_is_refused_logged_once_and_the_machine_waits(caplog):
    uri = inproc_cell("sec")
    m, arm = machine()
    link = MachineLink(m, open_bus(uri, role="arm"))
    with open_bus(uri, role="camera") as cam, open_bus(uri, role="operator") as op, \
            open_bus(uri, role="operator") as watch:
        watch.subscribe("events")
        cam.announce()
        with caplog.at_level(logging.WARNING, "armsm.bus"):
            for _ in range(3):
                cam.publish("semaphore", {"color": "green", "reason": "a camera"})
                cam.publish("commands", {"cmd": "stop", "reason": "a camera"})
                link.pump()
            op.publish("semaphore", {"color": "green"})  # not announced (yet)
            raw(link.bus, "semaphore", encode(1, "ghost-1", {"color": "green"}))
            link.pump()
        assert not moved(m, arm) and link.wanted == "red" and link.allow.refused == 8
        assert caplog.text.count("refused semaphore from " + cam.sender) == 1
        assert caplog.text.count(cam.sender) == 1  # once per sender, whatever it sends
        got = refusals(m)
        assert [(e.data["sender"], e.data["role"]) for e in got] == [
            (cam.sender, "camera"), (op.sender, None), ("ghost-1", None)]
        assert "only operator, carrier may send it" in got[0].reason
        link.flush()
        events = [x.body for x in watch.poll() if isinstance(x, Message)]
        assert [e["data"]["sender"] for e in events if e["trigger"] == "refused"] == [
            cam.sender, op.sender, "ghost-1"]
        op.announce()  # the same operator, now present: its next green is taken
        op.publish("semaphore", {"color": "green"})
        link.pump()
        assert m.log.reasons("green") == ["semaphore green"] and m.state != "waiting"
    link.bus.close()


def test_detections_are_taken_from_cameras_only():
    uri = inproc_cell("sec")
    m, _arm = machine()
    link = MachineLink(m, open_bus(uri, role="arm"))
    feed = DetectionFeed(link.bus, link)
    with open_bus(uri, role="camera") as cam, open_bus(uri, role="carrier") as car:
        cam.announce()
        car.announce()
        car.publish("detections", {"tags": []})
        cam.publish("detections", {"tags": [{"id": 1}]})
        link.pump()
        assert feed.received == 1 and feed.sender == cam.sender and feed.allow.refused == 1
        assert [e.data["sender"] for e in refusals(m)] == [car.sender]
    link.bus.close()
    with open_bus(inproc_cell("sec"), role="arm") as b:  # no link: the sender id's role
        alone = DetectionFeed(b)
        raw(b, "detections", encode(1, "carrier-1-ab", {"tags": []}))
        raw(b, "detections", encode(1, "camera-2-cd", {"tags": []}))
        alone.update()
        assert alone.received == 1 and alone.sender == "camera-2-cd" and alone.allow.refused == 1


# -- zenoh: TLS and the access control, with real processes ----------------------------------------
SENDER = r"""
import json, sys, time
from armsm.bus import Message, Presence, open_bus
uri, role, also, seconds, stop = sys.argv[1], sys.argv[2], sys.argv[3], float(sys.argv[4]), \
    sys.argv[5] == "stop"
b = open_bus(uri, role=role)
b.subscribe("*")
b.watch_presence()
b.announce()
for r in filter(None, also.split(",")):
    b.announce(r)
topics, roles = set(), set()
end = time.monotonic() + seconds
while time.monotonic() < end:
    b.publish("semaphore", {"color": "green", "reason": role})
    if stop:
        b.publish("commands", {"cmd": "stop", "reason": role})
    for x in b.poll(0.1):
        (topics.add(x.topic) if isinstance(x, Message) else roles.add(x.role))
b.close()
print(json.dumps({"topics": sorted(topics), "roles": sorted(roles)}))
"""


def ca_only_session(ca: Path, port: int):
    """A raw zenoh session that trusts the cell's CA (``ca.pem`` is on every machine) but has
    no certificate of its own, connecting to the hub; and the list of what it hears."""
    import zenoh

    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("listen/endpoints", "[]")
    conf.insert_json5("connect/endpoints", json.dumps([f"tls/127.0.0.1:{port}"]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("transport/link/tls/root_ca_certificate", json.dumps(str(ca)))
    conf.insert_json5("transport/link/tls/verify_name_on_connect", "false")
    session, heard = zenoh.open(conf), []
    session.declare_subscriber(f"armsm/{CELL}/**", lambda s: heard.append(
        (str(s.key_expr), s.payload.to_string())))
    return session, heard


def sender(uri: str, role: str, seconds: float, also: str = "", stop: bool = True):
    """A process that announces itself as ``role`` (and ``also``), sends greens (and stops)
    every 0.1 s for ``seconds`` and says what it received."""
    return subprocess.Popen([sys.executable, "-c", SENDER, uri, role, also, str(seconds),
                             "stop" if stop else "-"], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONPATH": str(ROOT)})


def report(p: subprocess.Popen, timeout: float = 30) -> dict:
    out, err = p.communicate(timeout=timeout)
    assert p.returncode == 0 and out.strip(), err[-2000:]
    return json.loads(out.strip().splitlines()[-1])


@needs_zenoh
@pytest.mark.slow
def test_strangers_and_a_camera_cannot_turn_the_cell_green_and_the_carrier_can(creds):
    """The arm (this process, credentials of the cell), a session here that trusts the cell's
    CA but has no certificate, and, as processes: one with no credentials (plain tcp), one
    with a carrier certificate of another CA, and one with the
    cell's camera certificate that also announces itself as a carrier. None of their greens
    or stops reaches the arm's machine (the camera's are dropped by zenoh's access control:
    the machine's allow-list never sees them), the strangers receive nothing and are not
    seen; the camera is in the cell (it is seen as a camera, not as a carrier, and it receives
    the arm's state). Then a process with the cell's carrier certificate turns it green."""
    cell_dir, stranger_dir = creds
    port = free_port()
    hub = f"hub=tcp/127.0.0.1:{port}"
    uri = f"zenoh://{CELL}?{hub}&tls={cell_dir}"
    m, arm = machine()
    link = MachineLink(m, open_bus(uri, role="arm"), state_period_s=0.2)
    procs = []
    try:
        wait_listening(port)  # the arm holds the hub before any stranger can take it
        procs = [sender(f"zenoh://{CELL}?{hub}", "carrier", 3.0),
                 sender(f"zenoh://{CELL}?{hub}&tls={stranger_dir}", "carrier", 3.0),
                 sender(uri, "camera", 3.0, also="carrier")]
        ca_only, heard = ca_only_session(cell_dir / "ca.pem", port)
        end, roles = time.monotonic() + 4.0, set()
        while time.monotonic() < end:
            ca_only.put(f"armsm/{CELL}/semaphore", encode(1, "carrier-1-ab", {"color": "green"}))
            link.pump(0.05)
            roles |= set(link.peers.values())
            assert not moved(m, arm), m.state
        ca_only.close()
        # TLS with the cell's CA but no certificate of its own: nothing but its own puts
        assert {k for k, body in heard if '"carrier-1-ab"' not in body} == set()
        assert heard  # (it does hear itself: the subscriber works)
        plain, other_ca, camera = (report(p) for p in procs)
        for _ in range(5):
            link.pump(0.05)
        assert not moved(m, arm) and link.wanted == "red" and m.state == "waiting"
        assert link.allow.refused == 0  # dropped by zenoh, before the bus
        assert roles == {"camera"}  # the camera's "carrier" token was dropped too
        assert plain == other_ca == {"topics": [], "roles": []}
        assert "state" in camera["topics"] and camera["roles"] == ["arm"]
        turned_green_by_the_carrier(m, link, procs, uri)
    finally:
        stop_all(procs)
        link.bus.close()


def turned_green_by_the_carrier(m, link, procs: list, uri: str) -> None:
    """A process with the cell's carrier certificate (``uri``) turns the arm's machine green."""
    procs.append(sender(uri, "carrier", 8.0, stop=False))
    end = time.monotonic() + 8.0
    while not m.log.reasons("green") and time.monotonic() < end:
        link.pump(0.05)
    assert m.log.reasons("green") == ["semaphore green"], m.state
    assert link.green_role == "carrier"


def stop_all(procs: list) -> None:
    for p in procs:
        if p.poll() is None:
            p.kill()
        p.communicate(timeout=10)


@needs_zenoh
@pytest.mark.slow
def test_who_is_present_follows_the_certificate(creds):
    """Two sessions of the cell in one process: each sees the other's role, a token under a
    role its certificate is not is dropped, and a recall answer (the retained semaphore)
    counts only from a role that may send it."""
    port = free_port()
    uri = f"zenoh://{CELL}?hub=tcp/127.0.0.1:{port}&tls={creds[0]}"
    with open_bus(uri, role="arm") as a, open_bus(uri, role="camera") as c, \
            open_bus(uri, role="operator") as o:
        a.watch_presence()
        c.announce()
        c.announce("operator")  # not its certificate's role: dropped on arrival
        o.announce()
        c.publish("semaphore", {"color": "green", "reason": "camera"})
        o.publish("semaphore", {"color": "red", "reason": "operator"})
        seen, end = set(), time.monotonic() + 10
        while time.monotonic() < end and len(seen) < 2:
            seen |= {(x.role, x.sender) for x in a.poll(0.1) if not isinstance(x, Message)}
        time.sleep(0.3)
        seen |= {(x.role, x.sender) for x in a.poll(0.1) if not isinstance(x, Message)}
        assert seen == {("camera", c.sender), ("operator", o.sender)}
        recalled = a.recall(("semaphore",), timeout=1.0)
        assert [(r.sender, r.body["color"]) for r in recalled] == [(o.sender, "red")]


@needs_zenoh
@pytest.mark.slow
def test_a_router_with_credentials_passes_on_only_what_each_certificate_may_send(creds):
    """``armsm bus router --tls`` as a process, and every member a zenoh client of it (so all
    traffic goes through the router): the camera's greens and stops, and its token as a
    carrier, are dropped by the router's access control; a process without credentials, or
    with another CA's, is not let in (a client without its router gives up, saying so); the
    carrier's green reaches the arm through the router."""
    cell_dir, stranger_dir = creds
    port = free_port()
    router = subprocess.Popen(
        [sys.executable, "-m", "cli.main", "bus", "router", "--listen", f"tcp/127.0.0.1:{port}",
         "--tls", str(cell_dir), "--cell", CELL, "--seconds", "40"], cwd=ROOT,
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        env={**os.environ, "PYTHONPATH": str(ROOT)})
    procs = [router]
    link = None
    try:
        wait_listening(port)
        client = f"zenoh://{CELL}?mode=client&connect=tcp/127.0.0.1:{port}"
        m, arm = machine()
        link = MachineLink(m, open_bus(f"{client}&tls={cell_dir}", role="arm"),
                           state_period_s=0.2)
        procs += [sender(client, "carrier", 3.0),
                  sender(f"{client}&tls={stranger_dir}", "carrier", 3.0),
                  sender(f"{client}&tls={cell_dir}", "camera", 3.0, also="carrier")]
        end, roles = time.monotonic() + 4.0, set()
        while time.monotonic() < end:
            link.pump(0.05)
            roles |= set(link.peers.values())
            assert not moved(m, arm), m.state
        camera = report(procs[3])
        assert not moved(m, arm) and link.allow.refused == 0  # dropped by the router
        assert roles == {"camera"}
        assert "state" in camera["topics"] and camera["roles"] == ["arm"]
        for stranger in procs[1:3]:  # no TLS, or another CA's: the router lets neither in
            out, err = stranger.communicate(timeout=30)
            assert stranger.returncode != 0 and not out.strip(), (out, err[-1000:])
            assert "no zenoh router answered" in err, err[-1000:]
        turned_green_by_the_carrier(m, link, procs, f"{client}&tls={cell_dir}")
    finally:
        stop_all(procs)
        if link is not None:
            link.bus.close()


@needs_zenoh
def test_a_router_with_bad_credentials_or_no_cell_is_one_line(creds, tmp_path):
    cell_dir, _ = creds
    broken = tmp_path / "broken"
    broken.mkdir()
    for name in ("ca.pem", "arm.pem", "arm.key"):  # no router certificate
        (broken / name).write_bytes((cell_dir / name).read_bytes())
    for args, says in [(["--tls", str(broken), "--cell", CELL], "router.pem"),
                       (["--tls", str(cell_dir)], "--cell"),
                       (["--cell", CELL], "--tls")]:
        res = invoke("bus", "router", "--listen", "tcp/127.0.0.1:1", *args, "--seconds", "0.1")
        assert res.exit_code in (1, 2) and says in res.stderr, (args, res.output)
        assert len(res.stderr.strip().splitlines()) == 1, res.stderr

