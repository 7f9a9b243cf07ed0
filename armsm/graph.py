"""Diagrams of a machine's tables: Mermaid ``stateDiagram-v2`` (no graphviz needed) and dot.

Rendered straight from ``STATES`` and ``TRANSITIONS``, so the picture is the declaration; with a
``current`` state name the active state (and its parents) are highlighted.
"""

from __future__ import annotations

from typing import Any

from armsm.tables import SEP, TABLES, MachineTable

#: what a diagram is drawn from: an ``armsm.tables.MachineTable`` or a machine class (the
#: same attributes: ``NAME``, ``INITIAL``, ``STATES``, ``TRANSITIONS``, ``COMMON_TRANSITIONS``)
Tables = Any


def _transitions(cls: Tables) -> list[tuple[str, str, str]]:
    out = []
    for t in list(cls.TRANSITIONS) + list(cls.COMMON_TRANSITIONS):
        if isinstance(t, dict):
            trig, src, dst = t["trigger"], t["source"], t["dest"]
        else:
            trig, src, dst = t[0], t[1], t[2]
        for s in (src if isinstance(src, list) else [src]):
            out.append((trig, s, dst))
    return out


def _compounds(cls: Tables) -> dict[str, dict]:
    """Full name -> declaration of every state that has children."""
    out: dict[str, dict] = {}

    def walk(items: list, prefix: str) -> None:
        for s in items:
            if isinstance(s, dict) and s.get("children"):
                out[prefix + s["name"]] = s
                walk(s["children"], prefix + s["name"] + SEP)

    walk(cls.STATES, "")
    return out


def _first(decl: dict) -> str:
    first = decl["children"][0]
    return decl.get("initial") or (first if isinstance(first, str) else first["name"])


def _leaf(cls: Tables, name: str) -> str:
    """The leaf a transition to ``name`` ends in (a compound state's initial child)."""
    comp = _compounds(cls)
    while name in comp:
        name = name + SEP + _first(comp[name])
    return name


def _mid(name: str) -> str:
    return name.replace(SEP, "__")


def mermaid(cls: Tables, current: str | None = None) -> str:
    """A Mermaid state diagram of ``cls`` (``*`` sources drawn from a note-like pseudo state)."""
    lines = ["stateDiagram-v2", f"    [*] --> {_mid(cls.INITIAL)}"]

    def walk(items: list, prefix: str, indent: str) -> None:
        for s in items:
            name = s if isinstance(s, str) else s["name"]
            full = prefix + name
            if isinstance(s, dict) and s.get("children"):
                lines.append(f"{indent}state {_mid(full)} {{")
                lines.append(f"{indent}    [*] --> {_mid(full + SEP + _first(s))}")
                walk(s["children"], full + SEP, indent + "    ")
                lines.append(f"{indent}}}")
            else:
                lines.append(f"{indent}{_mid(full)}: {name}")

    walk(cls.STATES, "", "    ")
    for trig, src, dst in _transitions(cls):
        if src == "*":
            lines.append(f"    any --> {_mid(dst)}: {trig}")
        else:
            lines.append(f"    {_mid(src)} --> {_mid(dst)}: {trig}")
    if any(src == "*" for _, src, _ in _transitions(cls)):
        lines.append("    any: (any state)")
    if current:
        lines.append("    classDef active fill:#f96,stroke:#333,stroke-width:2px")
        parts = current.split(SEP)
        for i in range(1, len(parts) + 1):
            lines.append(f"    class {_mid(SEP.join(parts[:i]))} active")
    return "\n".join(lines) + "\n"


def dot(cls: Tables, current: str | None = None) -> str:
    """A graphviz dot digraph of ``cls``, nested states as clusters."""
    lines = [f"digraph {getattr(cls, 'CLASS', '') or cls.__name__} {{", "    compound=true;",
             "    node [shape=box, style=rounded];",
             f'    start [shape=point]; start -> "{_leaf(cls, cls.INITIAL)}";']
    active = set()
    if current:
        parts = current.split(SEP)
        active = {SEP.join(parts[:i]) for i in range(1, len(parts) + 1)}

    def walk(items: list, prefix: str, indent: str) -> None:
        for s in items:
            name = s if isinstance(s, str) else s["name"]
            full = prefix + name
            if isinstance(s, dict) and s.get("children"):
                lines.append(f'{indent}subgraph "cluster_{full}" {{ label="{name}"; '
                             f'id="state:{full}";')
                walk(s["children"], full + SEP, indent + "    ")
                lines.append(f"{indent}}}")
            else:
                style = ', style="rounded,filled", fillcolor="#ff9966"' if full in active else ""
                lines.append(f'{indent}"{full}" [label="{name}", id="state:{full}"{style}];')

    walk(cls.STATES, "", "    ")
    for trig, src, dst in _transitions(cls):
        s = "any" if src == "*" else _leaf(cls, src)
        lines.append(f'    "{s}" -> "{_leaf(cls, dst)}" [label="{trig}", '
                     f'id="edge:{s}:{trig}"];')
    lines.append("}")
    return "\n".join(lines) + "\n"


class GraphvizMissing(RuntimeError):
    """Graphviz's ``dot`` program, which lays out the pictures, is not installed."""


#: the picture formats ``render`` makes (Graphviz output formats)
PICTURES = ("svg", "png")


def render(cls: Tables, fmt: str = "svg", current: str | None = None,
           timeout_s: float = 20.0) -> bytes:
    """The diagram of ``cls`` as a picture (``fmt``: ``svg`` or ``png``), laid out by Graphviz's
    ``dot`` from ``dot(cls, current)``. In the SVG every state is a group with the id
    ``state:<full name>`` (compound states too) and every transition an edge with the id
    ``edge:<source leaf>:<trigger>`` (``any`` for transitions from every state), so a page can
    highlight them. Raises ``GraphvizMissing`` without ``dot``."""
    import shutil
    import subprocess

    if fmt not in PICTURES:
        raise ValueError(f"picture format must be one of {', '.join(PICTURES)}, not {fmt!r}")
    exe = shutil.which("dot")
    if exe is None:
        raise GraphvizMissing("Graphviz's dot is not installed (Debian/Ubuntu: apt-get install "
                              "graphviz; macOS: brew install graphviz)")
    done = subprocess.run([exe, f"-T{fmt}"], input=dot(cls, current).encode(),
                          capture_output=True, timeout=timeout_s, check=False)
    if done.returncode != 0:
        raise RuntimeError(f"dot failed: {done.stderr.decode(errors='replace').strip()}")
    return done.stdout


def table_of(name: str | None) -> MachineTable | None:
    """The tables of the machine named ``name`` (``MachineBase.NAME``; None when unknown),
    from ``armsm.tables``: drawing them loads no machine."""
    return TABLES.get(name or "")
