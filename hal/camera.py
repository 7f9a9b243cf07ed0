"""Cameras: the ``Camera`` interface, ``recorded://DIR`` (the recorded-frame fake),
``opencv://N`` (a real camera through OpenCV) and the recorder that writes the recorded format.

A camera hands out ``CameraFrame``s: a BGR (or gray) uint8 image, an optional 16-bit depth image
in millimetres (0 = no measurement, ROS REP 118), a timestamp in seconds on the camera's clock,
a running index, and — for recorded and rendered frames — the ground truth that came with them.
``read()`` returns ``None`` when there is no frame (end of a recording, a camera that stopped
delivering); it never hangs.

Recorded format (version 1), a directory::

    meta.json      {"format": "armsm-recording", "version": 1, "width": W, "height": H, ...}
    frames.jsonl   one JSON object per frame: {"index", "t", "color", "depth"?, "truth"?}
    000000.png     colour frames (PNG or JPEG), 000000_depth.png 16-bit depth frames

``meta.json`` is written last and atomically, so a recording that was interrupted is refused.
"""

from __future__ import annotations

import json
import math
import os
from abc import ABC, abstractmethod
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from hal.atomic import write_text_atomic
from hal.clock import Clock, SystemClock
from hal.errors import HalError, UriError
from hal.uri import DeviceUri, parse_bool

if TYPE_CHECKING:
    from hal.camerainfo import CameraModel

RECORDING_FORMAT = "armsm-recording"
RECORDING_VERSION = 1


class CameraError(HalError):
    """A camera that cannot be opened, or a recording that is missing or malformed."""


@dataclass(frozen=True)
class CameraFrame:
    """One frame. ``image``: HxWx3 BGR or HxW gray uint8; ``depth``: HxW uint16 mm or None;
    ``timestamp``: seconds; ``truth``: ground truth dict (recorded/rendered frames) or None."""

    image: np.ndarray
    timestamp: float
    index: int
    depth: np.ndarray | None = None
    truth: dict | None = field(default=None, compare=False)

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) in pixels."""
        return int(self.image.shape[1]), int(self.image.shape[0])


class Camera(ABC):
    """A source of frames. Iterating yields frames until ``read()`` returns None."""

    @abstractmethod
    def read(self) -> CameraFrame | None:
        """The next frame, or None when there is none (end of stream, camera stopped)."""

    def close(self) -> None:  # noqa: B027 - optional hook
        """Release the device; safe to call twice."""

    def __iter__(self) -> Iterator[CameraFrame]:
        while (frame := self.read()) is not None:
            yield frame

    def __enter__(self) -> Camera:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# ---------------------------------------------------------------------------------------------
# recorded://
# ---------------------------------------------------------------------------------------------
class RecordedCamera(Camera):
    """Replays a recording in order, as fast as it is read (``speed=max``, the default) or at the
    recorded pace on ``clock`` (``speed=recorded``). ``loop=1`` starts again at the end, with
    timestamps and indices continuing to increase."""

    def __init__(self, directory: str | os.PathLike, *, realtime: bool = False,
                 loop: bool = False, clock: Clock | None = None) -> None:
        self.dir = Path(directory)
        if not self.dir.is_dir():
            raise CameraError(f"recording {str(self.dir)!r} is not a directory")
        meta_path = self.dir / "meta.json"
        if not meta_path.is_file():
            raise CameraError(f"{self.dir}: no meta.json (not a recording, or an unfinished one)")
        try:
            self.meta = json.loads(meta_path.read_text())
        except (OSError, ValueError) as exc:
            raise CameraError(f"{meta_path}: unreadable ({exc})") from None
        if not isinstance(self.meta, dict) or self.meta.get("format") != RECORDING_FORMAT:
            raise CameraError(f"{meta_path}: not an armsm recording")
        if self.meta.get("version") != RECORDING_VERSION:
            raise CameraError(f"{meta_path}: recording version {self.meta.get('version')!r}, "
                              f"this armsm reads version {RECORDING_VERSION}")
        self.entries = []
        try:
            with open(self.dir / "frames.jsonl") as fh:
                for n, line in enumerate(fh, 1):
                    if line.strip():
                        entry = json.loads(line)
                        if not isinstance(entry, dict) or "color" not in entry \
                                or "t" not in entry:
                            raise ValueError(f"line {n} lacks 'color' or 't'")
                        t = entry["t"]
                        if isinstance(t, bool) or not isinstance(t, (int, float)) \
                                or not math.isfinite(t) or not isinstance(entry["color"], str):
                            raise ValueError(f"line {n}: 't' must be a finite number and "
                                             "'color' a file name")
                        self.entries.append(entry)
        except (OSError, ValueError) as exc:
            raise CameraError(f"{self.dir}/frames.jsonl: {exc}") from None
        if isinstance(self.meta.get("frames"), int) and self.meta["frames"] != len(self.entries):
            raise CameraError(f"{self.dir}/frames.jsonl: {len(self.entries)} frames, meta.json "
                              f"says {self.meta['frames']} (an incomplete recording)")
        self.realtime, self.loop = realtime, loop
        self.clock = clock or SystemClock()
        self._pos = 0
        self._loops = 0
        self._t0: float | None = None

    def __len__(self) -> int:
        return len(self.entries)

    def _load(self, name: str, flags: int) -> np.ndarray:
        import cv2

        path = self.dir / name
        img = cv2.imread(str(path), flags)
        if img is None:
            raise CameraError(f"{path}: missing or unreadable frame")
        return img

    def read(self) -> CameraFrame | None:
        import cv2

        if self._pos >= len(self.entries):
            if not self.loop or not self.entries:
                return None
            self._pos = 0
            self._loops += 1
        e = self.entries[self._pos]
        self._pos += 1
        t = float(e["t"]) + self._loops * self._period()
        if self.realtime:
            t_rec = t - float(self.entries[0]["t"])
            if self._t0 is None:
                self._t0 = self.clock.now() - t_rec
            self.clock.sleep(self._t0 + t_rec - self.clock.now())
        depth = None
        if e.get("depth"):
            depth = self._load(e["depth"], cv2.IMREAD_UNCHANGED)
            if depth.dtype != np.uint16 or depth.ndim != 2:
                raise CameraError(f"{e['depth']}: depth must be 16-bit single channel")
        index = int(e.get("index", self._pos - 1)) + self._loops * len(self.entries)
        return CameraFrame(self._load(e["color"], cv2.IMREAD_UNCHANGED), t, index, depth,
                           e.get("truth"))

    def _period(self) -> float:
        """Duration of one pass, so looped timestamps keep increasing: last - first frame time
        plus one median frame interval."""
        ts = [float(e["t"]) for e in self.entries]
        gaps = sorted(b - a for a, b in zip(ts, ts[1:]))
        step = gaps[len(gaps) // 2] if gaps else 1.0 / 30.0
        return ts[-1] - ts[0] + (step if step > 0 else 1.0 / 30.0)


def open_recorded(uri: DeviceUri, clock: Clock | None = None) -> RecordedCamera:
    """``recorded://DIR?speed=max|recorded&loop=0|1`` (DIR relative or absolute)."""
    opts = uri.options_as({"speed": str, "loop": parse_bool})
    speed = opts.get("speed", "max")
    if speed not in ("max", "recorded"):
        raise UriError(f"{uri.raw}: speed must be 'max' or 'recorded'")
    if not uri.target:
        raise UriError(f"{uri.raw}: no directory given (recorded://path/to/recording)")
    return RecordedCamera(uri.target, realtime=speed == "recorded", loop=opts.get("loop", False),
                          clock=clock)


# ---------------------------------------------------------------------------------------------
# opencv://
# ---------------------------------------------------------------------------------------------
class OpenCVCamera(Camera):
    """A camera through ``cv2.VideoCapture`` (a device index or a video file/stream path).

    ``width``/``height`` request a resolution; ``calibration`` (a camera YAML file, see
    ``hal.camerainfo``) undistorts each frame. Timestamps: ``clock`` when the capture returns, minus
    ``latency_s`` — the camera's exposure-to-delivery delay (USB webcams: some 30-100 ms,
    measure it for yours), so that a frame's timestamp is its exposure time, which is when the
    track machine takes the arm's joints for it. Undistortion happens after the stamp.
    """

    def __init__(self, source: int | str, *, width: int | None = None, height: int | None = None,
                 undistort: tuple[np.ndarray, np.ndarray] | CameraModel | None = None,
                 clock: Clock | None = None, latency_s: float = 0.0) -> None:
        import cv2

        if not (math.isfinite(latency_s) and latency_s >= 0):
            raise CameraError(f"camera latency must be >= 0 s, got {latency_s!r}")
        self.latency_s = float(latency_s)

        self.cap = cv2.VideoCapture(source)
        if not self.cap.isOpened():
            raise CameraError(f"cannot open camera {source!r}")
        if width:
            self.cap.set(cv2.CAP_PROP_FRAME_WIDTH, width)
        if height:
            self.cap.set(cv2.CAP_PROP_FRAME_HEIGHT, height)
        self.clock = clock or SystemClock()
        self._undistort = undistort
        self._maps = None
        self._index = 0

    def read(self) -> CameraFrame | None:
        import cv2

        ok, img = self.cap.read()
        stamp = self.clock.now() - self.latency_s
        if not ok or img is None or img.size == 0:
            return None
        if self._undistort is not None:
            if self._maps is None:
                h, w = img.shape[:2]
                if isinstance(self._undistort, tuple):
                    k, d = self._undistort
                    self._maps = cv2.initUndistortRectifyMap(k, d, None, k, (w, h),
                                                             cv2.CV_16SC2)
                else:  # a hal.camerainfo.CameraModel: with its own lens model (fisheye too)
                    self._maps = self._undistort.undistort_maps(size=(w, h))
            img = cv2.remap(img, *self._maps, cv2.INTER_LINEAR)
        frame = CameraFrame(img, stamp, self._index)
        self._index += 1
        return frame

    def close(self) -> None:
        self.cap.release()


def open_opencv(uri: DeviceUri, clock: Clock | None = None) -> OpenCVCamera:
    """``opencv://0?width=640&height=480&calibration=camera.yaml&latency=0.05`` or
    ``opencv://path/video.mp4``."""
    opts = uri.options_as({"width": int, "height": int, "calibration": str, "latency": float})
    target = uri.target
    source: int | str = int(target) if target.isdigit() else target
    if source == "":
        raise UriError(f"{uri.raw}: no device index or path given (opencv://0)")
    undistort = None
    if "calibration" in opts:
        from hal.camerainfo import load_camera

        cam = load_camera(opts["calibration"])
        undistort = cam
    return OpenCVCamera(source, width=opts.get("width"), height=opts.get("height"),
                        undistort=undistort, clock=clock, latency_s=opts.get("latency", 0.0))


# ---------------------------------------------------------------------------------------------
# The recorder
# ---------------------------------------------------------------------------------------------
def record(camera: Camera, out_dir: str | os.PathLike, frames: int | None = None, *,
           image_format: str = "png", jpeg_quality: int = 92, meta: dict | None = None) -> int:
    """Write up to ``frames`` frames of ``camera`` (all of them if None) as a recording in
    ``out_dir`` (created; must be empty). Returns the number of frames written."""
    import cv2

    if image_format not in ("png", "jpg"):
        raise ValueError(f"image format must be png or jpg, not {image_format!r}")
    out = Path(out_dir)
    if out.exists() and any(out.iterdir()):
        raise CameraError(f"{out} exists and is not empty")
    out.mkdir(parents=True, exist_ok=True)
    n, size = 0, None
    params = [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality] if image_format == "jpg" else []
    with open(out / "frames.jsonl", "w") as index:
        while frames is None or n < frames:
            f = camera.read()
            if f is None:
                break
            size = size or f.size
            entry: dict = {"index": f.index, "t": f.timestamp, "color": f"{n:06d}.{image_format}"}
            if not cv2.imwrite(str(out / entry["color"]), f.image, params):
                raise CameraError(f"cannot write {out / entry['color']}")
            if f.depth is not None:
                entry["depth"] = f"{n:06d}_depth.png"
                cv2.imwrite(str(out / entry["depth"]), f.depth.astype(np.uint16))
            if f.truth is not None:
                entry["truth"] = f.truth
            index.write(json.dumps(entry) + "\n")
            n += 1
    info = {"format": RECORDING_FORMAT, "version": RECORDING_VERSION, "frames": n,
            "width": size[0] if size else None, "height": size[1] if size else None}
    write_text_atomic(out / "meta.json", json.dumps({**info, **(meta or {})}, indent=1))
    return n
