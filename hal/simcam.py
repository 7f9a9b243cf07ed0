"""``sim://SCENE.yaml``: a camera that renders a scene (``vision.render``) frame by frame.

Scene file (YAML; mm, degrees, seconds)::

    version: 1
    fps: 30                 # frame timestamps are index / fps (virtual time, deterministic)
    frames: 90              # then read() returns None; omit for an endless stream
    seed: 0                 # noise
    depth: false            # also render a 16-bit depth image (mm)
    supersample: 2
    camera: {fx: 600, fy: 600, cx: 319.5, cy: 239.5, width: 640, height: 480,
             dist: [0, 0, 0, 0, 0], pose: {overhead: {center: [200, 0, 0], height: 500}}}
    table_z_mm: 0
    tags:   [{id: 0, x_mm: 150, y_mm: 150, yaw_deg: 0, size_mm: 30, velocity_mm_s: [0, 0]}]
    bricks: [{color: red, x_mm: 220, y_mm: -40, yaw_deg: 20}]
    effects: {noise_sigma: 2.0, blur_sigma_px: 0.0}

URI options override the file: ``sim://scene.yaml?frames=10&fps=15&seed=3``. Every frame carries
its exact ground truth (``CameraFrame.truth``).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import yaml

from hal.camera import Camera, CameraError, CameraFrame
from hal.uri import DeviceUri, parse_bool

SCENE_FILE_VERSION = 1


class SimCamera(Camera):
    """Renders ``scene`` through ``camera`` at ``fps``; see the module docstring."""

    def __init__(self, scene, camera, effects=None, *, fps: float = 30.0,
                 frames: int | None = None, seed: int = 0, depth: bool = False,
                 supersample: int = 2) -> None:
        if not fps > 0:
            raise CameraError(f"fps must be > 0, got {fps}")
        self.scene, self.camera, self.effects = scene, camera, effects
        self.fps, self.frames, self.depth, self.supersample = fps, frames, depth, supersample
        self.rng = np.random.default_rng(seed)
        self.index = 0

    def read(self) -> CameraFrame | None:
        from vision.render import render

        if self.frames is not None and self.index >= self.frames:
            return None
        t = self.index / self.fps
        image, truth, depth = render(self.scene.at(t), self.camera, self.effects,
                                     supersample=self.supersample, rng=self.rng,
                                     depth=self.depth)
        frame = CameraFrame(image, t, self.index, depth, truth)
        self.index += 1
        return frame


def load_scene_file(path: str | os.PathLike) -> dict:
    """The YAML document of a scene file, version-checked."""
    name = f"scene file {str(path)!r}"
    try:
        doc = yaml.safe_load(Path(path).read_text())
    except OSError as exc:
        raise CameraError(f"{name}: cannot read ({exc.strerror or exc})") from None
    except UnicodeDecodeError:
        raise CameraError(f"{name}: not a text (YAML) file") from None
    except yaml.YAMLError as exc:
        raise CameraError(f"{name}: not valid YAML ({exc})") from None
    if not isinstance(doc, dict):
        raise CameraError(f"{name}: not a mapping")
    if doc.get("version", SCENE_FILE_VERSION) != SCENE_FILE_VERSION:
        raise CameraError(f"{name}: version {doc.get('version')!r}, this armsm reads version "
                          f"{SCENE_FILE_VERSION}")
    return doc


def sim_camera_from_doc(doc: dict, **overrides) -> SimCamera:
    """A ``SimCamera`` from a scene document (see the module docstring)."""
    from vision.render import camera_from_dict, effects_from_dict, scene_from_dict

    try:
        scene = scene_from_dict(doc)
        cam = camera_from_dict(doc["camera"]) if "camera" in doc else None
        effects = effects_from_dict(doc.get("effects"))
    except (KeyError, TypeError, ValueError) as exc:
        raise CameraError(f"scene: {exc}") from None
    if cam is None:
        raise CameraError("scene: no 'camera' section")
    opts = {k: doc[k] for k in ("fps", "frames", "seed", "depth", "supersample") if k in doc}
    opts.update(overrides)
    return SimCamera(scene, cam, effects, **opts)


def open_sim(uri: DeviceUri) -> SimCamera:
    """``sim://path/to/scene.yaml?frames=N&fps=F&seed=S&depth=1``."""
    opts = uri.options_as({"frames": int, "fps": float, "seed": int, "depth": parse_bool,
                           "supersample": int})
    if not uri.target:
        raise CameraError(f"{uri.raw}: no scene file given (sim://scene.yaml)")
    return sim_camera_from_doc(load_scene_file(uri.target), **opts)
