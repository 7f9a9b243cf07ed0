"""Parameter types and checks the commands share: numbers that are finite and in range at parse
time (so NaN cannot switch a check off and inf cannot make a loop endless), TCP/UDP ports, and
outputs that may not be one of the command's inputs (``check_outputs``), opened only once the
inputs are loaded (``LazyOutput``)."""

from __future__ import annotations

import math
import os
from collections.abc import Iterable
from pathlib import Path
from urllib.parse import parse_qsl

import click


class Finite(click.ParamType):
    """A float that is finite (no NaN, no inf, no overflow) and within ``[min, max]``
    (``min_open`` / ``max_open``: the bound itself excluded); refused at parse time with a
    usage error (exit 2) naming the option."""

    name = "number"

    def __init__(self, min: float | None = None, max: float | None = None, *,  # noqa: A002
                 min_open: bool = False, max_open: bool = False) -> None:
        self.min, self.max, self.min_open, self.max_open = min, max, min_open, max_open

    def convert(self, value, param, ctx) -> float:
        if isinstance(value, bool):
            self.fail(f"{value!r} is not a number", param, ctx)
        try:
            v = float(value)
        except (TypeError, ValueError, OverflowError):
            self.fail(f"{value!r} is not a number", param, ctx)
        if not math.isfinite(v):
            self.fail(f"{value!r} is not a finite number", param, ctx)
        lo_bad = self.min is not None and (v <= self.min if self.min_open else v < self.min)
        hi_bad = self.max is not None and (v >= self.max if self.max_open else v > self.max)
        if lo_bad or hi_bad:
            self.fail(f"{value!r} is not in {self._range()}", param, ctx)
        return v

    def _range(self) -> str:
        lo = "(-inf" if self.min is None else ("(" if self.min_open else "[") + f"{self.min:g}"
        hi = "inf)" if self.max is None else f"{self.max:g}" + (")" if self.max_open else "]")
        return f"{lo}, {hi}"

    def __repr__(self) -> str:
        return f"Finite{self._range()}"


#: a finite number > 0 (a length, a time)
POSITIVE = Finite(min=0, min_open=True)
#: a TCP/UDP port number
PORT = click.IntRange(1, 65535)


# ---------------------------------------------------------------------------------------------
# Outputs that are not inputs
# ---------------------------------------------------------------------------------------------
def uri_paths(uri: str | None) -> list[str]:
    """The local files a device URI reads (``sim://SCENE.yaml``, ``recorded://DIR``,
    ``?calibration=FILE``...): its target and every option value that names an existing path."""
    if not uri:
        return []
    if "://" not in uri:
        return [uri]
    rest = uri.split("://", 1)[1]
    target, _, query = rest.partition("?")
    out = [target] if target else []
    out += [v for _, v in parse_qsl(query) if v and os.path.exists(v)]
    return out


def _same(a: str | os.PathLike, b: str | os.PathLike) -> bool:
    try:
        if os.path.samefile(a, b):
            return True
    except OSError:
        pass
    try:
        return Path(a).resolve() == Path(b).resolve()
    except (OSError, RuntimeError):
        return False


def check_outputs(outputs: dict[str, str | os.PathLike | None],
                  inputs: Iterable[str | os.PathLike | None]) -> None:
    """Refuse (``click.UsageError``, exit 2) an output that is the same file as an input, or as
    another output, or that lies inside an input folder (a recording): ``outputs`` maps each
    output option's name (``-o``, ``--log``) to its path (None: not given)."""
    given = [p for p in inputs if p]
    seen: list[tuple[str, str | os.PathLike]] = []
    for name, out in outputs.items():
        if not out:
            continue
        for src in given:
            if _same(out, src) or (os.path.isdir(src) and _inside(out, src)):
                raise click.UsageError(f"{name} {out} is the input {src}: refusing to "
                                       "overwrite it")
        for other, path in seen:
            if _same(out, path):
                raise click.UsageError(f"{name} {out} is also {other}")
        seen.append((name, out))


def _inside(path: str | os.PathLike, folder: str | os.PathLike) -> bool:
    try:
        return Path(folder).resolve() in Path(path).resolve().parents
    except (OSError, RuntimeError):
        return False


def check_writable(path: str | os.PathLike, name: str = "output") -> None:
    """Refuse (``click.UsageError``) an output path that is a folder or whose folder does not
    exist or cannot be written, before anything runs."""
    p = Path(path)
    if p.is_dir():
        raise click.UsageError(f"{name} {path} is a directory")
    folder = p.parent if str(p.parent) else Path(".")
    if not folder.is_dir():
        raise click.UsageError(f"{name} {path}: directory {folder} does not exist")
    if not os.access(folder, os.W_OK) or (p.exists() and not os.access(p, os.W_OK)):
        raise click.UsageError(f"{name} {path}: not writable")


class LazyOutput:
    """A text file opened (truncated) on its first write, so that an output named on the command
    line is not emptied before the inputs are read or when the command fails first."""

    def __init__(self, path: str | os.PathLike, name: str = "output") -> None:
        check_writable(path, name)
        self.path, self._fh = path, None

    def write(self, text: str) -> int:
        if self._fh is None:
            self._fh = open(self.path, "w", encoding="utf-8")  # noqa: SIM115 - closed in close
        return self._fh.write(text)

    def flush(self) -> None:
        if self._fh is not None:
            self._fh.flush()

    def close(self) -> None:
        if self._fh is not None:
            self._fh.close()


def to_json(obj: object, **kw) -> str:
    """``json.dumps`` that never prints invalid JSON: a non-finite float (NaN, inf) becomes
    ``null`` and ``allow_nan`` is off."""
    import json

    def clean(v):
        if isinstance(v, float) and not math.isfinite(v):
            return None
        if isinstance(v, dict):
            return {k: clean(x) for k, x in v.items()}
        if isinstance(v, (list, tuple)):
            return [clean(x) for x in v]
        return v

    return json.dumps(clean(obj), allow_nan=False, **kw)


def priority_option(default: str):
    """``--priority idle|low|normal`` for the commands that only watch a cell (``bus echo``:
    idle, ``view``: low, as its page's stop button must stay responsive): see
    ``lower_priority``."""
    return click.option(
        "--priority", type=click.Choice(["idle", "low", "normal"]), default=default,
        show_default=True,
        help="CPU priority of this watcher: idle runs only on CPU time the cell's machines "
             "on this computer leave (Linux SCHED_IDLE; it may fall behind in a burst), low "
             "is nice 19, normal competes with them.")


def lower_priority(kind: str) -> None:
    """Lower this process's CPU priority: ``idle`` (Linux ``SCHED_IDLE``: it runs only when
    nothing else wants the CPU, and yields at once when something does), ``low`` (nice 19),
    ``normal`` (unchanged). Only ever lowers it; without the means (another system), nothing.
    Call it before any thread starts (zenoh's, a web server's): on Linux a thread keeps the
    priority it was started with."""
    if kind == "normal":
        return
    try:
        if os.getpriority(os.PRIO_PROCESS, 0) < 19:
            os.setpriority(os.PRIO_PROCESS, 0, 19)
        if kind == "idle":
            os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
    except (OSError, AttributeError):
        pass
