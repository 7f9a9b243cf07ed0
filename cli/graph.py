"""``armsm graph``: diagrams of the state machines (Mermaid needs no graphviz)."""

from __future__ import annotations

import click


def machines() -> dict:
    from armsm.pick import PickAndPlace

    found = {"pick": PickAndPlace}
    try:
        from armsm.track import TrackAndGrasp

        found["track"] = TrackAndGrasp
    except ImportError:  # pragma: no cover - the track machine lands separately
        pass
    return found


@click.command()
@click.argument("machine", type=click.Choice(["pick", "track"]))
@click.option("--format", "fmt", type=click.Choice(["mermaid", "dot"]), default="mermaid",
              show_default=True)
@click.option("--state", default=None, help="Highlight this (nested) state, e.g. executing_move.")
def graph(machine: str, fmt: str, state: str | None) -> None:
    """Print the diagram of MACHINE, drawn from its state and transition tables."""
    from armsm.graph import dot, mermaid

    found = machines()
    if machine not in found:
        raise click.UsageError(f"the {machine!r} machine is not available in this version")
    cls = found[machine]
    if state is not None and state not in cls.state_names():
        raise click.BadParameter(f"{state!r} is not a state of {machine} "
                                 f"({', '.join(cls.state_names())})", param_hint="--state")
    click.echo((mermaid if fmt == "mermaid" else dot)(cls, state), nl=False)
