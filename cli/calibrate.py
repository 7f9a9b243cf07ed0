"""``armsm calibrate``: calibration commands. ``calibrate camera`` computes camera intrinsics from
chessboard images and writes them as a ROS camera_calibration YAML file (``calib.files``).

Pixels: OpenCV's pixel-centre convention; board squares: mm. More subcommands (``calibrate
table``...) are added to the ``calibrate`` group below.
"""

from __future__ import annotations

import re
import sys
from pathlib import Path

import click

from calib.files import save_camera
from calib.intrinsics import calibrate_camera
from cli.detect import read_gray


@click.group("calibrate")
def calibrate() -> None:
    """Calibrate the camera (intrinsics) and, later, its placement."""


def parse_board(text: str) -> tuple[int, int]:
    """``"9x6"`` -> (9, 6): inner corners along a row x along a column."""
    m = re.fullmatch(r"\s*(\d+)\s*[xX×]\s*(\d+)\s*", text or "")
    if not m or int(m.group(1)) < 2 or int(m.group(2)) < 2:
        raise ValueError(f"--board {text!r} is not like 9x6 (inner corners per row x per "
                         "column, each at least 2)")
    return int(m.group(1)), int(m.group(2))


def _board_option(ctx: click.Context, param: click.Parameter, value: str) -> tuple[int, int]:
    return parse_board(value)


@calibrate.command("camera")
@click.argument("images", nargs=-1, required=True, metavar="IMAGES...")
@click.option("--board", "board", required=True, callback=_board_option, metavar="COLSxROWS",
              help="Inner corners of the chessboard, per row x per column (10 x 7 squares: 9x6).")
@click.option("--square", "square_mm", type=float, required=True, metavar="MM",
              help="Edge of one square, mm.")
@click.option("-o", "--output", "output", required=True, metavar="FILE",
              help="Camera file to write (YAML); left untouched if calibration fails.")
@click.option("--name", "camera_name", default="camera", show_default=True,
              help="camera_name written to the file.")
@click.option("--min-images", type=click.IntRange(1), default=3, show_default=True,
              help="Fewest images that must show the whole board.")
@click.option("--max-rms", "max_rms_px", type=float, default=2.0, show_default=True,
              metavar="PX", help="Refuse a calibration whose RMS error is larger (px).")
@click.option("--k3", "free_k3", is_flag=True,
              help="Also estimate k3 (wide-angle lenses; needs boards in the image corners).")
def camera(images: tuple[str, ...], board: tuple[int, int], square_mm: float, output: str,
           camera_name: str, min_images: int, max_rms_px: float, free_k3: bool) -> None:
    """Calibrate camera intrinsics from chessboard IMAGES (pixels, pixel-centre; squares mm)."""
    if not square_mm > 0:
        raise ValueError(f"--square must be a positive length in mm, not {square_mm}")
    out = Path(output)
    if out.is_dir():
        raise ValueError(f"output {output} is a directory")
    if not out.resolve().parent.is_dir():
        raise ValueError(f"output directory {out.parent} does not exist")
    loaded = [(path, read_gray(path)) for path in images]

    with click.progressbar(length=len(loaded), label="finding chessboards",
                           file=sys.stderr) as bar:
        result = calibrate_camera(loaded, board, square_mm,
                                  progress=lambda done, total, name: bar.update(1),
                                  min_images=min_images, max_rms_px=max_rms_px,
                                  fix_k3=not free_k3, name=camera_name)

    for name, found, err in result.per_image:
        click.echo(f"  {name}: {f'{err:.3f} px' if found else 'no board found, rejected'}")
    m = result.model
    used = len(result.per_image) - len(result.rejected)
    click.echo(f"RMS reprojection error {result.rms_px:.3f} px over {used} images"
               + (f" ({len(result.rejected)} rejected: {', '.join(result.rejected)})"
                  if result.rejected else ""))
    click.echo(f"fx {m.fx:.2f}  fy {m.fy:.2f}  cx {m.cx:.2f}  cy {m.cy:.2f} px  "
               f"({m.width}x{m.height})")
    click.echo("distortion k1 k2 p1 p2 k3: " + " ".join(f"{v:.5f}" for v in m.distortion))
    save_camera(out, m)
    click.echo(f"wrote {output}")
