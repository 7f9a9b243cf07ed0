"""``armsm carrier``: the seed's robotic car as its own process on the bus."""

from __future__ import annotations

import click

from cli.bus import DEFAULT_BUS
from cli.options import POSITIVE, Finite, to_json


@click.command()
@click.option("--bus", "uri", default=DEFAULT_BUS, show_default=True, metavar="URI",
              help="Bus URI (inproc://CELL or zenoh://CELL?listen=...&connect=...).")
@click.option("--scene", "scene_path", default=None, metavar="FILE",
              help="Scene file whose bricks are the cargo (default: the bundled seed table).")
@click.option("--no-deliver", is_flag=True,
              help="Send no deliver command (a real car: its bricks are there when it arrives); "
                   "turn green on arrival.")
@click.option("--wait-arm", type=Finite(min=0), default=30.0, show_default=True, metavar="S",
              help="Give up when no arm is present after this long.")
@click.option("--max-time", type=POSITIVE, default=900.0, show_default=True, metavar="S",
              help="Give up after this long (wall seconds).")
def carrier(uri: str, scene_path: str | None, no_deliver: bool, wait_arm: float,
            max_time: float) -> None:
    """Deliver bricks, turn the semaphore green, wait for the arm, turn it red and leave."""
    from armsm.bus import open_bus
    from armsm.carrier import Carrier, cargo_from_scene, describe
    from armsm.sim import BUNDLED_SCENE

    if no_deliver and scene_path is not None:
        raise click.UsageError("--no-deliver sends no cargo: drop --scene")
    cargo = None if no_deliver else cargo_from_scene(scene_path or BUNDLED_SCENE)
    with open_bus(uri, role="carrier") as b:
        c = Carrier(b, cargo, wait_arm_s=wait_arm, job_s=max_time,
                    on_phase=lambda p, r: click.echo(f"carrier: {p} ({r})", err=True))
        phase = c.run(max_time)
        click.echo(to_json(describe(c)))
    if phase != "gone":
        raise click.exceptions.Exit(1)
