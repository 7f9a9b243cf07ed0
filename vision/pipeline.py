"""The per-frame vision step: detect AprilTags, track them, read depth under each track.

``VisionStep(config).step(image, timestamp, depth=None) -> VisionResult``. Pure: images and
timestamps (seconds, from the caller's monotonic clock) come in, frozen results come out; nothing
here reads a clock (pass ``timer`` to get detection times), sleeps or does I/O.

Frames and units (``shared/reference/frames.md``): image points are pixels in OpenCV's
pixel-centre convention (centre of the top-left pixel at (0, 0), u right, v down); windows are
integer pixel bounds ``(x0, y0, x1, y1)``, half-open like ``image[y0:y1, x0:x1]``; velocities are
px/s; depth is in mm along the optical axis; poses (when ``camera`` and ``tag_size_mm`` are set)
are as in :mod:`vision.detect`.

ROI tracking. While tracks are held, tags are searched only in a window around each live track
(tentative ones included) at its position predicted to this frame's timestamp. The window is a
square of half-width::

    r + max(roi_margin_px, 8 * quad_decimate) + roi_margin_sigma * sigma_pos + |v| * dt

``r``: circumradius of the tag's last detected corners about its centre (px; holds any rotation);
``sigma_pos``: sqrt of the largest eigenvalue of the predicted 2x2 position covariance (px);
``|v| * dt``: the distance the track moves this frame (px), so a tag that stops or turns is still
covered. Overlapping windows are merged, all are clipped to the image. ``roi_margin_px`` is
raised to at least 8 * quad_decimate: the detector's decimation and threshold tiles then see the
same pixels around the tag as in the full frame. Two ways to search the windows (``roi_method``):

* ``"crop"`` (default): one call per window on a crop that starts on the detector's grid
  (``TagDetector.detect(roi=...)``): the cost follows the windows' area. The same tags are found,
  but the C library's float32 quad fitting on crop-relative coordinates rounds differently and
  now and then picks other edge points: corners then move by up to ~0.15 px, centres by ~0.05 px
  (measured on rendered tags; most agree to 1e-4 px), a small jump every full-frame pass, well
  inside the corners' error against the truth (median ~0.2 px on rendered noisy frames).
* ``"mask"``: one detector call on a full-size image that is black outside the windows. Same
  pixel coordinates and image size as the full frame, so every detection is bit-identical to the
  full-frame one; but it costs at least the detector's pass over a blank full-size image, about
  as much as a full pass since ``min_white_black_diff`` 10 made full passes over noisy images
  cheap (benchmarks/bench_vision_hd.py: at 1280 x 720 with 5 tags, 94-98 fps against 108-110
  with no ROI; the crop method 142-150).

A track whose latest misses were all detections gated out by the tracker (the tag moved other
than predicted) also gets a window around its latest detected centre. A full-frame pass is made
instead when ROI tracking is off, no track is held, a track ended in the previous step (other
than by relocation, which starts a new track at the detection at once), a live track's id went
undetected in a frame of its current miss streak (it may be outside its window),
``full_frame_every`` frames have passed since the last full pass (this is how tags that newly
enter the view, or come back after their track ended, are found: up to ``full_frame_every - 1``
frames late), the merged windows cover more than ``roi_max_area_fraction`` of the image (a
full pass is about as cheap then), or, with the crop method, there are more than
``roi_max_windows`` of them (each detector call has its fixed cost: at 1280 x 720 with 20 tags,
20 windows cost more than one full pass, benchmarks/bench_vision_hd.py). The area test is made
as early as it can be: when the windows' exact union (before merging, which only grows it) is
already over the limit, no merging is done. When the planning gives up on the area or the
window count several times in a row, it backs off: the first three times in a row it plans
again on the next frame (young tracks' windows are wide until their velocity settles), then it
waits 1, 2, 4, 8 frames (at most ``full_frame_every - 1``), making full passes with the same
reason — with many tags in view the planning would otherwise be paid on every frame only to
give up again (benchmarks/bench_vision_hd.py, 50 tags). Windows that do, or a track that ends,
start the count again. No tag is missed by it; only the windows' saving is put off.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from vision.depth import DepthReading, depth_at
from vision.detect import DetectorConfig, TagDetection, TagDetector, camera_tuple
from vision.tracks import TagTrack, TagTracker, TrackerConfig, largest_std

Window = tuple[int, int, int, int]
#: plannings in a row that may give up (area, window count) before the planning backs off
GIVE_UPS_BEFORE_BACKOFF = 3
_DEPTH_DTYPES = (np.dtype(np.uint16), np.dtype(np.float32), np.dtype(np.float64))


@dataclass(frozen=True)
class DepthConfig:
    """Arguments of :func:`vision.depth.depth_at` used for every track (see there): window growth
    ``start_radius``..``max_radius`` px until ``min_valid`` valid pixels; ``scale_mm`` mm per stored
    unit (uint16 mm: 1.0; REP 118 float metres: 1000.0); valid range ``min_mm``..``max_mm``."""

    min_valid: int = 5
    start_radius: int = 1
    max_radius: int = 15
    scale_mm: float = 1.0
    min_mm: float = 50.0
    max_mm: float = 10000.0


@dataclass(frozen=True)
class VisionConfig:
    """Configuration of :class:`VisionStep` (see the module doc for the ROI rules).

    ``full_frame_every``: a full-frame pass at least every this many frames (1 = always);
    ``roi_margin_px``: fixed window margin beyond the tag's circumradius, px (raised to
    8 * quad_decimate if smaller, see ``roi_fixed_margin_px``);
    ``roi_margin_sigma``: extra margin in std of the predicted position; ``roi_method``: "mask" or
    "crop" (see the module doc); ``roi_max_area_fraction``: above this share of the image covered
    by windows, search the full frame; ``roi_max_windows``: with more windows than this after
    merging, the crop method searches the full frame instead; ``camera`` (fx, fy, cx, cy px,
    pixel-centre principal point; stored as that tuple) and ``tag_size_mm`` (black-square edge,
    mm): give both for detection poses; ``depth``: how depth is read under each track.
    """

    detector: DetectorConfig = field(default_factory=DetectorConfig)
    tracker: TrackerConfig = field(default_factory=TrackerConfig)
    roi_tracking: bool = True
    full_frame_every: int = 10
    roi_margin_px: float = 24.0
    roi_margin_sigma: float = 4.0
    roi_method: str = "crop"
    roi_max_area_fraction: float = 0.5
    roi_max_windows: int = 8
    camera: Any = None
    tag_size_mm: float | None = None
    depth: DepthConfig = field(default_factory=DepthConfig)

    @property
    def roi_fixed_margin_px(self) -> float:
        """The fixed window margin used: ``roi_margin_px``, at least 8 * quad_decimate px."""
        return max(float(self.roi_margin_px), 8.0 * self.detector.quad_decimate)

    def __post_init__(self) -> None:
        if int(self.full_frame_every) != self.full_frame_every or self.full_frame_every < 1:
            raise ValueError(f"full_frame_every must be an integer >= 1, "
                             f"got {self.full_frame_every!r}")
        if not (math.isfinite(self.roi_margin_px) and self.roi_margin_px >= 0):
            raise ValueError(f"roi_margin_px must be finite and >= 0, got {self.roi_margin_px!r}")
        if not (math.isfinite(self.roi_margin_sigma) and self.roi_margin_sigma >= 0):
            raise ValueError(f"roi_margin_sigma must be finite and >= 0, "
                             f"got {self.roi_margin_sigma!r}")
        if self.roi_method not in ("mask", "crop"):
            raise ValueError(f"roi_method must be 'mask' or 'crop', got {self.roi_method!r}")
        if not 0.0 < self.roi_max_area_fraction <= 1.0:
            raise ValueError(f"roi_max_area_fraction must be in (0, 1], "
                             f"got {self.roi_max_area_fraction!r}")
        if (not isinstance(self.roi_max_windows, int) or isinstance(self.roi_max_windows, bool)
                or self.roi_max_windows < 1):
            raise ValueError(f"roi_max_windows must be an integer >= 1, "
                             f"got {self.roi_max_windows!r}")
        if (self.camera is None) != (self.tag_size_mm is None):
            raise ValueError("give both camera and tag_size_mm for poses, or neither")
        if self.camera is not None:  # checked here rather than on the first frame
            object.__setattr__(self, "camera", camera_tuple(self.camera))
            size = float(self.tag_size_mm)
            if not (math.isfinite(size) and size > 0):
                raise ValueError(f"tag_size_mm must be > 0, got {self.tag_size_mm!r}")


@dataclass(frozen=True, eq=False)
class TrackedTag:
    """Snapshot of one track after a step (the tracker's objects change in place; this does not).

    ``center`` (u, v) px and ``velocity`` px/s, filtered, at the step's timestamp; ``covariance``:
    4 x 4 of [u, v, du/dt, dv/dt] (px^2, px^2/s, px^2/s^2); ``stationary``: ``is_stationary()``
    with the tracker config's defaults; ``last_seen``: time (s) of the last accepted measurement;
    ``end_reason``: None, "missed" or "relocated"; ``depth``: reading at ``center`` when a depth
    image was given (invalid, ``mm=None``, when the centre lies outside the image).
    """

    tag_id: Any
    serial: int
    center: tuple[float, float]
    velocity: tuple[float, float]
    covariance: np.ndarray
    stationary: bool
    hits: int
    missed: int
    age: int
    last_seen: float
    end_reason: str | None = None
    depth: DepthReading | None = None

    @property
    def speed(self) -> float:
        """|velocity|, px/s."""
        return math.hypot(*self.velocity)

    @property
    def center_sigma_px(self) -> float:
        """Std of the centre along its least certain direction, px."""
        return _largest_sigma(self.covariance[:2, :2])

    @classmethod
    def of(cls, track: TagTrack, depth: DepthReading | None = None) -> TrackedTag:
        cov = track.covariance
        cov.setflags(write=False)
        return cls(track.tag_id, track.serial, track.center, track.velocity, cov,
                   track.is_stationary(), track.hits, track.missed, track.age, track.last_seen,
                   track.end_reason, depth)


@dataclass(frozen=True)
class VisionDiagnostics:
    """How a frame was searched. ``frame``: step index (0-based); ``full_frame``: whole image
    searched; ``reason``: why ("roi" for window search; for full passes "roi_off", "no_tracks",
    "track_lost", "track_missed", "periodic", "roi_area", "roi_windows", see the module doc);
    ``rois``: the windows searched, (x0, y0, x1, y1) px half-open (the whole image on a full pass);
    ``searched_fraction``: their area over the image's; ``detect_s``: seconds spent on grey
    conversion and detection (None without a ``timer``)."""

    frame: int
    full_frame: bool
    reason: str
    rois: tuple[Window, ...]
    searched_fraction: float
    detect_s: float | None


@dataclass(frozen=True)
class VisionResult:
    """One step's output. ``detections``: sorted by id, then centre (y, x); ``tracks``: live
    confirmed tracks, sorted by serial; ``lost``: tracks that ended in this step."""

    timestamp: float
    detections: tuple[TagDetection, ...]
    tracks: tuple[TrackedTag, ...]
    lost: tuple[TrackedTag, ...]
    diagnostics: VisionDiagnostics

    def track(self, tag_id: Any) -> TrackedTag | None:
        """The confirmed track of ``tag_id`` in this result, or None."""
        return next((tr for tr in self.tracks if tr.tag_id == tag_id), None)


def _largest_sigma(p2: np.ndarray) -> float:
    return largest_std(float(p2[0, 0]), 0.5 * float(p2[0, 1] + p2[1, 0]), float(p2[1, 1]))


def _union_area(boxes: list[Window], w: int, h: int) -> int:
    """Pixels of a w x h image covered by at least one of the half-open ``boxes`` (exact: a
    coordinate-compressed raster of their edges)."""
    b = np.asarray(boxes, dtype=np.int64).reshape(-1, 4)
    # sorted(set(...)), not np.unique: its first call imports numpy.ma (~50 ms, a first-frame stall)
    xs = np.array(sorted(set(b[:, [0, 2]].ravel().tolist())), dtype=np.int64)
    ys = np.array(sorted(set(b[:, [1, 3]].ravel().tolist())), dtype=np.int64)
    cover = np.zeros((len(ys), len(xs)), dtype=np.int32)
    i0, i1 = np.searchsorted(ys, b[:, 1]), np.searchsorted(ys, b[:, 3])
    j0, j1 = np.searchsorted(xs, b[:, 0]), np.searchsorted(xs, b[:, 2])
    for a, c, d, e in zip(i0.tolist(), i1.tolist(), j0.tolist(), j1.tolist(), strict=True):
        cover[a:c, d:e] = 1
    return int((cover[:-1, :-1] * np.outer(np.diff(ys), np.diff(xs))).sum())


def _gray(image: np.ndarray) -> np.ndarray:
    """2-D uint8 grey from grey or BGR (already checked)."""
    if image.ndim == 2:
        return image
    import cv2  # here, not at the top: ``armsm graph`` loads this module's configuration

    return cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_BGR2GRAY)


def _check_image(image: Any) -> tuple[int, int]:
    if image is None:
        raise ValueError("image is None (was the frame read?)")
    if not isinstance(image, np.ndarray):
        raise ValueError(f"image must be a numpy array, got {type(image).__name__}")
    if image.dtype != np.uint8:
        raise ValueError(f"image must be uint8 (grey or BGR), got dtype {image.dtype}")
    if not (image.ndim == 2 or (image.ndim == 3 and image.shape[2] == 3)) or image.size == 0:
        raise ValueError(f"image must be non-empty 2-D grey (H, W) or BGR (H, W, 3), "
                         f"got shape {image.shape}")
    return int(image.shape[0]), int(image.shape[1])


def _check_depth(depth: Any, shape: tuple[int, int]) -> np.ndarray:
    if not isinstance(depth, np.ndarray):
        raise ValueError(f"depth must be a numpy array, got {type(depth).__name__}")
    if depth.dtype not in _DEPTH_DTYPES:
        raise ValueError(f"depth must be uint16 (mm) or float32/float64 (unit from "
                         f"DepthConfig.scale_mm), got dtype {depth.dtype}")
    if depth.shape != shape:
        raise ValueError(f"depth shape {depth.shape} differs from the image's {shape} "
                         f"(give a depth image registered to the colour image)")
    return depth


def merge_windows(windows: list[Window]) -> list[Window]:
    """Merge overlapping half-open windows (x0, y0, x1, y1) into their bounding boxes until none
    overlap; sorted by (y0, x0).

    The result is the one of merging any overlapping pair until none is left (each merge is
    forced: bounding boxes only grow). Computed in plain Python, a pass at a time: each window
    joins the first merged box it overlaps, and passes repeat until one merges nothing (20
    windows of a 1280 x 720 frame: 0.10-0.18 ms, against 0.3-1.0 ms with numpy's pairwise
    overlap matrices and a union-find)."""
    boxes = [(int(a), int(b), int(c), int(d)) for a, b, c, d in windows]
    changed = len(boxes) > 1
    while changed:
        changed = False
        out: list[list[int]] = []
        for a0, b0, a1, b1 in boxes:
            for g in out:
                if a0 < g[2] and g[0] < a1 and b0 < g[3] and g[1] < b1:
                    g[0], g[1] = min(g[0], a0), min(g[1], b0)
                    g[2], g[3] = max(g[2], a1), max(g[3], b1)
                    changed = True
                    break
            else:
                out.append([a0, b0, a1, b1])
        boxes = [(g[0], g[1], g[2], g[3]) for g in out]
    return sorted(boxes, key=lambda w: (w[1], w[0]))


class VisionStep:
    """Detection + tracking + depth, one call per frame (see the module doc).

    ``timer``: optional monotonic clock (s) used only to fill ``diagnostics.detect_s``, e.g.
    ``time.perf_counter``. Not thread-safe: one caller per instance.
    """

    def __init__(self, config: VisionConfig | None = None, *,
                 timer: Callable[[], float] | None = None) -> None:
        self.config = config or VisionConfig()
        self._detector = TagDetector(self.config.detector)
        self._align = self.config.detector.roi_alignment()
        self._timer = timer
        self._depth_kw = asdict(self.config.depth)
        self._buffer: np.ndarray | None = None
        self.reset()

    @property
    def tracker(self) -> TagTracker:
        """The underlying tracker (live ``TagTrack`` objects, ``predict``)."""
        return self._tracker

    def reset(self) -> None:
        """Forget all tracks and timing state."""
        self._tracker = TagTracker(self.config.tracker)
        self._radius: dict[Any, float] = {}  # tag id -> circumradius of its last detection, px
        self._last_det: dict[Any, tuple[float, float]] = {}  # tag id -> its last detected centre
        self._frame = 0
        self._since_full = 0
        self._lost_last = False
        self._gave_up: str | None = None  # the last planning's "roi_area" / "roi_windows"
        self._give_ups = 0  # plannings in a row that gave up
        self._replan_in = 0  # frames left before planning again (the back-off, module doc)

    def step(self, image: np.ndarray, timestamp: float,
             depth: np.ndarray | None = None) -> VisionResult:
        """Process one frame: ``image`` 2-D uint8 grey or H x W x 3 uint8 BGR; ``timestamp`` s,
        finite and later than the previous step's; ``depth`` optional H x W depth image registered
        to ``image`` (uint16 mm, or float with ``DepthConfig.scale_mm``).

        Raises ValueError (and leaves the state unchanged) for a bad image, depth or timestamp.
        """
        t = float(timestamp)
        if not math.isfinite(t):
            raise ValueError(f"timestamp must be finite seconds, got {timestamp!r}")
        last = self._tracker.time
        if last is not None and not t > last:
            raise ValueError(f"timestamps must increase: got {t} s after {last} s")
        shape = _check_image(image)
        if depth is not None:
            depth = _check_depth(depth, shape)

        full, reason, windows = self._plan(t, shape)
        t0 = self._timer() if self._timer else None
        detections = self._detect(image, windows if not full else None)
        detect_s = self._timer() - t0 if self._timer else None

        confirmed = self._tracker.update(detections, t)
        lost = self._tracker.lost
        for det in detections:
            cu, cv = det.center
            self._radius[det.id] = max(math.hypot(u - cu, v - cv) for u, v in det.corners)
            self._last_det[det.id] = det.center
        for tr in lost:
            if self._tracker.get(tr.tag_id) is None:
                self._radius.pop(tr.tag_id, None)
                self._last_det.pop(tr.tag_id, None)

        if depth is None:
            tracks = tuple(TrackedTag.of(tr) for tr in confirmed)
        else:
            readings = self._depths(depth, confirmed)
            tracks = tuple(TrackedTag.of(tr, d) for tr, d in zip(confirmed, readings, strict=True))
        h, w = shape
        rois = ((0, 0, w, h),) if full else tuple(windows)
        area = sum((x1 - x0) * (y1 - y0) for x0, y0, x1, y1 in rois)
        diag = VisionDiagnostics(self._frame, full, reason, rois, area / float(w * h), detect_s)
        self._frame += 1
        self._since_full = 0 if full else self._since_full + 1
        # a relocated track is replaced at once by a new one at its detection: nothing to find
        self._lost_last = any(tr.end_reason != "relocated" for tr in lost)
        if self._lost_last:  # fewer tracks: the windows may do now
            self._give_ups = self._replan_in = 0
        return VisionResult(t, tuple(detections), tracks,
                            tuple(TrackedTag.of(tr) for tr in lost), diag)

    # --- internals ---
    def _plan(self, t: float, shape: tuple[int, int]) -> tuple[bool, str, list[Window]]:
        cfg = self.config
        live = self._tracker.tracks
        if not cfg.roi_tracking:
            return True, "roi_off", []
        if not live:
            return True, "no_tracks", []
        if self._lost_last:
            return True, "track_lost", []
        # a track whose misses were all gated-out detections is still seen: search around its
        # latest detection too; one with no detection at all may be anywhere: full pass
        if any(tr.missed and (tr.rejections < tr.missed or tr.tag_id not in self._last_det)
               for tr in live):
            return True, "track_missed", []
        if self._since_full + 1 >= cfg.full_frame_every:
            return True, "periodic", []
        if self._replan_in > 0:  # the planning gave up lately: do not pay it again yet
            self._replan_in -= 1
            return True, self._gave_up, []
        h, w = shape
        limit = cfg.roi_max_area_fraction * w * h
        boxes = []
        covered = 0  # px: sum of the windows' clipped areas, an upper bound on their union
        for tr in live:
            u, v, sigma, speed = tr.predicted_window(t)
            half = (self._radius.get(tr.tag_id, 0.0) + cfg.roi_fixed_margin_px
                    + cfg.roi_margin_sigma * sigma + speed * (t - tr.last_time))
            centres = [(u, v)] + ([self._last_det[tr.tag_id]] if tr.missed else [])
            for cu, cv in centres:
                x0, y0 = max(math.floor(cu - half), 0), max(math.floor(cv - half), 0)
                x1, y1 = min(math.ceil(cu + half) + 1, w), min(math.ceil(cv + half) + 1, h)
                if x1 > x0 and y1 > y0:
                    boxes.append((x0, y0, x1, y1))
                    covered += (x1 - x0) * (y1 - y0)
        if covered > limit and _union_area(boxes, w, h) > limit:
            # merging only grows the area: the windows would cover too much, stop here
            return self._give_up("roi_area")
        windows = merge_windows(boxes)
        area = sum((x1 - x0) * (y1 - y0) for x0, y0, x1, y1 in windows)
        if area > limit:
            return self._give_up("roi_area")
        if cfg.roi_method == "crop" and len(windows) > cfg.roi_max_windows:
            return self._give_up("roi_windows")
        self._give_ups = 0
        return False, "roi", windows

    def _give_up(self, reason: str) -> tuple[bool, str, list[Window]]:
        """A full pass for ``reason``; after the third in a row, none of the planning for the
        next 1, 2, 4, 8... frames (the back-off, module doc)."""
        self._gave_up = reason
        self._give_ups += 1
        n = self._give_ups - GIVE_UPS_BEFORE_BACKOFF
        self._replan_in = 0 if n <= 0 else min(2 ** (n - 1), self.config.full_frame_every - 1)
        return True, reason, []

    def _detect(self, image: np.ndarray, windows: list[Window] | None) -> list[TagDetection]:
        cfg = self.config
        kw = {"camera": cfg.camera, "tag_size_mm": cfg.tag_size_mm}
        if windows is None:
            return self._detector.detect(_gray(image), **kw)
        if cfg.roi_method == "mask":
            buf = self._mask_buffer(image.shape[:2])
            for x0, y0, x1, y1 in windows:
                buf[y0:y1, x0:x1] = _gray(image[y0:y1, x0:x1])
            found = self._detector.detect(buf, **kw)
            return [d for d in found if any(x0 - 0.5 <= d.center[0] < x1 - 0.5
                                            and y0 - 0.5 <= d.center[1] < y1 - 0.5
                                            for x0, y0, x1, y1 in windows)]
        if image.ndim == 2:
            gray = image
        else:  # convert only what the detector will read: each window from its aligned start
            gray = self._mask_buffer(image.shape[:2])
            for x0, y0, x1, y1 in windows:
                ox, oy = x0 - x0 % self._align, y0 - y0 % self._align
                gray[oy:y1, ox:x1] = _gray(image[oy:y1, ox:x1])
        out = []
        for win in windows:
            out.extend(self._detector.detect(gray, roi=win, **kw))
        out.sort(key=lambda d: (d.id, d.center[1], d.center[0]))
        return out

    def _mask_buffer(self, shape: tuple[int, int]) -> np.ndarray:
        """A zeroed uint8 image of ``shape``, reused between frames."""
        if self._buffer is None or self._buffer.shape != shape:
            self._buffer = np.zeros(shape, np.uint8)
        else:
            self._buffer.fill(0)
        return self._buffer

    def _depths(self, depth: np.ndarray, tracks: list[TagTrack]) -> list[DepthReading]:
        """``depth_at`` at each track's centre, the same readings: the first window of every
        track that lies inside the image is read for all tracks at once (one gather, one sort);
        a track whose first window is clipped or holds too few valid pixels goes through
        ``depth_at`` itself (it then grows the window)."""
        rows, cols = depth.shape
        kw = self._depth_kw
        r0 = int(kw["start_radius"])
        out: list[DepthReading | None] = [None] * len(tracks)
        batch: list[int] = []
        pix: list[tuple[int, int]] = []
        for i, tr in enumerate(tracks):
            u, v = tr.center
            if not (-0.5 <= u < cols - 0.5 and -0.5 <= v < rows - 0.5):
                out[i] = DepthReading(mm=None, valid=False, radius=0, n_valid=0)
                continue
            col, row = math.floor(u + 0.5), math.floor(v + 0.5)
            if r0 <= row < rows - r0 and r0 <= col < cols - r0:
                batch.append(i)
                pix.append((row, col))
        if batch:
            k = np.arange(-r0, r0 + 1)
            rc = np.asarray(pix)
            win = depth[(rc[:, 0, None, None] + k[None, :, None]),
                        (rc[:, 1, None, None] + k[None, None, :])].reshape(len(batch), -1)
            mm = win.astype(np.float64) * kw["scale_mm"]
            with np.errstate(invalid="ignore"):
                good = (np.isfinite(mm) & (mm != 0) & (mm >= kw["min_mm"])
                        & (mm <= kw["max_mm"]))
            n_good = good.sum(axis=1)
            ordered = np.sort(np.where(good, mm, np.inf), axis=1)
            for j, i in enumerate(batch):
                n = int(n_good[j])
                if n >= kw["min_valid"]:
                    mid = 0.5 * (ordered[j, (n - 1) // 2] + ordered[j, n // 2])
                    out[i] = DepthReading(mm=float(mid), valid=True, radius=r0, n_valid=n)
        for i, tr in enumerate(tracks):
            if out[i] is None:
                out[i] = depth_at(depth, *tr.center, **kw)
        return out  # type: ignore[return-value]
