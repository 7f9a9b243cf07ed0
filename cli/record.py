"""``armsm record``: write frames of any camera in the ``recorded://`` format."""

from __future__ import annotations

import click


@click.command()
@click.option("--camera", "camera_uri", required=True, metavar="URI",
              help="Camera URI: opencv://0, sim://scene.yaml, recorded://DIR")
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False),
              help="Output directory (created; must be empty).")
@click.option("--frames", type=click.IntRange(min=1), default=None,
              help="Number of frames (default: until the camera has no more).")
@click.option("--format", "image_format", type=click.Choice(["png", "jpg"]), default="png",
              show_default=True, help="Colour image format (depth is always 16-bit PNG).")
def record(camera_uri: str, out_dir: str, frames: int | None, image_format: str) -> None:
    """Record frames (colour, depth, ground truth, timestamps) from a camera."""
    import hal
    from hal.camera import record as write

    with hal.open_camera(camera_uri) as cam:
        n = write(cam, out_dir, frames, image_format=image_format, meta={"source": camera_uri})
    click.echo(f"recorded {n} frames to {out_dir}")
