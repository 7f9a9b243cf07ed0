"""Coloured brick detection by HSV thresholds, morphology and rotated rectangles (OpenCV).

Conventions (``shared/reference/frames.md``): image points are in OpenCV's pixel-centre
convention (the centre of the top-left pixel is (0, 0), u right, v down), in pixels. Hues are
OpenCV 8-bit HSV: H in 0..180 (degrees / 2), S and V in 0..255.

Pipeline, per colour: HSV ``inRange`` (union of the colour's ranges; red needs one range near
H = 0 and one near 180) -> pixels in exclusion polygons cleared -> opening (removes specks) ->
closing (fills small holes) -> connected components -> per component the minimum-area rotated
rectangle of its outer contour; components outside ``[min_area_px, max_area_px]`` (pixel count)
or with ``rectangularity = pixel count / rectangle area`` under ``min_rectangularity`` are
dropped.

What a detection measures: the whole *visible blob* of the colour, not the brick's top face. For a
red or black brick seen off-axis the blob holds the side faces too, so ``center`` lies between the
top-face centre and the footprint centre (about h/2 * parallax: for a 15 mm brick 100 mm off the
optical axis of a camera 500 mm up, ~1.8 px at f = 600 px); converting to the top face needs the
camera geometry and the brick height, which this module does not have. White bricks are found by
"bright and unsaturated": their shaded side faces are as dark as a mid-grey table and fall out,
so the white blob is mostly the top face (plus any side lit as brightly).

Limits (measured on rendered scenes, see ``tests/test_bricks.py``):

* White vs a mid-grey table is a brightness threshold. A fixed V floor fails when the light
  changes: lit brightly (gain 1.3) the table passes it and turns into one huge white blob
  (rejected by ``max_area_px``), dimly (gain 0.7) the bricks fall under it. The default white
  therefore sets its floor relative to the table (``v_above_table``: the frame's median V plus a
  margin; the table must cover most of the image), which holds from gain 0.7 to 1.3. Thresholds
  are scene-dependent: keep them in configuration.
* The tags' white border and black square look exactly like white and black bricks. The white
  border alone is a ring (rectangularity ~0.35) and is rejected by shape, but the black square
  with its black bits, holes closed by the closing, scores 0.69-0.88 depending on the tag id and
  its size in pixels (higher when far away), against 0.87-0.95 for bricks (300-700 mm, tilt up to
  30 degrees): shape alone cannot tell them apart. Pass the tags' exclusion polygons
  (:func:`tag_exclusions`); without them a mostly-black tag far away is a black brick. For
  oblong bricks ``min_aspect`` (e.g. 1.5 for 2:1 bricks) also rejects the square tags.
* Pixels inside an exclusion polygon are ignored, so a brick overlapping one is cut; such a blob,
  and one touching the image border, is ``truncated`` (its centre and size are those of the
  visible part) and is dropped unless ``drop_truncated`` is False.
* Same-coloured bricks touching (or closer than the closing kernel) merge into one blob; two
  bricks side by side make a near-perfect rectangle that no shape test can split. Bound
  ``max_area_px`` (and ``max_aspect``) to a single brick's size to reject merged blobs. Bricks of
  different colours touching are separated by colour.
* A square blob (long == short) has its angle defined only modulo 90 degrees.
* Not modelled by the renderer the tests use, so untested: shadows (a dark shadow joins the black
  mask and grows a black brick's blob), specular highlights and the studs on top of a LEGO brick,
  white balance and hue drift of real cameras, coloured or patterned tables.

Pure: numpy arrays in, dataclasses out; no file I/O, no clock.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

#: Format version written by :func:`config_to_dict` and accepted by :func:`config_from_dict`.
CONFIG_VERSION = 1

HsvTriple = tuple[int, int, int]
HsvRange = tuple[HsvTriple, HsvTriple]


@dataclass(frozen=True)
class BrickColor:
    """A named colour class: pixels inside any of ``hsv_ranges`` belong to it.

    Each range is ``((h_lo, s_lo, v_lo), (h_hi, s_hi, v_hi))``, inclusive, OpenCV 8-bit HSV
    (H 0..180, S and V 0..255). A hue range may not wrap: give red two ranges, e.g. 0..10 and
    170..180. ``v_above_table``: when set, the V floor of every range is the table's brightness
    (the median V of the frame) plus this many grey levels instead of ``v_lo`` — for classes that
    differ from the table by brightness only (white on grey), so a lighting change moves the
    threshold with the table.
    """

    name: str
    hsv_ranges: tuple[HsvRange, ...]
    v_above_table: int | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"colour name must be a non-empty string, got {self.name!r}")
        v = self.v_above_table
        if v is not None and (isinstance(v, bool) or not isinstance(v, (int, float))
                              or int(v) != v or not 0 <= v <= 255):
            raise ValueError(f"colour {self.name!r}: v_above_table must be an integer in "
                             f"0..255 or null, got {v!r}")
        ranges = []
        try:
            for lo, hi in self.hsv_ranges:
                ranges.append((tuple(int(x) for x in lo), tuple(int(x) for x in hi)))
        except (TypeError, ValueError):
            raise ValueError(f"colour {self.name!r}: hsv_ranges must be a list of "
                             "((h, s, v), (h, s, v)) pairs") from None
        if not ranges:
            raise ValueError(f"colour {self.name!r}: needs at least one hsv range")
        for lo, hi in ranges:
            if len(lo) != 3 or len(hi) != 3:
                raise ValueError(f"colour {self.name!r}: a range end must be (h, s, v), "
                                 f"got {lo}, {hi}")
            for i, (a, b, top) in enumerate(zip(lo, hi, (180, 255, 255))):
                if not 0 <= a <= b <= top:
                    raise ValueError(f"colour {self.name!r}: {'HSV'[i]} range {a}..{b} must lie "
                                     f"in 0..{top} with lo <= hi (hue ranges do not wrap; "
                                     "use two ranges)")
        object.__setattr__(self, "hsv_ranges", tuple(ranges))


@dataclass(frozen=True)
class BrickConfig:
    """Detection settings. Areas in px (pixel count), kernels in px (0 or 1 = off).

    ``min_rectangularity``: pixel count / area of the blob's minimum rotated rectangle (1 = a
    perfect rectangle); ``min_aspect``/``max_aspect``: bounds on long / short side;
    ``exclude``: fixed polygons (each N x 2 px) always ignored (e.g. the arm base); per-image
    polygons (the tags) go to :func:`detect_bricks`; ``exclude_margin_px``: exclusion polygons are
    grown by this much (blur spreads a tag's white border outwards); ``drop_truncated``: drop blobs
    that touch the image border or an exclusion polygon (their centre is that of the visible part).
    """

    colors: tuple[BrickColor, ...]
    min_area_px: float = 150.0
    max_area_px: float = 20000.0
    min_rectangularity: float = 0.8
    min_aspect: float = 1.0
    max_aspect: float = math.inf
    open_kernel_px: int = 3
    close_kernel_px: int = 5
    exclude: tuple[tuple[tuple[float, float], ...], ...] = ()
    exclude_margin_px: int = 2
    drop_truncated: bool = True

    def __post_init__(self) -> None:
        colors = tuple(self.colors)
        if not colors or not all(isinstance(c, BrickColor) for c in colors):
            raise ValueError("colors must be a non-empty list of BrickColor")
        names = [c.name for c in colors]
        if len(set(names)) != len(names):
            raise ValueError(f"colour names must be unique, got {names}")
        object.__setattr__(self, "colors", colors)
        if not 0 < self.min_area_px < self.max_area_px:
            raise ValueError(f"need 0 < min_area_px < max_area_px, got {self.min_area_px}, "
                             f"{self.max_area_px}")
        if not 0.0 <= self.min_rectangularity <= 1.0:
            raise ValueError(f"min_rectangularity must be in [0, 1], got {self.min_rectangularity}")
        if not 1.0 <= self.min_aspect <= self.max_aspect:
            raise ValueError(f"need 1 <= min_aspect <= max_aspect, got {self.min_aspect}, "
                             f"{self.max_aspect}")
        for name in ("open_kernel_px", "close_kernel_px", "exclude_margin_px"):
            v = getattr(self, name)
            if int(v) != v or v < 0:
                raise ValueError(f"{name} must be an integer >= 0, got {v!r}")
            object.__setattr__(self, name, int(v))
        object.__setattr__(self, "exclude", tuple(_as_polygon(p, "exclude")
                                                  for p in self.exclude))


@dataclass(frozen=True, eq=False)
class BrickDetection:
    """One brick-coloured blob. Pixels, pixel-centre convention.

    ``center``: (u, v) centre of the blob's minimum rotated rectangle. ``box``: its 4 corners
    (4 x 2, px), ordered so that ``box[1] - box[0]`` is the long side, pointing along
    ``angle_deg``, and ``box[3] - box[0]`` the short side, 90 degrees clockwise on screen from it
    (corners run clockwise on screen). ``size_px``: (long, short) side lengths in px, pixel extent
    (a blob one pixel wide measures 1). ``angle_deg``: direction of the long side,
    ``atan2(dv, du)`` in image coordinates, in [0, 180): 0 = along +u (horizontal); since v
    points down, a positive angle is the long side turned *clockwise* on screen (90 = vertical).
    ``area_px``: pixel count. ``score``: rectangularity (area_px / rectangle area, 0..1).
    ``truncated``: the blob touches the image border or an exclusion polygon.
    Compared by identity (``box`` is an array).
    """

    color: str
    center: tuple[float, float]
    box: np.ndarray = field(repr=False)
    size_px: tuple[float, float]
    angle_deg: float
    area_px: int
    score: float
    truncated: bool = False


# ---------------------------------------------------------------------------------------------
# Configuration
# ---------------------------------------------------------------------------------------------
def default_config() -> BrickConfig:
    """The seed's red, white and black bricks on a mid-grey table, for 640 x 480 images taken
    some 300-700 mm above the table at f ~ 600 px (a 30 x 15 x 15 mm brick's blob is about
    350-2200 px there).

    red: H 0..10 or 170..180, S >= 100, V >= 60 (shaded side faces included); white: S <= 60,
    V at least 40 above the table's (a mid-grey table has V ~ 150, a lit white top ~ 245; with a
    fixed floor, 190 was right at normal light only); black: V <= 60, any hue and saturation
    (the red's darkest side faces have V ~ 110).
    """
    return BrickConfig(colors=(
        BrickColor("red", (((0, 100, 60), (10, 255, 255)), ((170, 100, 60), (180, 255, 255)))),
        BrickColor("white", (((0, 0, 190), (180, 60, 255)),), v_above_table=40),
        BrickColor("black", (((0, 0, 0), (180, 255, 60)),)),
    ))


_SCALARS = ("min_area_px", "max_area_px", "min_rectangularity", "min_aspect", "max_aspect",
            "open_kernel_px", "close_kernel_px", "exclude_margin_px", "drop_truncated")


def config_to_dict(cfg: BrickConfig) -> dict:
    """Plain, YAML-safe dict of ``cfg`` (lists, numbers, strings); inverse of
    :func:`config_from_dict`. An infinite ``max_aspect`` is written as null."""
    doc: dict[str, Any] = {"version": CONFIG_VERSION}
    doc["colors"] = [{"name": c.name, "hsv_ranges": [[list(lo), list(hi)] for lo, hi in
                                                     c.hsv_ranges]} for c in cfg.colors]
    for c, d in zip(cfg.colors, doc["colors"], strict=True):
        if c.v_above_table is not None:
            d["v_above_table"] = int(c.v_above_table)
    for key in _SCALARS:
        v = getattr(cfg, key)
        doc[key] = None if isinstance(v, float) and math.isinf(v) else v
    doc["exclude"] = [[list(p) for p in poly] for poly in cfg.exclude]
    return doc


def config_from_dict(doc: dict) -> BrickConfig:
    """A :class:`BrickConfig` from a dict (as loaded from YAML). Keys: ``colors`` (required:
    list of ``{name, hsv_ranges: [[[h, s, v], [h, s, v]], ...], v_above_table?}``), optional
    ``version`` (must
    be 1), any of the scalar fields of :class:`BrickConfig` and ``exclude`` (list of polygons,
    each a list of [u, v] px). Unknown keys raise ValueError."""
    if not isinstance(doc, dict):
        raise ValueError(f"brick config must be a mapping, got {type(doc).__name__}")
    doc = dict(doc)
    version = doc.pop("version", CONFIG_VERSION)
    if version != CONFIG_VERSION:
        raise ValueError(f"brick config version {version!r} is not supported "
                         f"(expected {CONFIG_VERSION})")
    unknown = set(doc) - set(_SCALARS) - {"colors", "exclude"}
    if unknown:
        raise ValueError(f"brick config: unknown key(s) {', '.join(sorted(unknown))}")
    if "colors" not in doc:
        raise ValueError("brick config: missing 'colors'")
    colors = []
    for i, c in enumerate(doc.pop("colors") or []):
        if not isinstance(c, dict) or not {"name", "hsv_ranges"} <= set(c) <= {
                "name", "hsv_ranges", "v_above_table"}:
            raise ValueError(f"brick config: colors[{i}] must have 'name' and 'hsv_ranges' "
                             "(and optionally 'v_above_table'), nothing else")
        colors.append(BrickColor(c["name"], tuple(tuple(r) for r in c["hsv_ranges"]),
                                 c.get("v_above_table")))
    kw: dict[str, Any] = {}
    for key in _SCALARS:
        if key in doc:
            v = doc[key]
            if key == "max_aspect" and v is None:
                v = math.inf
            want_bool = key == "drop_truncated"
            if isinstance(v, bool) != want_bool or not isinstance(v, (bool, int, float)):
                raise ValueError(f"brick config: {key} must be "
                                 f"{'true/false' if want_bool else 'a number'}, got {v!r}")
            kw[key] = v
    kw["exclude"] = tuple(tuple(tuple(float(x) for x in p) for p in poly)
                          for poly in doc.get("exclude") or [])
    return BrickConfig(colors=tuple(colors), **kw)


# ---------------------------------------------------------------------------------------------
# Exclusion polygons
# ---------------------------------------------------------------------------------------------
def _as_polygon(poly: Any, what: str) -> tuple[tuple[float, float], ...]:
    arr = np.asarray(getattr(poly, "corners", poly), dtype=float)
    if arr.ndim != 2 or arr.shape[1] != 2 or arr.shape[0] < 3 or not np.all(np.isfinite(arr)):
        raise ValueError(f"{what}: a polygon must be N >= 3 finite (u, v) points, got shape "
                         f"{arr.shape}")
    return tuple((float(u), float(v)) for u, v in arr)


def tag_exclusion_polygon(corners: Any, border_cells: float = 1.0) -> np.ndarray:
    """The image quad (4 x 2 px, same corner order) of a tag grown from its black square by
    ``border_cells`` cells of the 8 in the black square on each side (1 = tag36h11's white
    border: the square grown by 1/8 of its size per side).

    ``corners``: the black square's 4 corners in the AprilTag order (a ``TagDetection`` is
    accepted too). The growth goes through the square's homography, so it is exact under
    perspective.
    """
    c = np.asarray(getattr(corners, "corners", corners), dtype=float)
    if c.shape != (4, 2) or not np.all(np.isfinite(c)):
        raise ValueError(f"tag corners must be 4 finite (u, v) points, got shape {c.shape}")
    if not math.isfinite(border_cells) or border_cells < 0:
        raise ValueError(f"border_cells must be >= 0, got {border_cells!r}")
    import cv2  # OpenCV where it is used: ``armsm graph`` loads BrickConfig, not the detector

    if abs(cv2.contourArea(c.astype(np.float32))) < 1e-6:
        raise ValueError("tag corners are degenerate (zero area)")
    unit = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], np.float64)  # BL BR TR TL (y up)
    h = cv2.getPerspectiveTransform(unit.astype(np.float32), c.astype(np.float32))
    s = (4.0 + border_cells) / 4.0
    return cv2.perspectiveTransform((unit * s).reshape(-1, 1, 2), h).reshape(4, 2)


def tag_exclusions(detections: Iterable[Any], border_cells: float = 1.0) -> list[np.ndarray]:
    """:func:`tag_exclusion_polygon` of every detection (anything with ``corners``, or 4 x 2)."""
    return [tag_exclusion_polygon(d, border_cells) for d in detections]


# ---------------------------------------------------------------------------------------------
# Detection
# ---------------------------------------------------------------------------------------------
def _check_image(image: Any) -> np.ndarray:
    if image is None:
        raise ValueError("image is None (was the frame read?)")
    if not isinstance(image, np.ndarray):
        raise ValueError(f"image must be a numpy array, got {type(image).__name__}")
    if image.dtype != np.uint8:
        raise ValueError(f"image must be uint8 BGR, got dtype {image.dtype}")
    if image.size == 0:
        raise ValueError(f"image is empty (shape {image.shape})")
    if image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(f"image must be colour BGR of shape (H, W, 3), got shape {image.shape} "
                         "(brick colours cannot be told apart in grey)")
    return np.ascontiguousarray(image)


def _exclusion_mask(shape: tuple[int, int], polygons: Sequence[Any], margin: int) -> np.ndarray:
    import cv2

    mask = np.zeros(shape, np.uint8)
    if not polygons:
        return mask
    pts = [np.rint(np.asarray(p, float) * 16).astype(np.int32).reshape(-1, 1, 2)
           for p in polygons]
    cv2.fillPoly(mask, pts, 255, lineType=cv2.LINE_8, shift=4)
    if margin > 0:
        k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * margin + 1, 2 * margin + 1))
        mask = cv2.dilate(mask, k)
    return mask


def _kernel(n: int) -> np.ndarray | None:
    import cv2

    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (n, n)) if n > 1 else None


def _oriented_box(rect: tuple) -> tuple[np.ndarray, float, float, float]:
    """Corners in this module's order, long side, short side (pixel extent), angle [0, 180)."""
    import cv2

    (cu, cv), (w, h), _ = rect
    pts = cv2.boxPoints(rect).astype(np.float64)
    e1, e2 = pts[1] - pts[0], pts[3] - pts[0]
    long_v = e1 if np.hypot(*e1) >= np.hypot(*e2) else e2
    angle = math.degrees(math.atan2(long_v[1], long_v[0])) % 180.0
    if angle >= 180.0 - 1e-9:
        angle = 0.0
    length, short = max(w, h) + 1.0, min(w, h) + 1.0  # centres of edge pixels -> pixel extent
    a = math.radians(angle)
    el = np.array([math.cos(a), math.sin(a)])
    es = np.array([-math.sin(a), math.cos(a)])  # +90 deg in image coordinates = clockwise
    c = np.array([cu, cv])
    hl, hs = el * length / 2, es * short / 2
    box = np.array([c - hl - hs, c + hl - hs, c + hl + hs, c - hl + hs])
    return box, length, short, angle


def table_brightness(hsv: np.ndarray) -> float:
    """The table's brightness: the median V (0..255) of an HSV image, on every 4th pixel of
    every 4th row (the table covers most of a pick-and-place camera's view)."""
    return float(np.median(hsv[::4, ::4, 2]))


def detect_bricks(image_bgr: np.ndarray, config: BrickConfig | None = None,
                  exclude_polygons: Sequence[Any] | None = None) -> list[BrickDetection]:
    """Bricks in an H x W x 3 uint8 BGR image, sorted by colour (config order), then v, u.

    ``exclude_polygons``: image polygons (each N x 2 px, or an object with ``corners``, taken
    as-is) whose pixels are ignored on top of ``config.exclude``. Pass :func:`tag_exclusions` of
    the tag detections (the black square grown by the white border); a ``TagDetection`` passed
    directly covers only its black square, leaving the white border to look like a white brick.
    Raises ValueError for a non-array, non-uint8, empty or non-BGR image.
    """
    import cv2

    cfg = config or default_config()
    img = _check_image(image_bgr)
    height, width = img.shape[:2]
    polys = list(cfg.exclude) + [_as_polygon(p, "exclude_polygons")
                                 for p in (exclude_polygons or [])]
    excl = _exclusion_mask((height, width), polys, cfg.exclude_margin_px)
    # a blob touching the exclusion area is truncated: look one pixel further out
    excl_touch = cv2.dilate(excl, np.ones((3, 3), np.uint8)) if polys else None
    keep = cv2.bitwise_not(excl)
    hsv = cv2.cvtColor(img, cv2.COLOR_BGR2HSV)
    k_open, k_close = _kernel(cfg.open_kernel_px), _kernel(cfg.close_kernel_px)
    table_v = None
    if any(c.v_above_table is not None for c in cfg.colors):
        table_v = table_brightness(hsv)

    out: list[BrickDetection] = []
    for color in cfg.colors:
        mask = np.zeros((height, width), np.uint8)
        for lo, hi in color.hsv_ranges:
            if color.v_above_table is not None:
                lo = (lo[0], lo[1], min(255, int(round(table_v + color.v_above_table))))
            mask |= cv2.inRange(hsv, np.array(lo, np.uint8), np.array(hi, np.uint8))
        mask &= keep
        if k_open is not None:
            mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, k_open)
        if k_close is not None:
            mask = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, k_close)
            mask &= keep  # closing must not grow blobs back into excluded pixels
        contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        found = []
        for contour in contours:
            x, y, w, h = cv2.boundingRect(contour)
            if w * h < cfg.min_area_px:
                continue
            filled = np.zeros((h, w), np.uint8)
            cv2.drawContours(filled, [contour], -1, 255, cv2.FILLED, offset=(-x, -y))
            blob = cv2.bitwise_and(filled, mask[y:y + h, x:x + w])  # holes stay out
            area = cv2.countNonZero(blob)
            if not cfg.min_area_px <= area <= cfg.max_area_px:
                continue
            box, length, short, angle = _oriented_box(
                cv2.minAreaRect(contour.reshape(-1, 2).astype(np.float32)))
            rect_score = min(1.0, area / (length * short))
            aspect = length / short
            if rect_score < cfg.min_rectangularity or not (
                    cfg.min_aspect <= aspect <= cfg.max_aspect):
                continue
            truncated = x == 0 or y == 0 or x + w == width or y + h == height
            if not truncated and excl_touch is not None:
                truncated = bool(np.any(excl_touch[y:y + h, x:x + w][blob > 0]))
            if truncated and cfg.drop_truncated:
                continue
            cu, cv = box.mean(axis=0)
            found.append(BrickDetection(color=color.name, center=(float(cu), float(cv)),
                                        box=box, size_px=(float(length), float(short)),
                                        angle_deg=float(angle), area_px=area,
                                        score=float(rect_score), truncated=truncated))
        found.sort(key=lambda d: (d.center[1], d.center[0]))
        out.extend(found)
    return out
