"""``armsm calibrate``: calibration commands. ``calibrate camera`` computes camera intrinsics from
chessboard images and writes them as a ROS camera_calibration YAML file (``calib.files``);
``calibrate arm`` has the arm show a tag on its end effector to the fixed camera and writes the
table calibration (``armsm.armcal``, ``calib.armcal``); ``calibrate hand-eye`` has the DOFBOT's
wrist camera view a tag fixed on the table and writes the camera-to-wrist transform that
``armsm track --hand-eye`` reads (``armsm.handeye``, ``calib.handeye``).

Pixels: OpenCV's pixel-centre convention; board squares: mm. More subcommands (``calibrate
table``...) are added to the ``calibrate`` group below.
"""

from __future__ import annotations

import math
import re
import sys
from pathlib import Path

import click

from cli.options import POSITIVE, Finite, check_outputs, uri_paths
from cli.table import table


@click.group("calibrate")
def calibrate() -> None:
    """Calibrate the camera (intrinsics) and, later, its placement."""


def parse_board(text: str) -> tuple[int, int]:
    """``"9x6"`` -> (9, 6): inner corners along a row x along a column."""
    m = re.fullmatch(r"\s*(\d+)\s*[xX×]\s*(\d+)\s*", text or "")
    if not m or not (3 <= int(m.group(1)) <= 1000 and 3 <= int(m.group(2)) <= 1000):
        raise ValueError(f"--board {text!r} is not like 9x6 (inner corners per row x per "
                         "column, each at least 3: OpenCV finds no smaller pattern)")
    return int(m.group(1)), int(m.group(2))


def _board_option(ctx: click.Context, param: click.Parameter, value: str) -> tuple[int, int]:
    return parse_board(value)


@calibrate.command("camera")
@click.argument("images", nargs=-1, required=False, metavar="[IMAGES...]")
@click.option("--camera", "camera_uri", default=None, metavar="URI",
              help="Capture the views live from this camera instead of IMAGES: frames where the "
                   "board is still and covers image cells no view has, until every cell is "
                   "covered (armsm record --board for the rules).")
@click.option("--max-frames", "max_frames", type=click.IntRange(min=1), default=3000,
              show_default=True, metavar="N",
              help="With --camera: give up the capture after this many camera frames.")
@click.option("--board", "board", required=True, callback=_board_option, metavar="COLSxROWS",
              help="Inner corners of the chessboard, per row x per column (10 x 7 squares: 9x6).")
@click.option("--square", "square_mm", type=POSITIVE, required=True, metavar="MM",
              help="Edge of one square, mm.")
@click.option("-o", "--output", "output", required=True, metavar="FILE",
              help="Camera file to write (YAML); left untouched if calibration fails.")
@click.option("--name", "camera_name", default="camera", show_default=True,
              help="camera_name written to the file.")
@click.option("--min-images", type=click.IntRange(1), default=3, show_default=True,
              help="Fewest images that must show the whole board.")
@click.option("--max-rms", "max_rms_px", type=Finite(min=0), default=2.0, show_default=True,
              metavar="PX", help="Refuse a calibration whose RMS error is larger (px).")
@click.option("--k3", "free_k3", is_flag=True,
              help="Also estimate k3 (wide-angle lenses; needs boards in the image corners).")
@click.option("--model", "lens_model", type=click.Choice(["plumb_bob", "fisheye"]),
              default="plumb_bob", show_default=True,
              help="Lens model: plumb_bob (k1 k2 p1 p2 k3) or fisheye (equidistant, k1..k4; "
                   "cv2.fisheye).")
@click.option("--force", is_flag=True,
              help="Write the file even when the coverage check refuses it (poor coverage, a "
                   "large estimated error at the image corners).")
@click.option("--overlay", "overlay_path", default=None, metavar="FILE.png",
              help="Also draw every view's corners and residual arrows (scaled) and the "
                   "missing coverage cells (tinted) on the first view, into this image.")
def camera(images: tuple[str, ...], camera_uri: str | None, max_frames: int,
           board: tuple[int, int], square_mm: float, output: str,
           camera_name: str, min_images: int, max_rms_px: float, free_k3: bool,
           lens_model: str, force: bool, overlay_path: str | None) -> None:
    """Calibrate camera intrinsics from chessboard IMAGES (pixels, pixel-centre; squares mm).

    Besides each view's error it reports each view's error under a model fitted without it
    (held out), the coverage of a 5 x 5 grid of image cells (# covered, . missing), the board
    tilts, and the estimated model error at the image corners; it warns (stderr) when they are
    poor and refuses, writing nothing, below a minimum (unless --force)."""
    from calib.files import save_camera
    from calib.intrinsics import assess, calibrate_camera
    from cli.detect import read_gray

    if bool(images) == (camera_uri is not None):
        raise click.UsageError("give chessboard IMAGES or --camera URI (a live capture)")
    check_outputs({"-o": output, "--overlay": overlay_path},
                  [*images, *uri_paths(camera_uri)])
    check_overlay(overlay_path)
    out = Path(output)
    if out.is_dir():
        raise ValueError(f"output {output} is a directory")
    if not out.resolve().parent.is_dir():
        raise ValueError(f"output directory {out.parent} does not exist")
    if camera_uri is not None:
        loaded = _capture(camera_uri, board, max_frames)
    else:
        loaded = [(path, read_gray(path)) for path in images]

    with click.progressbar(length=len(loaded), label="finding chessboards",
                           file=sys.stderr) as bar:
        result = calibrate_camera(loaded, board, square_mm,
                                  progress=lambda done, total, name: bar.update(1),
                                  min_images=min_images, max_rms_px=max_rms_px,
                                  fix_k3=not free_k3, name=camera_name, model=lens_model)

    held = dict(result.held_out)
    for name, found, err in result.per_image:
        ho = held.get(name)
        click.echo(f"  {name}: " + (f"{err:.3f} px" + (f" (held out {ho:.3f} px)"
                                                        if ho is not None and math.isfinite(ho)
                                                        else "")
                                    if found else "no board found, rejected"))
    m = result.model
    used = len(result.per_image) - len(result.rejected)
    click.echo(f"RMS reprojection error {result.rms_px:.3f} px over {used} images"
               + (f" ({len(result.rejected)} rejected: {', '.join(result.rejected)})"
                  if result.rejected else ""))
    if math.isfinite(result.held_out_rms_px):
        click.echo(f"held-out RMS error {result.held_out_rms_px:.3f} px (each view under a "
                   f"model fitted without it); estimated model error at the image corners "
                   f"{result.corner_error_px:.2f} px")
    else:
        click.echo("held-out errors: not available (at least 3 views needed)")
    cov = result.coverage
    click.echo(f"coverage: {len(cov.covered)} of {cov.grid[0] * cov.grid[1]} image cells "
               f"({cov.fraction:.0%}), {cov.corner_cells} of 4 corners; board tilts "
               f"{min(cov.tilts_deg):.0f}-{max(cov.tilts_deg):.0f} deg; board sizes "
               f"{min(cov.sizes):.0%}-{max(cov.sizes):.0%} of the image")
    for line in cov.map().splitlines():
        click.echo(f"  {line}")
    click.echo(f"fx {m.fx:.2f}  fy {m.fy:.2f}  cx {m.cx:.2f}  cy {m.cy:.2f} px  "
               f"({m.width}x{m.height})")
    names = "k1 k2 k3 k4 (equidistant)" if m.fisheye else "k1 k2 p1 p2 k3"
    click.echo(f"distortion {names}: " + " ".join(f"{v:.5f}" for v in m.distortion))
    if overlay_path:
        first = dict(loaded)[result.views[0][0]]
        write_overlay(overlay_path, camera_overlay(first, result))
    warnings, refusal = assess(result)
    for w in warnings:
        click.echo(f"armsm: warning: {w}", err=True)
    if refusal and not force:
        raise ValueError(f"{refusal}; nothing written to {output}")
    if refusal:
        click.echo(f"armsm: warning: {refusal.split('; add views')[0]}; written anyway "
                   "(--force)", err=True)
    save_camera(out, m)
    click.echo(f"wrote {output}")


def _capture(camera_uri: str, board: tuple[int, int], max_frames: int) -> list:
    """The views of a guided live capture, ``[(name, grey image)]``; one line per kept view
    on stderr (the cells still missing)."""
    import hal
    from calib.guided import CoverageGuide, GuidedCamera
    from calib.intrinsics import as_gray

    guide = CoverageGuide(board, until_coverage=True)

    def kept(frame, decision, g):
        click.echo(f"view {frame.index}: {len(decision.new_cells)} new cells, "
                   f"{len(g.covered)} of {g.grid[0] * g.grid[1]} covered", err=True)

    views = []
    with hal.open_camera(camera_uri) as cam:
        source = GuidedCamera(cam, guide, on_keep=kept, max_frames=max_frames)
        while (frame := source.read()) is not None:
            views.append((f"view {frame.index}", as_gray("frame", frame.image)))
    if not guide.complete:
        click.echo(f"armsm: warning: the capture ended with {len(guide.covered)} of "
                   f"{guide.grid[0] * guide.grid[1]} cells covered:\n" + guide.map(), err=True)
    return views


# ---------------------------------------------------------------------------------------------
# pictures (--overlay)
# ---------------------------------------------------------------------------------------------
def check_overlay(path: str | None) -> None:
    """Refuse, before anything runs, an ``--overlay`` that is not a writable .png/.jpg file."""
    from cli.options import check_writable

    if path is None:
        return
    if Path(path).suffix.lower() not in (".png", ".jpg", ".jpeg"):
        raise click.BadParameter(f"{path!r} must end in .png or .jpg", param_hint="--overlay")
    check_writable(path, "--overlay")


def write_overlay(path: str, image) -> None:
    """Write a BGR picture atomically (its format from the suffix) and say so on stderr."""
    import cv2

    from hal.atomic import write_bytes_atomic

    ok, buf = cv2.imencode(Path(path).suffix.lower(), image)
    if not ok:
        raise ValueError(f"--overlay {path}: could not encode the image")
    write_bytes_atomic(path, buf.tobytes())
    click.echo(f"overlay written to {path}", err=True)


def camera_overlay(first, result):
    """The camera calibration's picture: the first view, dimmed, the coverage grid with its
    missing cells tinted, every view's found corners (dots) and residual arrows (to where the
    model reprojects them), one scale for all."""
    import numpy as np

    from vision.overlay import draw_cells, draw_residuals, draw_text, residual_scale

    img = (np.asarray(first).astype(np.uint16) * 3 // 5).astype(np.uint8)
    cov = result.coverage
    img = draw_cells(img, cov.grid, cov.missing)
    found = np.vstack([f for _, f, _ in result.views])
    proj = np.vstack([p for _, _, p in result.views])
    scale = residual_scale(found, proj)
    for _, f, p in result.views:
        img = draw_residuals(img, f, p, scale=scale, legend=None)
    n = np.linalg.norm(proj - found, axis=1)
    return draw_text(img, [f"{len(result.views)} views, RMS {result.rms_px:.3f} px, max "
                           f"{float(n.max()):.2f} px; residual arrows x{scale:g}",
                           f"coverage {cov.fraction:.0%} (missing cells tinted), corner "
                           f"error ~{result.corner_error_px:.2f} px"])


def table_overlay(gray, detections, cal, layout):
    """The table calibration's picture: the tags found (outline, corner order, id), and for
    each layout tag its corners and centre where the calibration puts them, with residual
    arrows from where they were found (scaled)."""
    import numpy as np

    from vision.overlay import draw_residuals, draw_tags, draw_text

    img = draw_tags(gray, detections)
    found, pred = [], []
    if hasattr(cal, "table_to_pixel"):  # the seed method maps pixels to mm only
        for d in detections:
            if d.id in layout.tags:
                corners = layout.tags[d.id].corners_mm(layout.table_z_mm)
                pred.append(cal.table_to_pixel(np.vstack([corners, corners.mean(axis=0)])))
                found.append(np.vstack([np.asarray(d.corners, float).reshape(4, 2),
                                        np.asarray(d.center, float).reshape(1, 2)]))
    if found:
        img = draw_residuals(img, np.vstack(found), np.vstack(pred), legend="layout points")
    return draw_text(img, [f"{cal.method} table calibration: residual rms "
                           f"{cal.rms_residual_mm:.2f} mm, max {cal.max_residual_mm:.2f} mm"])


def arm_overlay(image_size, samples, res):
    """The arm calibration's picture (on a grey canvas of the camera's size): at every pose the
    end-effector tag's found corners (dots) with residual arrows to where the solved camera and
    offset put them (outlier poses in red), and each table tag's corners likewise."""
    import numpy as np

    from calib.armcal import effector_tag_corners
    from vision.overlay import RED, draw_residuals, draw_tags, draw_text, residual_scale

    w, h = image_size
    img = np.full((int(h), int(w), 3), 90, np.uint8)
    cal, tag = res.calibration, res.tag_id
    seen = [s for s in samples if tag in s.tags]
    inlier = {p.name: p.inlier for p in res.poses}
    found = np.array([np.asarray(s.tags[tag], float).reshape(4, 2) for s in seen])
    if len(seen):
        world = effector_tag_corners(np.array([s.pose for s in seen], float), res.camera.offset,
                                     res.tag_size_mm)
        pred = cal.table_to_pixel(world.reshape(-1, 3)).reshape(-1, 4, 2)
        scale = residual_scale(found.reshape(-1, 2), pred.reshape(-1, 2))
        for s, f, p in zip(seen, found, pred, strict=False):
            ok = inlier.get(s.name, False)
            img = draw_residuals(img, f, p, scale=scale, legend=None,
                                 color=(0, 140, 255) if ok else RED)
    table_dets = []
    for g in res.table.tags:
        obs = [np.asarray(s.tags[g.id], float).reshape(4, 2) for s in samples if g.id in s.tags]
        med = np.median(np.asarray(obs), axis=0)
        table_dets.append({"id": g.id, "corners": med, "center": med.mean(axis=0)})
        lt = cal.layout.tags[g.id]
        img = draw_residuals(img, med, cal.table_to_pixel(lt.corners_mm(cal.table_z_mm)),
                             scale=1.0 if not len(seen) else scale, legend=None)
    img = draw_tags(img, table_dets)
    return draw_text(img, [f"arm calibration: {len(res.kept)} poses kept, rms "
                           f"{res.rms_px:.3f} px / {res.rms_mm:.3f} mm; outliers in red",
                           f"residual arrows x{scale if len(seen) else 1.0:g}"])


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
@click.option("--tag-size", "tag_size_mm", type=POSITIVE, default=30.0, show_default=True,
              callback=_positive_mm, metavar="MM", help="Its black square's edge (mm).")
@click.option("--table-tag-size", "table_tag_size_mm", type=POSITIVE, default=None,
              callback=_positive_mm, metavar="MM",
              help="The table tags' black square edge (mm; default: --tag-size).")
@click.option("--tag-dz", "tag_dz_mm", type=Finite(), default=0.0, show_default=True,
              callback=_finite, metavar="MM",
              help="Height of the tag's face above the tool point (mm). Images cannot tell it; "
                   "an error in it moves the camera's height by as much.")
@click.option("--table-z", "table_z_mm", type=Finite(), default=None, callback=_finite,
              metavar="MM",
              help="The tool point's z resting on the table (mm), touched once by hand "
                   "(armsm arm ... pose). Without it the table height comes from the table "
                   "tags' sizes (a few mm at a tilted camera; refused when they disagree).")
@click.option("--max-residual-mm", "max_residual_mm", type=POSITIVE, default=1.0,
              show_default=True, callback=_positive_mm, metavar="MM",
              help="Refuse (write nothing) when a kept pose's or a table tag's residual is "
                   "larger.")
@click.option("--settle", "settle_s", type=Finite(min=0.0), default=0.3,
              show_default=True, metavar="S", help="Wait after each motion (s).")
@click.option("--frames", "frames_per_pose", type=click.IntRange(1), default=1,
              show_default=True, help="Frames averaged at each pose.")
@click.option("--overlay", "overlay_path", default=None, metavar="FILE.png",
              help="Also draw every pose's effector-tag corners and the table tags with "
                   "residual arrows (scaled; outlier poses red) into this image.")
def arm(hal_uri: str, camera_uri: str, intrinsics_path: str, output: str, heights: str,
        area: str, grid_text: str, angles: str, tag_id: int | None, tag_size_mm: float,
        table_tag_size_mm: float | None, tag_dz_mm: float, table_z_mm: float | None,
        max_residual_mm: float, settle_s: float, frames_per_pose: int,
        overlay_path: str | None = None) -> None:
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
    check_outputs({"-o": output, "--overlay": overlay_path},
                  [intrinsics_path, *uri_paths(hal_uri), *uri_paths(camera_uri)])
    check_overlay(overlay_path)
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
            if overlay_path:
                write_overlay(overlay_path, arm_overlay(machine.image_size or (0, 0),
                                                        machine.samples, res))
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


def _visits(items, residual) -> None:
    """One report line per pose or view of a calibration: tag not seen, or ``residual(item)``
    and whether it was left out as an outlier."""
    for v in items:
        click.echo(f"  {v.name}: " + ("tag not seen" if not v.seen else residual(v) + (
            "" if v.inlier else "  (outlier, left out)")))


def _named(names: list[str]) -> str:
    """`` (a, b)`` after a count, or nothing for none."""
    return f" ({', '.join(names)})" if names else ""


def _report_arm(res) -> None:
    """The arm calibration's report on stdout: every pose, the camera, the tag, the table."""
    _visits(res.poses, lambda p: f"{p.residual_mm:.3f} mm  {p.residual_px:.3f} px")
    kept = len(res.kept)
    click.echo(f"poses: {kept} kept, {len(res.outliers)} outliers{_named(res.outliers)}, "
               f"{len(res.not_seen)} without the tag{_named(res.not_seen)}; residual rms "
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


@calibrate.command("hand-eye")
@click.option("--hal", "hal_uri", default=None, metavar="URI",
              help="The arm, a DOFBOT (default: the simulator, whose true hand-eye transform "
                   "is hidden and differs from the seed's).")
@click.option("--camera", "camera_uri", default=None, metavar="URI",
              help="The wrist camera, raw frames (default: the simulator's).")
@click.option("--intrinsics", "intrinsics_path", default=None, metavar="FILE",
              help="Wrist camera intrinsics (armsm calibrate camera); needed with --hal "
                   "(default on the simulator: its camera).")
@click.option("-o", "--output", "output", required=True, metavar="FILE",
              help="Hand-eye file to write (YAML, read by armsm track --hand-eye); untouched "
                   "unless the calibration succeeds.")
@click.option("--tag-size", "tag_size_mm", type=POSITIVE, default=None, callback=_positive_mm,
              metavar="MM", help="The fixed tag's black square edge (mm); needed with --hal "
                                 "(the simulator's: 40).")
@click.option("--tag-id", type=int, default=None,
              help="Id of the fixed tag (default: the one tag in view at the start).")
@click.option("--views", "count", type=click.IntRange(8, 200), default=80,
              show_default=True, help="How many views of the tag to plan.")
@click.option("--settle", "settle_s", type=Finite(min=0.0), default=0.5, show_default=True,
              metavar="S", help="Wait after each motion (s).")
@click.option("--frames", "frames_per_view", type=click.IntRange(1), default=2,
              show_default=True, help="Frames averaged at each view.")
@click.option("--max-rms-px", "max_rms_px", type=POSITIVE, default=2.0, show_default=True,
              metavar="PX", help="Refuse (write nothing) when a kept view's RMS reprojection "
                                 "error is larger.")
@click.option("--sim-seed", type=click.IntRange(0), default=0, show_default=True,
              help="Simulator: the seed of its noise (servo repeatability, image noise).")
def hand_eye(hal_uri: str | None, camera_uri: str | None, intrinsics_path: str | None,
             output: str, tag_size_mm: float | None, tag_id: int | None, count: int,
             settle_s: float, frames_per_view: int, max_rms_px: float, sim_seed: int) -> None:
    """Calibrate the DOFBOT's wrist camera: the arm views a tag fixed on the table (in view at
    the start posture) from a planned set of poses, and the camera-to-wrist transform is
    solved (cv2.calibrateHandEye, then a reprojection refinement) and written for
    ``armsm track --hand-eye``. One line per view on stderr; Ctrl-C halts the arm and writes
    nothing."""
    import numpy as np

    import hal
    from armsm.handeye import HandEyeConfig, describe, run_hand_eye
    from calib.handeye import hand_eye_error, save_hand_eye, solve_hand_eye
    from cli.main import EXIT_INTERRUPTED, exit_for
    from hal.camerainfo import CameraModel, load_camera
    from hal.simtrack import CALIB_BLOCK, calibration_world

    if (hal_uri is None) != (camera_uri is None):
        raise click.UsageError("give both --hal and --camera, or neither (simulator)")
    if hal_uri is not None and (intrinsics_path is None or tag_size_mm is None):
        raise click.UsageError("--intrinsics and --tag-size are needed with --hal")
    check_outputs({"-o": output}, [intrinsics_path, *uri_paths(hal_uri), *uri_paths(camera_uri)])
    out = Path(output)
    if out.is_dir():
        raise ValueError(f"output {output} is a directory")
    if not out.resolve().parent.is_dir():
        raise ValueError(f"output directory {out.parent} does not exist")
    world = None
    if hal_uri is None:
        world = calibration_world(sim_seed)
        tag_size_mm = tag_size_mm or CALIB_BLOCK["tag_mm"]
        c = world.camera_model
        model = CameraModel(np.array([[c.fx, 0.0, c.cx], [0.0, c.fy, c.cy], [0.0, 0.0, 1.0]]),
                            np.zeros(5), c.width, c.height, name="simulator")
    if intrinsics_path is not None:
        model = load_camera(intrinsics_path)
    if model.fisheye:
        raise ValueError(f"{intrinsics_path}: hand-eye calibration supports the plumb_bob "
                         f"camera model only, not equidistant (fisheye)")
    cfg = HandEyeConfig(model, float(tag_size_mm), tag_id=tag_id, count=count,
                        settle_s=settle_s, frames_per_view=frames_per_view)

    def progress(view, i, n):
        click.echo(f"[{i}/{n}] {describe(view)}", err=True)

    robot = world.arm if world is not None else hal.open_arm(hal_uri)
    camera = None
    try:
        camera = world.camera if world is not None else hal.open_camera(camera_uri)
        try:
            machine, result = run_hand_eye(
                robot, camera, cfg, on_view=progress,
                on_skip=lambda view, why: click.echo(f"skipped {view}: {why}", err=True))
            code = exit_for(result, "calibrate hand-eye")
            if code:
                click.echo(f"armsm: calibrate hand-eye: nothing written to {output}", err=True)
                raise click.exceptions.Exit(code)
            if machine.failure:
                raise ValueError(f"{machine.failure}; nothing written to {output}")
            res = solve_hand_eye(machine.views, model, float(tag_size_mm), kin=machine.kin,
                                 max_rms_px=max_rms_px)
            _report_hand_eye(res)
            if world is not None:
                dt, dr = hand_eye_error(res.hand_eye, world.hand_eye)
                click.echo(f"simulator: {dt:.3f} mm and {dr:.3f} deg from the hidden truth")
            save_hand_eye(out, res)
            click.echo(f"wrote {output}")
        except KeyboardInterrupt:
            robot.stop()
            click.echo(f"armsm: calibrate hand-eye: interrupted: the arm was halted; nothing "
                       f"written to {output}", err=True)
            raise click.exceptions.Exit(EXIT_INTERRUPTED) from None
    finally:
        if camera is not None:
            camera.close()
        robot.close()


def _report_hand_eye(res) -> None:
    """The hand-eye calibration's report on stdout: every view, the fit, the transform."""
    _visits(res.views, lambda v: f"{v.rms_px:.3f} px rms ({v.rms_mm:.3f} mm at the tag)")
    click.echo(f"views: {len(res.kept)} kept, {len(res.outliers)} outliers{_named(res.outliers)}, "
               f"{len(res.not_seen)} without the tag; residual rms {res.rms_px:.3f} px, max "
               f"{res.max_px:.3f} px, rms {res.rms_mm:.3f} mm; rotations "
               f"{res.spread_deg[0]:.1f} and {res.spread_deg[1]:.1f} deg about two axes")
    x = res.hand_eye
    t = x[:3, 3]
    click.echo(f"camera in the gripping-point frame: t ({t[0]:.2f}, {t[1]:.2f}, {t[2]:.2f}) mm "
               f"(+-{res.sigma_t_mm:.2f}), looking along ({x[0, 2]:+.4f}, {x[1, 2]:+.4f}, "
               f"{x[2, 2]:+.4f}) (+-{res.sigma_r_deg:.3f} deg); {res.method} start, refined")


calibrate.add_command(table)  # ``armsm calibrate table``
