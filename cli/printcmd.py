"""``armsm print``: printable calibration targets at exact scale (``vision.sheets``).

``armsm print tags 0-9 --size 40 -o tags.svg`` and ``armsm print board --board 9x6 --square 25
-o board.png``; the format follows the output's suffix (``.png`` or ``.pdf`` at ``--dpi``, or
``.svg``: vector, which a browser prints at scale), written atomically. Sizes are mm; each page
carries a scale bar and the sizes, to check the print with a ruler.
"""

from __future__ import annotations

import re
from pathlib import Path

import click

FORMATS = (".png", ".svg", ".pdf")


@click.group("print")
def print_group() -> None:
    """Printable targets: tag sheets and chessboards, at exact scale (mm)."""


def parse_ids(text: str) -> list[int]:
    """``"0-9,12,20-22"`` -> [0, 1, ..., 9, 12, 20, 21, 22] (in the order given, no repeats)."""
    ids: list[int] = []
    for part in (text or "").split(","):
        m = re.fullmatch(r"\s*(\d+)\s*(?:-\s*(\d+)\s*)?", part)
        if not m:
            raise click.BadParameter(f"{text!r} is not like 0-9,12 (ids and ranges)",
                                     param_hint="IDS")
        lo, hi = int(m.group(1)), int(m.group(2) or m.group(1))
        if hi < lo:
            raise click.BadParameter(f"range {part.strip()!r} runs backwards", param_hint="IDS")
        ids.extend(i for i in range(lo, hi + 1) if i not in ids)
    return ids


def _positive(ctx: click.Context, param: click.Parameter, value):
    import math

    if value is not None and not (math.isfinite(value) and value > 0):
        raise click.BadParameter(f"must be a positive, finite number, not {value}")
    return value


def _output(path: str) -> tuple[Path, str]:
    out = Path(path)
    suffix = out.suffix.lower()
    if suffix not in FORMATS:
        raise click.BadParameter(f"{path!r}: the output must end in {', '.join(FORMATS)}",
                                 param_hint="-o")
    if out.is_dir():
        raise ValueError(f"output {path} is a directory")
    if not out.resolve().parent.is_dir():
        raise ValueError(f"output directory {out.parent} does not exist")
    return out, suffix


def _write(sheet, out: Path, suffix: str, dpi: float) -> None:
    from hal.atomic import write_bytes_atomic, write_text_atomic
    from vision import sheets

    if suffix == ".png":
        write_bytes_atomic(out, sheets.to_png(sheet, dpi))
    elif suffix == ".svg":
        write_text_atomic(out, sheets.to_svg(sheet))
    else:
        try:
            data = sheets.to_pdf(sheet, dpi)
        except ImportError as exc:
            raise click.ClickException(str(exc)) from None
        write_bytes_atomic(out, data)


_paper = click.option("--paper", type=click.Choice(["a4", "letter", "a3"]), default="a4",
                      show_default=True, help="Paper size.")
_dpi = click.option("--dpi", type=click.IntRange(50, 1200), default=300, show_default=True,
                    help="Resolution of a PNG (pixels per inch).")
_out = click.option("-o", "--output", "output", required=True, metavar="FILE",
                    help="File to write: .png, .svg or .pdf (at --dpi).")


@print_group.command("tags")
@click.argument("ids_arg", metavar="[IDS]", required=False)
@click.option("--ids", "ids_opt", metavar="IDS", help="Tag ids, e.g. 0-9,12 (or as IDS).")
@click.option("--size", "--size-mm", "size_mm", type=float, required=True, callback=_positive,
              metavar="MM", help="Edge of each tag's black square, mm (the tag size armsm "
                                 "uses everywhere).")
@_paper
@_dpi
@_out
def tags(ids_arg: str | None, ids_opt: str | None, size_mm: float, paper: str, dpi: int,
         output: str) -> None:
    """A page of tag36h11 tags IDS (e.g. 0-4 for the seed table), each labelled with its id and
    size, with a scale bar in mm."""
    if (ids_arg is None) == (ids_opt is None):
        raise click.UsageError("give the tag ids once: as IDS or with --ids")
    ids = parse_ids(ids_arg if ids_arg is not None else ids_opt)
    out, suffix = _output(output)
    from vision.sheets import tag_sheet

    sheet = tag_sheet(ids, size_mm, paper)
    _write(sheet, out, suffix, dpi)
    px = f", {size_mm * dpi / 25.4:.1f} px at {dpi} dpi" if suffix == ".png" else ""
    click.echo(f"wrote {output}: {len(ids)} tag36h11 tags, black square {size_mm:g} mm{px}, "
               f"{paper}; print at 100 % and measure the scale bar")


@print_group.command("board")
@click.option("--board", "board_text", required=True, metavar="COLSxROWS",
              help="Inner corners per row x per column, as calibrate camera takes them "
                   "(9x6: 10 x 7 squares).")
@click.option("--square", "--square-mm", "square_mm", type=float, required=True,
              callback=_positive, metavar="MM", help="Edge of one square, mm.")
@_paper
@_dpi
@_out
def board(board_text: str, square_mm: float, paper: str, dpi: int, output: str) -> None:
    """A chessboard for ``armsm calibrate camera``, with its sizes and a scale bar."""
    from cli.calibrate import parse_board

    inner = parse_board(board_text)
    out, suffix = _output(output)
    from vision.sheets import board_sheet

    sheet = board_sheet(inner, square_mm, paper)
    _write(sheet, out, suffix, dpi)
    click.echo(f"wrote {output}: {inner[0] + 1} x {inner[1] + 1} squares of {square_mm:g} mm "
               f"({inner[0]}x{inner[1]} inner corners), {paper}; print at 100 % and measure "
               f"the scale bar")
