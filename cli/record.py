"""``armsm record``: write frames of any camera in the ``recorded://`` format."""

from __future__ import annotations

import click

from cli.options import POSITIVE


@click.command()
@click.option("--camera", "camera_uri", required=True, metavar="URI",
              help="Camera URI: opencv://0, sim://scene.yaml, recorded://DIR")
@click.option("--out", "out_dir", required=True, type=click.Path(file_okay=False),
              help="Output directory (created; must be empty).")
@click.option("--frames", type=click.IntRange(min=1), default=None,
              help="Number of frames (default: until the camera has no more).")
@click.option("--format", "image_format", type=click.Choice(["png", "jpg"]), default="png",
              show_default=True, help="Colour image format (depth is always 16-bit PNG).")
@click.option("--board", "board_text", default=None, metavar="COLSxROWS",
              help="Guided capture for armsm calibrate camera: keep only frames where this "
                   "chessboard (inner corners, 9x6) is seen whole and still; with "
                   "--until-coverage and/or --every.")
@click.option("--until-coverage", is_flag=True,
              help="With --board: keep a frame only when the board is in image cells (5 x 5) "
                   "no kept frame covers, and stop when every cell is covered.")
@click.option("--every", "every_s", type=POSITIVE,
              default=None, metavar="S",
              help="With --board: keep at most one frame every S seconds.")
@click.option("--max-frames", "max_seen", type=click.IntRange(min=1), default=None,
              help="With --board: give up after looking at this many camera frames.")
def record(camera_uri: str, out_dir: str, frames: int | None, image_format: str,
           board_text: str | None, until_coverage: bool, every_s: float | None,
           max_seen: int | None) -> None:
    """Record frames (colour, depth, ground truth, timestamps) from a camera.

    With --board, a guided capture of chessboard views: one line per kept frame on stderr
    (the cells it added, how many are covered, which are missing), then the coverage map
    (# covered, . missing); calibrate from the recording's images with armsm calibrate
    camera DIR/*.png."""
    import hal
    from cli.options import check_outputs, uri_paths
    from hal.camera import record as write

    check_outputs({"--out": out_dir}, uri_paths(camera_uri))
    guide = None
    if board_text is not None:
        from calib.guided import CoverageGuide
        from cli.calibrate import parse_board

        if not (until_coverage or every_s):
            raise click.UsageError("--board needs --until-coverage and/or --every S")
        guide = CoverageGuide(parse_board(board_text), until_coverage=until_coverage,
                              every_s=every_s or 0.0)
    elif until_coverage or every_s or max_seen:
        raise click.UsageError("--until-coverage, --every and --max-frames need --board")

    with hal.open_camera(camera_uri) as cam:
        source = cam
        if guide is not None:
            from calib.guided import GuidedCamera

            def kept(frame, decision, g):
                cells = " ".join(f"({i},{j})" for i, j in g.missing[:8])
                more = "..." if len(g.missing) > 8 else ""
                click.echo(f"kept frame {frame.index}: {len(decision.new_cells)} new cells, "
                           f"{len(g.covered)} of {g.grid[0] * g.grid[1]} covered"
                           + (f"; missing {cells}{more}" if g.missing else ""), err=True)

            source = GuidedCamera(cam, guide, on_keep=kept, max_frames=max_seen)
        n = write(source, out_dir, frames, image_format=image_format,
                  meta={"source": camera_uri})
    click.echo(f"recorded {n} frames to {out_dir}")
    if guide is not None:
        click.echo(f"coverage {len(guide.covered)} of {guide.grid[0] * guide.grid[1]} cells "
                   f"({guide.fraction:.0%})" + ("" if guide.complete or not until_coverage
                                               else ": incomplete, show the board in the "
                                                    "missing cells"))
        for line in guide.map().splitlines():
            click.echo(f"  {line}")
