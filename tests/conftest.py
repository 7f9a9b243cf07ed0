"""Shared fixtures: Dobot device simulators served on a real pty and a loopback UDP port (the
shared helper functions are in ``tests/helpers.py``)."""

from __future__ import annotations

import pytest

import hal
from hal.dobot.simulator import DobotDevice, LinkFaults, PtyServer, UdpServer

FAST = "timeout=0.05&retries=12"  # 0.65 s without an answer: a loaded CI machine


def serve(kind: str, device: DobotDevice, faults: LinkFaults | None = None):
    """A started server of ``kind`` (``"serial"`` or ``"udp"``) and the URI to open it with."""
    if kind == "serial":
        srv = PtyServer(device, faults).start()
        return srv, f"dobot+serial://{srv.port}?{FAST}"
    srv = UdpServer(device, faults).start()
    return srv, f"dobot+udp://127.0.0.1:{srv.address[1]}?{FAST}"


@pytest.fixture
def serve_sim():
    """The ``serve`` function, closing every server it started at the end of the test."""
    started = []

    def _serve(kind, device, faults=None):
        srv, uri = serve(kind, device, faults)
        started.append(srv)
        return srv, uri

    yield _serve
    for srv in started:
        srv.close()


@pytest.fixture(params=["serial", "udp"])
def link_kind(request) -> str:
    return request.param


@pytest.fixture
def device() -> DobotDevice:
    return DobotDevice(time_scale=25.0)


@pytest.fixture
def sim(link_kind, device):
    """(device, server, arm) over a clean link of each kind."""
    srv, uri = serve(link_kind, device)
    arm = hal.open_arm(uri)
    yield device, srv, arm
    arm.close()
    srv.close()
