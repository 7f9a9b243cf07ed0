"""``armsm bus``: watch and poke a work cell's bus (see ``armsm.bus``)."""

from __future__ import annotations

import time

import click

from cli.options import Finite, lower_priority, priority_option, to_json

DEFAULT_BUS = "zenoh://cell"


@click.group()
def bus() -> None:
    """Watch and poke the bus between arms, cameras, the carrier and the operator."""


@bus.command()
@click.argument("topic", required=False, default="*")
@click.option("--bus", "uri", default=DEFAULT_BUS, show_default=True, metavar="URI",
              help="Bus URI (inproc://CELL, zenoh://CELL, zenoh://CELL?connect=tcp/HOST:7447).")
@click.option("--count", type=click.IntRange(min=0), default=0, metavar="N",
              help="Stop after N messages (0: never).")
@click.option("--timeout", type=Finite(min=0), default=0.0, metavar="S",
              help="Stop after S seconds (0: never).")
@click.option("--presence/--no-presence", default=True, show_default=True,
              help="Also print peers appearing and leaving.")
@priority_option("idle")
def echo(topic: str, uri: str, count: int, timeout: float, presence: bool, priority: str) -> None:
    """Print the messages on TOPIC (default: all) as JSON lines: first who is present and
    their last state and semaphore (marked "recalled"), then what arrives."""
    from armsm.bus import RETAINED, Message, open_bus

    lower_priority(priority)

    b = open_bus(uri, role="operator")
    n, end = 0, time.monotonic() + timeout if timeout > 0 else None
    try:
        b.subscribe(topic)
        if presence:
            b.watch_presence()
        for item in b.poll(0.3 if presence else 0.0):  # those present now (zenoh: history)
            _print(item)
        recalled = [m for m in b.recall(timeout=1.0)
                    if topic == "*" or m.topic == topic] if topic in ("*", *RETAINED) else []
        for m in recalled:
            _print(m, recalled=True)
        while (count <= 0 or n < count) and (end is None or time.monotonic() < end):
            for item in b.poll(0.1):
                _print(item)
                n += isinstance(item, Message)
                if 0 < count <= n:
                    break
    except KeyboardInterrupt:
        pass
    finally:
        b.close()


def _print(item, recalled: bool = False) -> None:
    from armsm.bus import Message

    if isinstance(item, Message):
        doc = {"topic": item.topic, "seq": item.seq, "t": item.t, "sender": item.sender,
               "body": item.body}
        if recalled:
            doc["recalled"] = True
    else:
        doc = {"presence": item.role, "sender": item.sender, "alive": item.alive}
    click.echo(to_json(doc))


@bus.command()
@click.argument("color", type=click.Choice(["green", "red"]))
@click.option("--bus", "uri", default=DEFAULT_BUS, show_default=True, metavar="URI")
@click.option("--reason", default="operator", show_default=True)
@click.option("--wait", type=Finite(min=0), default=3.0, show_default=True,
              metavar="S", help="How long to wait for an arm to be present, and for it to "
                                "acknowledge the colour.")
@click.option("--no-wait", is_flag=True,
              help="Send without waiting for an arm (exit 0 even when none is listening).")
def semaphore(color: str, uri: str, reason: str, wait: float, no_wait: bool) -> None:
    """Publish one semaphore colour (as an operator). Waits for an arm to be present and to
    acknowledge it (its state names this message) and says what the arm does; exits 6 when
    no arm is listening or none acknowledged (unless --no-wait)."""
    from armsm.bus import Message, Presence, open_bus

    with open_bus(uri, role="operator") as b:
        b.announce()  # the arm takes a semaphore only from a sender present as an operator
        b.subscribe("state")
        b.watch_presence()
        arms: set[str] = set()
        end = time.monotonic() + (0.5 if no_wait else wait)
        while not arms and time.monotonic() < end:
            for item in b.poll(0.05):
                if isinstance(item, Presence) and item.role == "arm" and item.alive:
                    arms.add(item.sender)
        seq = b.publish("semaphore", {"color": color, "reason": reason})
        if no_wait:
            time.sleep(0.2)  # let it leave before the session closes
            return
        if not arms:
            click.echo(f"armsm: bus semaphore: no arm is listening on {uri} (waited "
                       f"{wait:g} s); sent {color} anyway", err=True)
            raise click.exceptions.Exit(6)
        end = time.monotonic() + wait
        while time.monotonic() < end:
            for item in b.poll(0.05):
                last = item.body.get("last_semaphore") if isinstance(item, Message) else None
                if isinstance(last, dict) and last.get("sender") == b.sender and \
                        last.get("seq") == seq:
                    why = item.body.get("why") or ""
                    click.echo(f"{item.sender}: {color} received; now {item.body.get('state')}"
                               + (f" ({why})" if why else ""), err=True)
                    return
        click.echo(f"armsm: bus semaphore: {len(arms)} arm(s) present but none acknowledged "
                   f"{color} within {wait:g} s", err=True)
        raise click.exceptions.Exit(6)


@bus.command()
@click.option("--listen", "endpoints", multiple=True, default=("tcp/0.0.0.0:7447",),
              show_default=True, metavar="ENDPOINT",
              help="Where the router listens (repeat for several).")
@click.option("--seconds", type=Finite(min=0), default=0.0,
              help="Stop after this long (0: at Ctrl-C).")
@click.option("--tls", "tls_dir", metavar="DIR",
              help="The cell's credentials for the router (ca.pem, router.pem, router.key, "
                   "from 'armsm bus keys'): mutual TLS, and the cell's access control on all "
                   "it passes on. Needs --cell.")
@click.option("--cell", metavar="CELL", help="With --tls: the cell's name (as in its URI).")
def router(endpoints: tuple[str, ...], seconds: float, tls_dir: str | None,
           cell: str | None) -> None:
    """Run a zenoh router for cells that span several machines: every process there opens
    zenoh://CELL?connect=tcp/THIS_HOST:7447 (with --tls: ...&tls=DIR as well)."""
    from armsm.bus.zenoh_bus import open_router

    if tls_dir is None and cell is not None:
        raise click.UsageError("--cell is for a router with credentials (--tls DIR)")
    session = open_router(list(endpoints), tls_dir, cell)
    click.echo(f"router: listening on {', '.join(endpoints)}"
               + (f" (mutual TLS, cell {cell})" if tls_dir else ""), err=True)
    try:
        end = time.monotonic() + seconds if seconds else None
        while end is None or time.monotonic() < end:
            time.sleep(0.2)
    except KeyboardInterrupt:
        pass
    finally:
        session.close()


@bus.command()
@click.option("--cell", required=True, metavar="CELL", help="The cell's name (as in its URI).")
@click.option("-o", "--out", "folder", required=True, metavar="DIR",
              type=click.Path(file_okay=False), help="Where to write the credentials.")
@click.option("--roles", default="arm,camera,carrier,operator,router", show_default=True,
              metavar="R,R...", help="A certificate and key for each of these roles "
                                     "(router: for 'armsm bus router --tls').")
@click.option("--days", type=click.IntRange(1, 36500), default=3650, show_default=True,
              help="How long the certificates are valid.")
@click.option("--force", is_flag=True, help="Replace credentials that are there already.")
def keys(cell: str, folder: str, roles: str, days: int, force: bool) -> None:
    """Make a cell's credentials: a cell CA (ca.pem, ca.key) and, per role, a certificate
    whose common name is the role (ROLE.pem) and its private key (ROLE.key, mode 0600). A
    process then opens zenoh://CELL?tls=DIR (DIR: ca.pem and its role's two files): mutual TLS
    on every link, and only the roles allowed may send each topic (needs
    pip install 'armsm[secure]')."""
    from armsm.bus.security import copy_plan, make_keys

    names = [r.strip() for r in roles.split(",") if r.strip()]
    written = make_keys(cell, folder, names, force=force, days=days)
    click.echo(f"wrote {len(written)} files of cell {cell} to {folder}:", err=True)
    for line in copy_plan(cell, folder, names):
        click.echo(line)
