"""``armsm graph``: diagrams of the state machines — Mermaid and dot source (no Graphviz
needed), or an SVG/PNG picture laid out by Graphviz's ``dot``."""

from __future__ import annotations

import click


@click.command()
@click.argument("machine", type=click.Choice(["pick", "track"]))
@click.option("--format", "fmt", type=click.Choice(["mermaid", "dot", "svg", "png"]),
              default="mermaid", show_default=True,
              help="Source (mermaid, dot) or a picture (svg, png: needs Graphviz's dot).")
@click.option("--state", default=None, help="Highlight this (nested) state, e.g. executing_move.")
@click.option("-o", "--output", "out_path", default=None, type=click.Path(dir_okay=False),
              help="Write here (written whole or not at all) instead of standard output; "
                   "a PNG needs it unless standard output is a file or pipe.")
def graph(machine: str, fmt: str, state: str | None, out_path: str | None) -> None:
    """Print the diagram of MACHINE, drawn from its state and transition tables."""
    from armsm.graph import dot, mermaid, table_of

    cls = table_of(machine)  # the machine's tables only: no machine, transitions or numpy
    if state is not None and state not in cls.state_names():
        raise click.BadParameter(f"{state!r} is not a state of {machine} "
                                 f"({', '.join(cls.state_names())})", param_hint="--state")
    if fmt in ("mermaid", "dot"):
        data = (mermaid if fmt == "mermaid" else dot)(cls, state).encode()
    else:
        from armsm.graph import GraphvizMissing, render

        try:
            data = render(cls, fmt, state)
        except GraphvizMissing as exc:
            raise click.ClickException(str(exc)) from None
    if out_path is not None:
        from hal.atomic import write_bytes_atomic

        write_bytes_atomic(out_path, data)
        return
    import sys

    out = sys.stdout.buffer
    if fmt == "png" and out.isatty():
        raise click.UsageError("a PNG is not for a terminal: give -o FILE.png or redirect")
    out.write(data)
    out.flush()
