"""Drawing for annotated output frames: tags, tracks, depth readings, bricks, a status block.

Every function takes an image (H x W x 3 uint8 BGR, or grey: H x W or H x W x 1 uint8, which is
converted to BGR) and returns a *new* BGR image; the input is never modified, so calls chain:
``draw_text(draw_bricks(draw_tags(frame, tags), bricks), ["ok"])``.

Coordinates are floats in OpenCV's pixel-centre convention (``shared/reference/frames.md``: the
centre of the top-left pixel is (0, 0), u right, v down), in pixels. Lines, circles and arrows are
drawn with sub-pixel precision through OpenCV's ``shift`` parameter (4 fractional bits, 1/16 px);
text has integer positions (``cv2.putText`` has no ``shift``). Points that are not finite are not
drawn. Colours are BGR triples.

Inputs are duck-typed: a tag is anything with ``id``, ``center`` and ``corners`` (a
``vision.detect.TagDetection``, or a dict with those keys such as the renderer's truth); a track
anything with ``id``/``tag_id``, ``center``, ``velocity`` (px/s) and ``is_stationary()``
(``vision.tracks.TagTrack``); a brick anything with ``color``, ``center``, ``box`` and
``angle_deg`` (``vision.bricks.BrickDetection``); a depth reading anything with ``mm`` and
``valid`` (``vision.depth.DepthReading``), or None.

Pure: numpy in, numpy out; no file I/O, no clock.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from typing import Any

import cv2
import numpy as np

Color = tuple[int, int, int]

_SHIFT = 4
_ONE = 1 << _SHIFT
_LIMIT = 1e6  # px; keeps fixed-point coordinates far from int32 overflow
_FONT = cv2.FONT_HERSHEY_SIMPLEX
_AA = cv2.LINE_AA

GREEN: Color = (0, 200, 0)
RED: Color = (0, 0, 255)
ORANGE: Color = (0, 140, 255)
YELLOW: Color = (0, 255, 255)
WHITE: Color = (255, 255, 255)
BLACK: Color = (0, 0, 0)
#: Outline colours of bricks by colour name (others: yellow).
BRICK_DRAW_COLORS: dict[str, Color] = {"red": RED, "white": WHITE, "black": BLACK,
                                       "green": GREEN, "blue": (255, 0, 0), "yellow": YELLOW}


def _canvas(img: Any) -> np.ndarray:
    """A BGR uint8 copy of ``img`` (grey converted); ValueError naming the problem otherwise."""
    if not isinstance(img, np.ndarray):
        raise ValueError(f"image must be a numpy array, got {type(img).__name__}")
    if img.dtype != np.uint8:
        raise ValueError(f"image must be uint8, got dtype {img.dtype}")
    if img.size == 0:
        raise ValueError(f"image is empty (shape {img.shape})")
    if img.ndim == 2 or (img.ndim == 3 and img.shape[2] == 1):
        return cv2.cvtColor(np.ascontiguousarray(img.reshape(img.shape[:2])),
                            cv2.COLOR_GRAY2BGR)
    if img.ndim == 3 and img.shape[2] == 3:
        return np.ascontiguousarray(img).copy()
    raise ValueError(f"image must be grey (H, W) / (H, W, 1) or BGR (H, W, 3), got shape "
                     f"{img.shape}")


def _field(obj: Any, *names: str) -> Any:
    for name in names:
        if isinstance(obj, dict) and name in obj:
            return obj[name]
        if hasattr(obj, name):
            return getattr(obj, name)
    raise ValueError(f"{type(obj).__name__} has none of {', '.join(names)}")


def _xy(p: Any) -> np.ndarray | None:
    """A finite (u, v) float pair, or None."""
    a = np.asarray(p, dtype=float).reshape(-1)
    if a.shape != (2,) or not np.all(np.isfinite(a)):
        return None
    return np.clip(a, -_LIMIT, _LIMIT)


def _fix(p: np.ndarray) -> tuple[int, int]:
    """Fixed-point (shift = 4) pixel-centre coordinates for cv2 drawing calls."""
    return int(round(p[0] * _ONE)), int(round(p[1] * _ONE))


def _line(img: np.ndarray, a: np.ndarray, b: np.ndarray, color: Color, thickness: int = 1
          ) -> None:
    cv2.line(img, _fix(a), _fix(b), color, thickness, _AA, _SHIFT)


def _circle(img: np.ndarray, c: np.ndarray, radius: float, color: Color,
            thickness: int = 1) -> None:
    cv2.circle(img, _fix(c), int(round(radius * _ONE)), color, thickness, _AA, _SHIFT)


def _cross(img: np.ndarray, c: np.ndarray, half: float, color: Color, thickness: int = 1
           ) -> None:
    _line(img, c - (half, 0), c + (half, 0), color, thickness)
    _line(img, c - (0, half), c + (0, half), color, thickness)


def _label(img: np.ndarray, text: str, org: np.ndarray, color: Color, scale: float = 0.4
           ) -> None:
    """Text on a contrasting filled box, its baseline starting at ``org`` (whole pixels)."""
    o = (int(round(org[0])), int(round(org[1])))
    (w, h), base = cv2.getTextSize(text, _FONT, scale, 1)
    dark = 0.114 * color[0] + 0.587 * color[1] + 0.299 * color[2] < 80
    cv2.rectangle(img, (o[0] - 1, o[1] - h - 2), (o[0] + w + 1, o[1] + base - 1),
                  (220, 220, 220) if dark else (40, 40, 40), cv2.FILLED)
    cv2.putText(img, text, o, _FONT, scale, color, 1, _AA)


def draw_tags(img: np.ndarray, detections: Iterable[Any], color: Color = GREEN,
              thickness: int = 1) -> np.ndarray:
    """Tag outlines joined in corner order (AprilTag order: corner 0 is the bottom-left of the
    upright tag), corner 0 marked by a filled red dot, corner 1 by a small ring (so the order
    shows), the centre by a cross and the id as text next to it. Pixels, pixel-centre."""
    out = _canvas(img)
    for det in detections:
        corners = np.asarray(_field(det, "corners"), dtype=float).reshape(-1, 2)
        if corners.shape[0] < 2 or not np.all(np.isfinite(corners)):
            continue
        corners = np.clip(corners, -_LIMIT, _LIMIT)
        pts = np.array([_fix(p) for p in corners], np.int32).reshape(-1, 1, 2)
        cv2.polylines(out, [pts], True, color, thickness, _AA, _SHIFT)
        _circle(out, corners[0], 3.0, RED, -1)
        _circle(out, corners[1], 2.5, RED, 1)
        c = _xy(_field(det, "center"))
        if c is None:
            continue
        _cross(out, c, 4.0, color, thickness)
        _label(out, f"id {_field(det, 'id', 'tag_id')}", c + (6.0, -6.0), color)
    return out


def draw_tracks(img: np.ndarray, tracks: Iterable[Any], arrow_s: float = 0.5,
                moving_color: Color = ORANGE, still_color: Color = GREEN) -> np.ndarray:
    """Track centres (ring), velocity arrows (the displacement over ``arrow_s`` seconds at the
    track's velocity, px/s) and a label ``id S`` (stationary, ``is_stationary()`` true: drawn in
    ``still_color``) or ``id <speed> px/s`` (moving, ``moving_color``)."""
    out = _canvas(img)
    for tr in tracks:
        c = _xy(_field(tr, "center"))
        if c is None:
            continue
        vel = _xy(_field(tr, "velocity"))
        still = _field(tr, "is_stationary")
        still = bool(still() if callable(still) else still)
        col = still_color if still else moving_color
        _circle(out, c, 5.0, col, 2)
        if vel is not None and not still:
            tip = np.clip(c + vel * arrow_s, -_LIMIT, _LIMIT)
            if np.hypot(*(tip - c)) >= 1.0:
                cv2.arrowedLine(out, _fix(c), _fix(tip), col, 2, _AA, _SHIFT, 0.25)
        speed = 0.0 if vel is None else math.hypot(*vel)
        text = f"{_field(tr, 'id', 'tag_id')} " + ("S" if still else f"{speed:.0f} px/s")
        _label(out, text, c + (8.0, 16.0), col)
    return out


def draw_depth(img: np.ndarray, uv: Sequence[float], reading: Any,
               color: Color = YELLOW) -> np.ndarray:
    """A cross at ``uv`` (px) and the reading's depth as ``"<mm> mm"``, or ``"no depth"`` when
    ``reading`` is None or not valid (drawn in red)."""
    out = _canvas(img)
    p = _xy(uv)
    if p is None:
        return out
    mm = None if reading is None else _field(reading, "mm")
    valid = reading is not None and bool(_field(reading, "valid")) and mm is not None
    col = color if valid else RED
    _cross(out, p, 6.0, col, 1)
    _label(out, f"{float(mm):.0f} mm" if valid else "no depth", p + (8.0, -8.0), col)
    return out


def draw_bricks(img: np.ndarray, bricks: Iterable[Any], thickness: int = 2) -> np.ndarray:
    """Brick boxes (outline in the brick's colour, ``BRICK_DRAW_COLORS``, yellow otherwise), a
    line from the centre along the long side (the brick's ``angle_deg``), a centre dot and a
    label ``<colour> <angle> deg``; a truncated brick's label ends in ``*``."""
    out = _canvas(img)
    for b in bricks:
        box = np.asarray(_field(b, "box"), dtype=float).reshape(-1, 2)
        c = _xy(_field(b, "center"))
        if box.shape[0] < 2 or not np.all(np.isfinite(box)) or c is None:
            continue
        name = str(_field(b, "color"))
        col = BRICK_DRAW_COLORS.get(name, YELLOW)
        pts = np.array([_fix(p) for p in np.clip(box, -_LIMIT, _LIMIT)], np.int32)
        cv2.polylines(out, [pts.reshape(-1, 1, 2)], True, col, thickness, _AA, _SHIFT)
        angle = float(_field(b, "angle_deg"))
        half = 0.5 * float(np.hypot(*(box[1] - box[0]))) if box.shape[0] >= 2 else 10.0
        a = math.radians(angle)
        _line(out, c, c + half * np.array([math.cos(a), math.sin(a)]), YELLOW, 1)
        _circle(out, c, 2.0, YELLOW, -1)
        star = "*" if bool(getattr(b, "truncated", False)) else ""
        _label(out, f"{name} {angle:.0f} deg{star}", box.min(axis=0) + (0.0, -4.0), col)
    return out


def draw_text(img: np.ndarray, lines: Sequence[str] | str, color: Color = WHITE,
              scale: float = 0.5) -> np.ndarray:
    """A status block in the top-left corner: the lines of text on a darkened box."""
    out = _canvas(img)
    lines = [lines] if isinstance(lines, str) else [str(s) for s in lines]
    if not lines:
        return out
    sizes = [cv2.getTextSize(s, _FONT, scale, 1) for s in lines]
    line_h = max(h + base for (_, h), base in sizes) + 4
    width = max(w for (w, _), _ in sizes) + 12
    height = line_h * len(lines) + 8
    h_img, w_img = out.shape[:2]
    x1, y1 = min(width, w_img), min(height, h_img)
    out[:y1, :x1] = (out[:y1, :x1].astype(np.uint16) * 2 // 5).astype(np.uint8)
    for i, s in enumerate(lines):
        cv2.putText(out, s, (6, 4 + line_h * (i + 1) - 4), _FONT, scale, color, 1, _AA)
    return out


def draw_located(img: np.ndarray, objects: Iterable[Any], thickness: int = 2) -> np.ndarray:
    """Objects located in the arm frame (``armsm.perceive``'s ``Located``: ``kind``, ``u``,
    ``v`` px, ``x_mm``, ``y_mm``, ``id`` or ``color``) at their pixels: a ring (tags green,
    bricks in their colour) and a label ``tag 3 (212, -41) mm`` / ``red (180, 60) mm``."""
    out = _canvas(img)
    for o in objects:
        c = _xy((_field(o, "u"), _field(o, "v")))
        if c is None:
            continue
        kind = str(_field(o, "kind"))
        if kind == "tag":
            col, name = GREEN, f"tag {_field(o, 'id')}"
        else:
            name = str(_field(o, "color"))
            col = BRICK_DRAW_COLORS.get(name, YELLOW)
        _circle(out, c, 7.0, col, thickness)
        x, y = _field(o, "x_mm"), _field(o, "y_mm")
        where = (f" ({float(x):.0f}, {float(y):.0f}) mm"
                 if x is not None and y is not None else "")
        _label(out, name + where, c + (9.0, -9.0), col)
    return out


def draw_targets(img: np.ndarray, points: Sequence[Sequence[float]],
                 labels: Sequence[str] = (), current: int | None = None,
                 color: Color = ORANGE) -> np.ndarray:
    """A plan's targets at their pixels (N x 2): a cross each, joined in order by a thin line;
    the ``current`` one (an index) large, in red and labelled (``labels[current]``). Drawn in
    two OpenCV calls for all the targets (the path and the crosses), whatever their number."""
    out = _canvas(img)
    pts = np.asarray(points, dtype=float).reshape(-1, 2)
    if not len(pts):
        return out
    ok = np.all(np.isfinite(pts), axis=1)
    fixed = np.round(np.clip(np.where(ok[:, None], pts, 0.0), -_LIMIT, _LIMIT) * _ONE
                     ).astype(np.int32)
    cuts = np.flatnonzero(~ok) + 1  # the path breaks at a target that could not be mapped
    path = [seg[good] for seg, good in zip(np.split(fixed, cuts), np.split(ok, cuts),
                                           strict=True) if good.sum() >= 2]
    if path:
        cv2.polylines(out, [p.reshape(-1, 1, 2) for p in path], False, color, 1, _AA, _SHIFT)
    others = [i for i in range(len(pts)) if ok[i] and i != current]
    if others:
        h = int(5.0 * _ONE)
        c = fixed[others]
        arms = [np.stack([c - (h, 0), c + (h, 0)], axis=1),
                np.stack([c - (0, h), c + (0, h)], axis=1)]
        segs = np.concatenate(arms).reshape(-1, 2, 1, 2)
        cv2.polylines(out, list(segs), False, color, 1, _AA, _SHIFT)
    if current is not None and 0 <= current < len(pts) and ok[current]:
        p = pts[current]
        _cross(out, p, 9.0, RED, 2)
        if current < len(labels) and labels[current]:
            _label(out, labels[current], p + (8.0, 14.0), RED)
    return out


def draw_centring(img: np.ndarray, uv: Sequence[float] | None, centre: Sequence[float],
                  error_px: Sequence[float] | None = None, color: Color = YELLOW) -> np.ndarray:
    """The image-centre target (a ring at ``centre``) and, with a tag at ``uv``, the centring
    error as a line from the centre to the tag labelled ``error du, dv px``."""
    out = _canvas(img)
    c = _xy(centre)
    if c is None:
        return out
    _circle(out, c, 10.0, color, 1)
    _cross(out, c, 3.0, color, 1)
    p = None if uv is None else _xy(uv)
    if p is not None:
        _line(out, c, p, color, 2)
        if error_px is not None:
            du, dv = (float(v) for v in error_px)
            _label(out, f"error {du:+.1f}, {dv:+.1f} px", c + (12.0, 24.0), color)
    return out


def residual_scale(found: np.ndarray, predicted: np.ndarray, max_arrow_px: float = 40.0
                   ) -> float:
    """The arrow scale (a 1-2-5 number, at least 1) that draws the largest residual
    ``predicted - found`` (N x 2 px) about ``max_arrow_px`` long."""
    d = np.asarray(predicted, float).reshape(-1, 2) - np.asarray(found, float).reshape(-1, 2)
    n = np.linalg.norm(d, axis=1)
    n = n[np.isfinite(n)]
    if not n.size or n.max() <= 0:
        return 1.0
    raw = max_arrow_px / float(n.max())
    if raw <= 1.0:
        return 1.0
    e = 10.0 ** math.floor(math.log10(raw))
    return max(m * e for m in (1.0, 2.0, 5.0) if m * e <= raw)


def draw_residuals(img: np.ndarray, found: Sequence[Sequence[float]],
                   predicted: Sequence[Sequence[float]], scale: float | None = None,
                   color: Color = ORANGE, dot: Color = GREEN, legend: str | None = "residuals"
                   ) -> np.ndarray:
    """Where points were found (N x 2 px: a dot each) and their residuals: an arrow from each
    found point towards where the model puts it (``predicted``, N x 2 px), ``scale`` times its
    length (None: ``residual_scale``). ``legend``: a line at the bottom-left naming the scale
    and the largest residual (px); None for none. Pixels, pixel-centre."""
    out = _canvas(img)
    f = np.asarray(found, float).reshape(-1, 2)
    p = np.asarray(predicted, float).reshape(-1, 2)
    s = residual_scale(f, p) if scale is None else float(scale)
    for a, b in zip(f, p, strict=False):
        if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
            continue
        a = np.clip(a, -_LIMIT, _LIMIT)
        tip = np.clip(a + s * (b - a), -_LIMIT, _LIMIT)
        if np.linalg.norm(tip - a) >= 1.0:
            cv2.arrowedLine(out, _fix(a), _fix(tip), color, 1, _AA, _SHIFT, 0.25)
        _circle(out, a, 1.5, dot, -1)
    if legend is not None and len(f):
        n = np.linalg.norm(p - f, axis=1)
        worst = float(np.nanmax(n)) if np.any(np.isfinite(n)) else float("nan")
        _label(out, f"{legend}: arrows x{s:g}, max {worst:.2f} px", (6.0, out.shape[0] - 8.0),
               color)
    return out


def draw_cells(img: np.ndarray, grid: tuple[int, int], missing: Iterable[tuple[int, int]],
               color: Color = RED, alpha: float = 0.3) -> np.ndarray:
    """A ``grid`` (columns, rows) of cells over the image, its lines thin, the ``missing``
    (column, row) cells tinted with ``color`` (a calibration's coverage)."""
    out = _canvas(img)
    h, w = out.shape[:2]
    gx, gy = int(grid[0]), int(grid[1])
    tint = out.copy()
    for i, j in missing:
        x0, x1 = round(i * w / gx), round((i + 1) * w / gx)
        y0, y1 = round(j * h / gy), round((j + 1) * h / gy)
        tint[y0:y1, x0:x1] = color
    out = cv2.addWeighted(tint, alpha, out, 1.0 - alpha, 0.0)
    for i in range(1, gx):
        cv2.line(out, (round(i * w / gx), 0), (round(i * w / gx), h - 1), color, 1)
    for j in range(1, gy):
        cv2.line(out, (0, round(j * h / gy)), (w - 1, round(j * h / gy)), color, 1)
    return out
