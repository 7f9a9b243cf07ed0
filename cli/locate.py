"""``armsm locate``: arm-frame positions and yaws of the tags and bricks in an image, or in a
camera/recorded sequence (then tag centres are smoothed by the Kalman tracks)."""

from __future__ import annotations

import click

from cli.options import Finite, to_json


@click.command()
@click.argument("source", type=str)
@click.option("--table", "table_path", required=True, metavar="FILE",
              help="Table calibration file (armsm calibrate table).")
@click.option("--height", "height_mm", type=Finite(), default=0.0, show_default=True, metavar="MM",
              help="Height of the bricks' tops above the table (a brick's height).")
@click.option("--tag-height", "tag_height_mm", type=Finite(), default=0.0, show_default=True,
              metavar="MM", help="Height of the tags above the table.")
@click.option("--bricks/--no-bricks", default=True, show_default=True,
              help="Also find coloured bricks.")
@click.option("--decimate", type=Finite(min=1.0), default=1.0, show_default=True,
              help="Detector quad_decimate.")
@click.option("--frames", type=click.IntRange(min=1), default=None,
              help="For a camera URI: frames to use (default: all).")
@click.option("--json", "as_json", is_flag=True, help="Print one JSON list of objects.")
@click.option("--overlay", "overlay_path", default=None, metavar="FILE.png",
              help="Also draw the tags found and every object located, with its arm-frame mm, "
                   "on the image (a camera's last frame).")
def locate(source: str, table_path: str, height_mm: float, tag_height_mm: float,
           bricks: bool, decimate: float, frames: int | None, as_json: bool,
           overlay_path: str | None) -> None:
    """Locate tags and bricks in SOURCE: an image file, or a camera URI (recorded://DIR,
    sim://scene.yaml, opencv://0) whose frames are tracked and smoothed."""
    from calib.locate import locate_bricks, locate_tags, locate_tracks
    from calib.table import load_table
    from cli.calibrate import check_overlay
    from cli.detect import read_gray
    from cli.options import check_outputs, uri_paths
    from vision.bricks import default_config, detect_bricks, tag_exclusions
    from vision.detect import DetectorConfig, TagDetector

    check_overlay(overlay_path)
    check_outputs({"--overlay": overlay_path},
                  [table_path, *uri_paths(source)])
    cal = load_table(table_path)
    settings = DetectorConfig(family=cal.layout.family, quad_decimate=decimate)
    brick_height = height_mm
    if "://" not in source:
        import cv2

        gray = read_gray(source)
        cal.check_image_size((gray.shape[1], gray.shape[0]))
        dets = TagDetector(settings).detect(gray)
        found = locate_tags(cal, dets, tag_height_mm)
        color = cv2.imread(source, cv2.IMREAD_COLOR)
        picture = color if color is not None else gray
        if bricks:
            found += locate_bricks(cal, detect_bricks(color, default_config(),
                                                      tag_exclusions(dets)), brick_height)
    else:
        import hal
        from vision.pipeline import VisionConfig, VisionStep

        step = VisionStep(VisionConfig(detector=settings))
        corners: dict = {}
        last = None
        n = 0
        with hal.open_camera(source) as cam:
            while frames is None or n < frames:
                f = cam.read()
                if f is None:
                    break
                cal.check_image_size(f.size)
                res = step.step(f.image, f.timestamp)
                corners.update({d.id: d.corners for d in res.detections})
                last, n = (f, res), n + 1
        if last is None:
            raise ValueError(f"{source}: no frames")
        f, res = last
        picture, dets = f.image, res.detections
        need = step.config.tracker.min_hits
        if n < need and not res.tracks:
            raise ValueError(f"{source}: {n} frame{'' if n == 1 else 's'}, the tag tracks need "
                             f"at least {need} to confirm a tag (locate one image file instead)")
        tracks = [_TrackView(t.tag_id, t.center) for t in res.tracks]
        found = locate_tracks(cal, tracks, corners, tag_height_mm)
        if bricks:
            found += locate_bricks(cal, detect_bricks(f.image, default_config(),
                                                      tag_exclusions(res.detections)),
                                   brick_height)
    if overlay_path is not None:
        from cli.calibrate import write_overlay
        from vision.overlay import draw_located, draw_tags

        write_overlay(overlay_path, draw_located(draw_tags(picture, dets), found))
    if as_json:
        click.echo(to_json([o.as_dict() for o in found]))
        return
    for o in found:
        name = f"tag {o.id}" if o.kind == "tag" else f"{o.color} brick"
        click.echo(f"{name:>12}: x={o.x_mm:8.2f} y={o.y_mm:8.2f} mm  yaw={o.yaw_deg:7.2f} deg")


class _TrackView:
    def __init__(self, tag_id, center) -> None:
        self.id, self.center = tag_id, center
