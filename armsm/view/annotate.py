"""The overlays of a view's camera image, captured on the machine's thread and drawn on the
server's: ``capture(machine)`` takes references to what the machine last saw and decided (no
copying, no drawing) and returns ``draw(image) -> image``, which ``armsm.view.model.ViewModel``
runs when a page takes the frame. Pixels are pixel-centre image coordinates; positions in
labels are arm-frame mm."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

Draw = Callable[[Any], Any]


def pick_overlay(machine: Any) -> Draw:
    """The pick machine's last observation (tags and bricks located, with their arm-frame mm),
    the plan's move targets (projected through the table calibration; the current one in
    red), and a status block (time, state, placed)."""
    obs = machine.observation
    plan, index, table = machine.plan, machine.index, machine.table
    lines = [f"t={machine.now:7.2f} s  {machine.state}", f"placed {len(machine.placed)}"]

    def draw(image: Any) -> Any:
        from vision.overlay import draw_located, draw_targets, draw_text

        img = image
        if obs is not None:
            img = draw_located(img, [*obs.tags, *obs.bricks])
        if plan is not None and plan.steps and table is not None:
            moves = [(i, s) for i, s in enumerate(plan.steps) if s.kind == "move"]
            try:
                uv = table.table_to_pixel([s.target[:3] for _, s in moves])
            except Exception:  # noqa: BLE001 - a target the calibration cannot map: no marks
                uv = []
            current = next((k for k, (i, _) in enumerate(moves) if i >= index), None)
            img = draw_targets(img, uv, [s.note for _, s in moves], current)
        return draw_text(img, lines)

    return draw


def track_overlay(machine: Any) -> Draw:
    """The track machine's view: every tag found this frame (outline and id), the followed tag's
    track, the image-centre target with the centring error, the depth read under the tag, and a
    status block (time, state, grasps)."""
    res, track, error = machine.result, machine.track, machine.error_px
    centre = machine.config.image_centre_px
    depth = None if track is None else track.depth
    lines = [f"t={machine.now:7.2f} s  {machine.state}", f"grasps {machine.grasps}"]
    if depth is not None and getattr(depth, "valid", False):
        lines.append(f"depth {depth.mm:.0f} mm")

    def draw(image: Any) -> Any:
        from vision.overlay import draw_centring, draw_depth, draw_tags, draw_text, draw_tracks

        img = image
        if res is not None:
            img = draw_tags(img, res.detections)
        if track is not None:
            img = draw_tracks(img, [{"id": track.tag_id, "center": track.center,
                                     "velocity": track.velocity,
                                     "is_stationary": track.stationary}])
            img = draw_depth(img, track.center, depth)
        img = draw_centring(img, None if track is None else track.center, centre, error)
        return draw_text(img, lines)

    return draw


def tags_overlay(detections: Sequence[Any], located: Sequence[Any] = (),
                 lines: Sequence[str] = ()) -> Draw:
    """Tags found in a frame (outlines, ids) and, with a table calibration, the tags and bricks
    located in the arm frame (mm): the camera preview (``armsm view --camera``) and a camera
    process."""

    def draw(image: Any) -> Any:
        from vision.overlay import draw_located, draw_tags, draw_text

        img = draw_tags(image, detections)
        if located:
            img = draw_located(img, located)
        return draw_text(img, list(lines)) if lines else img

    return draw


def camera_overlay(machine: Any) -> Draw:
    """A camera process (``armsm.bus.camera.CameraNode``) or the preview
    (``armsm.view.preview.Preview``): the latest frame's tags and, with a table calibration,
    the tags and bricks located in the arm frame."""
    res, obs = machine.result, machine.observation
    located = [*obs.tags, *obs.bricks] if obs is not None else []
    lines = [f"t={machine.now:7.2f} s  frame {machine.frames}",
             f"{0 if res is None else len(res.detections)} tags"
             + (f", {len(obs.bricks)} bricks" if obs is not None else "")]
    for det in ([] if res is None else res.detections)[:6]:
        if det.pose is not None:  # intrinsics and a tag size given: the camera's distance
            x, y, z = det.pose.t_mm
            lines.append(f"tag {det.id}: {(x * x + y * y + z * z) ** 0.5:.0f} mm away")
    return tags_overlay(() if res is None else res.detections, located, lines)


#: the overlay of each machine by ``MachineBase.NAME``
OVERLAYS: dict[str, Callable[[Any], Draw]] = {"pick": pick_overlay, "track": track_overlay,
                                              "camera": camera_overlay,
                                              "preview": camera_overlay}
