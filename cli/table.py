"""``armsm calibrate table``: the tag-based table calibration from one image."""

from __future__ import annotations

import click

from cli.options import Finite, check_outputs


@click.command("table")
@click.argument("image", type=str)
@click.option("--layout", "layout_path", required=True, metavar="FILE",
              help="Layout YAML of the known tags (or 'seed' for the shipped seed layout).")
@click.option("--camera", "camera_path", default=None, metavar="FILE",
              help="Camera intrinsics (ROS YAML): undistortion and camera pose.")
@click.option("--method", type=click.Choice(["projective", "seed"]), default="projective",
              show_default=True)
@click.option("--max-residual", type=Finite(min=0), default=2.0, show_default=True,
              metavar="MM", help="Refuse the calibration if a known tag is off by more.")
@click.option("--decimate", type=Finite(min=1.0), default=1.0, show_default=True,
              help="Detector quad_decimate (1 = full resolution, most accurate).")
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False),
              help="Table calibration file to write (atomically, only on success).")
@click.option("--overlay", "overlay_path", default=None, metavar="FILE.png",
              help="Also draw the tags found and the layout points where the calibration "
                   "puts them, with residual arrows (scaled), into this image.")
def table(image: str, layout_path: str, camera_path: str | None, method: str,
          max_residual: float, decimate: float, output: str,
          overlay_path: str | None) -> None:
    """Calibrate pixel -> arm-frame mm from one IMAGE of the tags listed in the layout."""
    from calib.files import load_camera
    from calib.table import calibrate_table, load_layout, save_table
    from cli.calibrate import check_overlay, table_overlay, write_overlay
    from cli.detect import read_gray
    from vision.detect import DetectorConfig, TagDetector

    check_outputs({"-o": output, "--overlay": overlay_path}, [image, layout_path, camera_path])
    check_overlay(overlay_path)
    layout = load_layout(layout_path)
    camera = load_camera(camera_path) if camera_path else None
    gray = read_gray(image)
    settings = DetectorConfig(family=layout.family, quad_decimate=decimate)
    dets = TagDetector(settings).detect(gray)
    cal = calibrate_table(dets, layout, (gray.shape[1], gray.shape[0]), method=method,
                          camera=camera, max_residual_mm=max_residual)
    if overlay_path:
        write_overlay(overlay_path, table_overlay(gray, dets, cal, layout))
    save_table(output, cal)
    click.echo(f"{method} table calibration from {len(cal.residuals)} tags: residual rms "
               f"{cal.rms_residual_mm:.2f} mm, max {cal.max_residual_mm:.2f} mm -> {output}")
    for r in cal.residuals:
        click.echo(f"  tag {r.id}: dx {r.dx_mm:+.2f} mm, dy {r.dy_mm:+.2f} mm")
    if not cal.maps_heights:
        click.echo("note: without --camera (and the projective method) this calibration maps "
                   "the table plane only; armsm pick needs the intrinsics to locate brick tops",
                   err=True)
