"""``armsm bus``: watch and poke a work cell's bus (see ``armsm.bus``)."""

from __future__ import annotations

import json
import time

import click

DEFAULT_BUS = "zenoh://cell"


@click.group()
def bus() -> None:
    """Watch and poke the bus between arms, cameras, the carrier and the operator."""


@bus.command()
@click.argument("topic", required=False, default="*")
@click.option("--bus", "uri", default=DEFAULT_BUS, show_default=True, metavar="URI",
              help="Bus URI (inproc://CELL or zenoh://CELL?listen=...&connect=...).")
@click.option("--count", type=int, default=0, metavar="N", help="Stop after N messages.")
@click.option("--timeout", type=float, default=0.0, metavar="S",
              help="Stop after S seconds (0: never).")
@click.option("--presence/--no-presence", default=True, show_default=True,
              help="Also print peers appearing and leaving.")
def echo(topic: str, uri: str, count: int, timeout: float, presence: bool) -> None:
    """Print the messages on TOPIC (default: all) as JSON lines."""
    from armsm.bus import Message, open_bus

    b = open_bus(uri, role="operator")
    try:
        b.subscribe(topic)
        if presence:
            b.watch_presence()
        n, end = 0, time.monotonic() + timeout if timeout > 0 else None
        while (count <= 0 or n < count) and (end is None or time.monotonic() < end):
            for item in b.poll(0.1):
                if isinstance(item, Message):
                    click.echo(json.dumps({"topic": item.topic, "seq": item.seq, "t": item.t,
                                           "sender": item.sender, "body": item.body}))
                    n += 1
                else:
                    click.echo(json.dumps({"presence": item.role, "sender": item.sender,
                                           "alive": item.alive}))
                if 0 < count <= n:
                    break
    except KeyboardInterrupt:
        pass
    finally:
        b.close()


@bus.command()
@click.argument("color", type=click.Choice(["green", "red"]))
@click.option("--bus", "uri", default=DEFAULT_BUS, show_default=True, metavar="URI")
@click.option("--reason", default="operator", show_default=True)
@click.option("--wait", type=float, default=1.0, show_default=True, metavar="S",
              help="Seconds to let the peers connect before and after sending.")
def semaphore(color: str, uri: str, reason: str, wait: float) -> None:
    """Publish one semaphore colour (as an operator)."""
    from armsm.bus import open_bus

    with open_bus(uri, role="operator") as b:
        time.sleep(wait)
        b.publish("semaphore", {"color": color, "reason": reason})
        time.sleep(wait)
