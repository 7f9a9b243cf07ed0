"""``armsm calibrate``: calibration commands. ``calibrate camera`` computes camera intrinsics from
chessboard images and writes them as a ROS camera_calibration YAML file (``calib.files``);
``calibrate arm`` has the arm show a tag on its end effector to the fixed camera and writes the
table calibration (``armsm.armcal``, ``calib.armcal``).

Pixels: OpenCV's pixel-centre convention; board squares: mm. More subcommands (``calibrate
table``...) are added to the ``calibrate`` group below.
"""

from __future__ import annotations

import math
import re
import sys
from pathlib import Path

import click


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
    from calib.files import save_camera
    from calib.intrinsics import calibrate_camera
    from cli.detect import read_gray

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


# ---------------------------------------------------------------------------------------------
# calibrate arm
# ---------------------------------------------------------------------------------------------
def parse_numbers(text: str, what: str, count: int | None = None,
                  at_least: int = 1) -> tuple[float, ...]:
    """``"0,50"`` -> (0.0, 50.0); every value finite; ``count`` values exactly, or at least
    ``at_least``."""
    try:
        vals = tuple(float(v) for v in (text or "").split(",") if v.strip())
    except ValueError:
        raise click.BadParameter(f"{text!r} is not a comma-separated list of numbers",
                                 param_hint=what) from None
    if not all(math.isfinite(v) for v in vals):
        raise click.BadParameter(f"{text!r}: every value must be a finite number",
                                 param_hint=what)
    if count is not None and len(vals) != count:
        raise click.BadParameter(f"{text!r}: give {count} values", param_hint=what)
    if len(vals) < at_least:
        raise click.BadParameter(f"{text!r}: give at least {at_least} values", param_hint=what)
    return vals


def _positive_mm(ctx: click.Context, param: click.Parameter, value):
    if value is not None and not (value > 0 and math.isfinite(value)):
        raise click.BadParameter(f"must be a positive, finite number of mm, not {value}")
    return value


def _finite(ctx: click.Context, param: click.Parameter, value):
    if value is not None and not math.isfinite(value):
        raise click.BadParameter(f"must be a finite number, not {value}")
    return value


@calibrate.command("arm")
@click.option("--hal", "hal_uri", required=True, metavar="URI",
              help="The arm (a Magician: dobot+serial://..., or sim://SCENE.yaml).")
@click.option("--camera", "camera_uri", required=True, metavar="URI",
              help="The fixed camera, raw (not undistorted) frames.")
@click.option("--intrinsics", "intrinsics_path", required=True, metavar="FILE",
              help="Camera intrinsics (armsm calibrate camera).")
@click.option("-o", "--output", "output", required=True, metavar="FILE",
              help="Table calibration to write (YAML); untouched unless the calibration "
                   "succeeds.")
@click.option("--heights", default="0,50", show_default=True, metavar="Z,Z,...",
              help="Tool heights to visit (arm-frame z, mm): two or more, clear of the table.")
@click.option("--area", default="180,280,-120,120", show_default=True,
              metavar="XMIN,XMAX,YMIN,YMAX", help="Arm-frame rectangle the poses cover (mm).")
@click.option("--grid", "grid_text", default="4x3", show_default=True, metavar="NXxNY",
              help="Grid points along x and y.")
@click.option("--angles", default="-60,0,60", show_default=True, metavar="DEG,...",
              help="Wrist angles at each point, relative to the arm's direction (deg; J4).")
@click.option("--tag-id", type=int, default=None,
              help="Id of the tag on the end effector (default: the one tag that moves).")
@click.option("--tag-size", "tag_size_mm", type=float, default=30.0, show_default=True,
              callback=_positive_mm, metavar="MM", help="Its black square's edge (mm).")
@click.option("--table-tag-size", "table_tag_size_mm", type=float, default=None,
              callback=_positive_mm, metavar="MM",
              help="The table tags' black square edge (mm; default: --tag-size).")
@click.option("--tag-dz", "tag_dz_mm", type=float, default=0.0, show_default=True,
              callback=_finite, metavar="MM",
              help="Height of the tag's face above the tool point (mm). Images cannot tell it; "
                   "an error in it moves the camera's height by as much.")
@click.option("--table-z", "table_z_mm", type=float, default=None, callback=_finite,
              metavar="MM",
              help="The tool point's z resting on the table (mm), touched once by hand "
                   "(armsm arm ... pose). Without it the table height comes from the table "
                   "tags' sizes (a few mm at a tilted camera; refused when they disagree).")
@click.option("--max-residual-mm", "max_residual_mm", type=float, default=1.0,
              show_default=True, callback=_positive_mm, metavar="MM",
              help="Refuse (write nothing) when a kept pose's or a table tag's residual is "
                   "larger.")
@click.option("--settle", "settle_s", type=click.FloatRange(min=0.0), default=0.3,
              show_default=True, metavar="S", help="Wait after each motion (s).")
@click.option("--frames", "frames_per_pose", type=click.IntRange(1), default=1,
              show_default=True, help="Frames averaged at each pose.")
def arm(hal_uri: str, camera_uri: str, intrinsics_path: str, output: str, heights: str,
        area: str, grid_text: str, angles: str, tag_id: int | None, tag_size_mm: float,
        table_tag_size_mm: float | None, tag_dz_mm: float, table_z_mm: float | None,
        max_residual_mm: float, settle_s: float, frames_per_pose: int) -> None:
    """Calibrate the fixed camera with the arm: a tag on the end effector is shown to the camera
    at a set of poses; the camera's pose, the tag's offset, the table height and a layout of the
    table's tags (arm frame, mm) are solved and written as the table calibration that
    ``armsm pick --table`` reads. One line per pose on stderr; Ctrl-C halts the arm and writes
    nothing."""
    import hal
    from armsm.armcal import ArmCalConfig, describe, run_arm_calibration
    from calib.armcal import calibrate_with_arm, check_arm_calibration
    from calib.files import load_camera
    from calib.table import save_table
    from cli.main import EXIT_INTERRUPTED, exit_for

    hs = parse_numbers(heights, "--heights", at_least=2)
    if max(hs) - min(hs) < 10:
        raise click.BadParameter(f"{heights!r}: the heights must span at least 10 mm",
                                 param_hint="--heights")
    cfg = ArmCalConfig(area_mm=parse_numbers(area, "--area", count=4),
                       grid=parse_grid(grid_text), heights_mm=hs,
                       wrist_deg=parse_numbers(angles, "--angles"), settle_s=settle_s,
                       frames_per_pose=frames_per_pose)
    out = Path(output)
    if out.is_dir():
        raise ValueError(f"output {output} is a directory")
    if not out.resolve().parent.is_dir():
        raise ValueError(f"output directory {out.parent} does not exist")
    model = load_camera(intrinsics_path)

    def progress(sample, i, n):
        click.echo(f"[{i}/{n}] {describe(sample, tag_id)}", err=True)

    robot = hal.open_arm(hal_uri)
    try:
        camera = hal.open_camera(camera_uri)
        try:
            click.echo(f"visiting up to {len(cfg.planned())} poses", err=True)
            machine, result = run_arm_calibration(
                robot, camera, cfg, on_pose=progress,
                on_skip=lambda pose, why: click.echo(f"skipped {pose}: {why}", err=True))
            code = exit_for(result, "calibrate arm")
            if code:
                click.echo(f"armsm: calibrate arm: nothing written to {output}", err=True)
                raise click.exceptions.Exit(code)
            res = calibrate_with_arm(machine.samples, model, machine.image_size or (0, 0),
                                     tag_id=tag_id, tag_size_mm=tag_size_mm,
                                     table_tag_size_mm=table_tag_size_mm, tag_dz_mm=tag_dz_mm,
                                     table_z_touch_mm=table_z_mm, skipped=machine.skipped)
            _report_arm(res)
            check_arm_calibration(res, max_residual_mm)
            save_table(out, res.calibration)
            click.echo(f"wrote {output}")
        except KeyboardInterrupt:
            robot.stop()
            click.echo(f"armsm: calibrate arm: interrupted: the arm was halted; nothing "
                       f"written to {output}", err=True)
            raise click.exceptions.Exit(EXIT_INTERRUPTED) from None
        finally:
            camera.close()
    finally:
        robot.close()


def parse_grid(text: str) -> tuple[int, int]:
    """``"4x3"`` -> (4, 3): grid points along x and along y, each at least 1."""
    m = re.fullmatch(r"\s*(\d+)\s*[xX×]\s*(\d+)\s*", text or "")
    if not m or int(m.group(1)) < 1 or int(m.group(2)) < 1:
        raise click.BadParameter(f"{text!r} is not like 4x3 (points along x by along y)",
                                 param_hint="--grid")
    return int(m.group(1)), int(m.group(2))


def _report_arm(res) -> None:
    """The arm calibration's report on stdout: every pose, the camera, the tag, the table."""
    for p in res.poses:
        if not p.seen:
            click.echo(f"  {p.name}: tag not seen")
        else:
            click.echo(f"  {p.name}: {p.residual_mm:.3f} mm  {p.residual_px:.3f} px"
                       + ("" if p.inlier else "  (outlier, left out)"))
    kept = len(res.kept)
    click.echo(f"poses: {kept} kept, {len(res.outliers)} outliers"
               f"{' (' + ', '.join(res.outliers) + ')' if res.outliers else ''}, "
               f"{len(res.not_seen)} without the tag"
               f"{' (' + ', '.join(res.not_seen) + ')' if res.not_seen else ''}; residual rms "
               f"{res.rms_mm:.3f} mm, max {res.max_mm:.3f} mm, rms {res.rms_px:.3f} px")
    cal, off = res.calibration, res.camera.offset
    t = cal.t_wc
    click.echo(f"camera at ({t[0]:.2f}, {t[1]:.2f}, {t[2]:.2f}) mm, looking along "
               f"({cal.R_wc[0, 2]:+.4f}, {cal.R_wc[1, 2]:+.4f}, {cal.R_wc[2, 2]:+.4f})")
    click.echo(f"tag {res.tag_id} on the end effector at ({off.dx_mm:.2f}, {off.dy_mm:.2f}, "
               f"{off.dz_mm:.2f}) mm, yaw {off.yaw_deg:.2f} deg from r (dz given)")
    zs = [g.own_z_mm for g in res.table.tags]
    click.echo(f"table z {res.table.table_z_mm:.2f} mm ({res.table_from}; the tags' sizes say "
               f"{min(zs):.1f} to {max(zs):.1f} mm)")
    for g in res.table.tags:
        click.echo(f"  table tag {g.id}: x {g.x_mm:.2f}  y {g.y_mm:.2f} mm  yaw "
                   f"{g.yaw_deg:.2f} deg  ({g.frames} frames, {g.rms_px:.3f} px)")
