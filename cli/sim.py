"""``armsm sim dobot``: run the protocol-level Dobot simulator so the real drivers (and the other
``armsm`` commands) can be tried without an arm."""

from __future__ import annotations

import time

import click

from cli.options import PORT, Finite


@click.group()
def sim() -> None:
    """Device simulators."""


@sim.command()
@click.option("--udp", "udp_port", type=PORT, default=None, metavar="PORT",
              help="Serve on UDP 127.0.0.1:PORT (the WiFi module's protocol).")
@click.option("--tcp", "tcp_port", type=PORT, default=None, metavar="PORT",
              help="Serve on TCP 127.0.0.1:PORT (open with dobot+serial://socket://...).")
@click.option("--pty", "use_pty", is_flag=True, help="Serve on a pseudo-terminal (serial).")
@click.option("--loss", type=Finite(0, 0.9), default=0.0, show_default=True,
              help="Probability of losing each request and each reply.")
@click.option("--time-scale", type=Finite(min=0.01, max=1e6), default=1.0, show_default=True,
              help="Run motions this many times faster than a real arm.")
@click.option("--seconds", type=Finite(min=0), default=None,
              help="Stop after this long (default: Ctrl-C).")
def dobot(udp_port: int | None, tcp_port: int | None, use_pty: bool, loss: float,
          time_scale: float, seconds: float | None) -> None:
    """Serve a simulated Dobot Magician on loopback; print the URIs to open it with."""
    from hal.dobot.simulator import DobotDevice, LinkFaults, PtyServer, TcpServer, UdpServer

    if udp_port is None and tcp_port is None and not use_pty:
        udp_port = 8899
    device = DobotDevice(time_scale=time_scale)
    faults = LinkFaults(request_loss=loss, reply_loss=loss, seed=int(time.time()))
    servers = []
    try:
        if udp_port is not None:
            srv = UdpServer(device, faults, port=udp_port).start()
            servers.append(srv)
            click.echo(f"dobot+udp://127.0.0.1:{srv.address[1]}")
        if tcp_port is not None:
            srv = TcpServer(device, faults, port=tcp_port).start()
            servers.append(srv)
            click.echo(f"dobot+serial://socket://127.0.0.1:{srv.address[1]}")
        if use_pty:
            srv = PtyServer(device, faults).start()
            servers.append(srv)
            click.echo(f"dobot+serial://{srv.port}")
        end = None if seconds is None else time.monotonic() + seconds
        try:
            while end is None or time.monotonic() < end:
                time.sleep(0.1)
        except KeyboardInterrupt:
            pass
    finally:
        for srv in servers:
            srv.close()


@sim.command("table")
@click.option("--scene", "scene_path", default=None, metavar="FILE",
              help="Scene file (default: the bundled seed table, armsm/scenes/table.yaml).")
@click.option("-o", "--output", "out", required=True, type=click.Path(dir_okay=False),
              help="Table calibration file to write (atomically).")
def table(scene_path: str | None, out: str) -> None:
    """Calibrate the simulator's table as `armsm calibrate table` would (the scene's tags are
    the layout, the simulated camera's intrinsics are known) and write the calibration."""
    from armsm.sim import BUNDLED_SCENE, calibrate_world
    from calib.table import save_table
    from hal.simworld import world_from_file

    cal = calibrate_world(world_from_file(scene_path or BUNDLED_SCENE))
    save_table(out, cal)
    click.echo(f"wrote {out} ({cal.method}, residual max {cal.max_residual_mm:.2f} mm)",
               err=True)
