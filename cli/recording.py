"""``--record run.mcap`` on ``armsm pick``, ``armsm track`` and ``armsm camera``: the options
and opening the recorder (``armsm.record_mcap``; ``pip install 'armsm[record]'``)."""

from __future__ import annotations

import click

from cli.options import POSITIVE, check_writable


def record_options(command):
    """Add ``--record FILE``, ``--record-images`` and ``--record-fps`` to a click command."""
    command = click.option(
        "--record-fps", type=POSITIVE, default=10.0, show_default=True, metavar="F",
        help="With --record: at most F images a second of the machine's clock, besides "
             "every frame its vision ran on (poses: 10 a second).")(command)
    command = click.option(
        "--record-images", type=click.Choice(["jpeg", "png", "raw"]), default="jpeg",
        show_default=True,
        help="With --record: colour frames as JPEG (small), PNG or raw (lossless: a replay "
             "then sees exactly what the machine saw).")(command)
    return click.option(
        "--record", "record_path", default=None, type=click.Path(dir_okay=False),
        metavar="FILE", help="Record the run as MCAP for Foxglove (frames, detections, poses, "
                             "events); armsm replay FILE plays it back.")(command)


def open_recorder(path: str | None, machine, *, kind: str, images: str, fps: float, **kw):
    """The ``armsm.record_mcap.McapRecorder`` of ``--record PATH`` (None without one); a
    missing ``mcap`` package is one line naming the extra to install."""
    if path is None:
        return None
    check_writable(path, "--record")
    try:
        from armsm.record_mcap import McapRecorder
    except ImportError as exc:
        raise ValueError(f"--record needs the MCAP packages ({exc.name}): "
                                   "pip install 'armsm[record]'") from None
    return McapRecorder(path, machine, kind=kind, image_format=images, image_fps=fps, **kw)


def read_text(path: str | None) -> str | None:
    """The text of the file ``path`` (None: none given), for a recording's metadata."""
    if path is None:
        return None
    with open(path, encoding="utf-8") as fh:
        return fh.read()
