"""``armsm detect``: AprilTag detection on image files, as text or one JSON document.

Pixel coordinates are OpenCV's pixel-centre convention (centre of the top-left pixel = (0, 0));
corners are bottom-left, bottom-right, top-right, top-left of the upright tag; poses are mm in the
OpenCV camera frame, tag frame x right, y up, z out of the face (see ``vision.detect``).
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import click

from cli.options import POSITIVE, Finite, to_json
from vision.families import FAMILIES

if TYPE_CHECKING:  # the detector, numpy and OpenCV load when a command detects
    import numpy as np

    from vision.detect import TagDetection


def read_gray(path: str) -> np.ndarray:
    """Decode an image file to 8-bit grey (JPEG: the luma plane, like the C library's decoder)."""
    import cv2
    import numpy as np

    try:
        data = Path(path).read_bytes()
    except OSError as exc:
        raise ValueError(f"cannot read image {path}: {exc.strerror or exc}") from exc
    image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_GRAYSCALE) if data else None
    if image is None:
        raise ValueError(f"cannot read image {path}: not an image format OpenCV can decode")
    return image


def detection_to_dict(det: TagDetection) -> dict[str, Any]:
    """JSON-ready dict: id, family, center, corners, decision_margin, hamming, angle_deg[, pose]."""
    out: dict[str, Any] = {
        "id": det.id,
        "family": det.family,
        "center": [round(v, 4) for v in det.center],
        "corners": [[round(x, 4), round(y, 4)] for x, y in det.corners],
        "decision_margin": round(det.decision_margin, 3),
        "hamming": det.hamming,
        "angle_deg": round(det.angle_deg, 3),
    }
    if det.pose is not None:
        out["pose"] = {
            "R": [[round(v, 6) for v in row] for row in det.pose.R],
            "t_mm": [round(v, 3) for v in det.pose.t_mm],
        }
    return out


def _text_line(det: TagDetection) -> str:
    pts = " ".join(f"({x:.2f}, {y:.2f})" for x, y in det.corners)
    line = (f"  id {det.id}  center ({det.center[0]:.2f}, {det.center[1]:.2f})  corners {pts}"
            f"  margin {det.decision_margin:.1f}  angle {det.angle_deg:.1f} deg")
    if det.pose is not None:
        x, y, z = det.pose.t_mm
        line += f"  t_mm ({x:.1f}, {y:.1f}, {z:.1f})"
    return line


@click.command("detect")
@click.argument("images", nargs=-1, required=True, metavar="IMAGE...")
@click.option("--json", "as_json", is_flag=True, help="Print one JSON document (a list per image).")
@click.option("--family", type=click.Choice(FAMILIES), default="tag36h11", show_default=True)
@click.option("--decimate", type=Finite(min=1.0), default=2.0, show_default=True,
              help="quad_decimate: 1 = full resolution (finds smaller tags, slower).")
@click.option("--sigma", type=Finite(min=0.0), default=0.0, show_default=True,
              help="quad_sigma blur, px.")
@click.option("--sharpening", type=Finite(min=0.0), default=0.25, show_default=True,
              help="decode_sharpening.")
@click.option("--min-white-black-diff", "white_black", type=click.IntRange(0, 255), default=10,
              show_default=True, metavar="GREY",
              help="Leave out regions whose grey range is below this (the library's 5 is "
                   "slower on noisy images).")
@click.option("--no-refine-edges", is_flag=True, help="Do not snap edges to image gradients.")
@click.option("--camera", "camera_file", type=str, default=None, metavar="FILE",
              help="ROS camera_calibration YAML (intrinsics) for a pose; needs --tag-size.")
@click.option("--tag-size", "tag_size_mm", type=POSITIVE, default=None, metavar="MM",
              help="Black-square edge of the tag, mm; needs --camera.")
@click.option("--overlay", "overlay_path", default=None, metavar="FILE.png",
              help="Also draw the tags found (outline, corners 0 and 1, id) on the image "
                   "(one IMAGE).")
def detect(images: tuple[str, ...], as_json: bool, family: str, decimate: float, sigma: float,
           sharpening: float, white_black: int, no_refine_edges: bool, camera_file: str | None,
           tag_size_mm: float | None, overlay_path: str | None) -> None:
    """Detect AprilTags in IMAGE files (pixels: OpenCV pixel-centre convention; pose: mm)."""
    import numpy as np

    from cli.calibrate import check_overlay
    from cli.options import check_outputs

    if overlay_path is not None and len(images) != 1:
        raise click.UsageError("--overlay draws one image: give one IMAGE")
    check_overlay(overlay_path)
    check_outputs({"--overlay": overlay_path}, [*images, camera_file])

    from calib.files import load_camera
    from vision.detect import DetectorConfig, TagDetector

    if (camera_file is None) != (tag_size_mm is None):
        raise click.UsageError("--camera and --tag-size go together")
    camera = size = None
    if camera_file is not None:
        model = load_camera(camera_file)
        camera, size = model.params, (model.width, model.height)
        if np.any(np.abs(model.distortion) > 1e-12):
            click.echo("armsm: warning: the pose ignores lens distortion "
                       "(detect on rectified images for an exact pose)", err=True)
    detector = TagDetector(DetectorConfig(
        family=family, quad_decimate=decimate, quad_sigma=sigma,
        refine_edges=not no_refine_edges, decode_sharpening=sharpening,
        min_white_black_diff=white_black,
    ))
    results = []
    for path in images:
        gray = read_gray(path)
        if size is not None and all(size) and (gray.shape[1], gray.shape[0]) != size:
            raise ValueError(f"image {path} is {gray.shape[1]}x{gray.shape[0]} but the camera "
                             f"calibration is for {size[0]}x{size[1]}")
        dets = detector.detect(gray, camera=camera, tag_size_mm=tag_size_mm)
        if overlay_path is not None:
            from cli.calibrate import write_overlay
            from vision.overlay import draw_tags

            write_overlay(overlay_path, draw_tags(gray, dets))
        if as_json:
            results.append({"image": path, "tags": [detection_to_dict(d) for d in dets]})
            continue
        click.echo(f"{path}: {len(dets)} tag{'' if len(dets) == 1 else 's'}")
        for det in dets:
            click.echo(_text_line(det))
    if as_json:
        click.echo(to_json(results, indent=2))
