"""Printable calibration targets at exact physical scale: a page of tag36h11 tags, or a
chessboard, each with a scale bar in mm and its sizes written under it, so a person can check the
print with a ruler.

A ``Sheet`` is a list of primitives in page millimetres (origin at the page's top-left corner,
x right, y down): filled black rectangles, lines and text. It is written three ways from the same
primitives, so the three agree:

* ``to_png``: rasterised at ``dpi`` (OpenCV); a rectangle covers pixels ``round(x * dpi / 25.4)``
  to ``round((x + w) * dpi / 25.4)``, so an edge is within half a pixel of exact and adjacent
  cells share their boundary; the PNG carries its resolution (a ``pHYs`` chunk), so image viewers
  print it at the right size;
* ``to_pdf``: one page at exact size, the raster of ``to_png_image`` (Pillow writes it).
* ``to_svg``: vector, the page's width and height in ``mm`` and a viewBox in mm;

Print at 100 % ("actual size", not "fit to page") and measure the scale bar.

Pure: numbers in, an image or bytes out; no file I/O.
"""

from __future__ import annotations

import math
import struct
import zlib
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

#: Paper sizes (width, height) in mm, portrait.
PAPERS: dict[str, tuple[float, float]] = {"a4": (210.0, 297.0), "letter": (215.9, 279.4),
                                          "a3": (297.0, 420.0)}
MM_PER_INCH = 25.4


@dataclass(frozen=True)
class Rect:
    """A filled black rectangle: top-left (x, y) and size (w, h), mm. ``anchor`` (x, y mm): the
    rectangles of one target share it, and the PNG rounds their edges relative to it, so the
    target's size in pixels is its size rounded once (within half a pixel), wherever it lies."""

    x: float
    y: float
    w: float
    h: float
    anchor: tuple[float, float] | None = None


@dataclass(frozen=True)
class Line:
    """A black line from (x0, y0) to (x1, y1), ``width`` mm thick."""

    x0: float
    y0: float
    x1: float
    y1: float
    width: float = 0.3


@dataclass(frozen=True)
class Text:
    """Black text (ASCII) with its baseline's left end at (x, y), capital letters ``size`` mm
    high."""

    x: float
    y: float
    size: float
    text: str


@dataclass
class Sheet:
    """A page ``width`` x ``height`` mm of primitives; ``marks`` names where things are (for
    tests and callers: e.g. ``marks["tag 3"] = (x, y, edge)`` of a tag's black square, mm)."""

    width: float
    height: float
    items: list[Rect | Line | Text] = field(default_factory=list)
    marks: dict[str, tuple[float, ...]] = field(default_factory=dict)


class SheetError(ValueError):
    """A target that cannot be laid out (does not fit the paper...); one line saying why."""


# ---------------------------------------------------------------------------------------------
# Layout
# ---------------------------------------------------------------------------------------------
def page_size(paper: str, landscape: bool = False) -> tuple[float, float]:
    """(width, height) mm of a paper name (``PAPERS``)."""
    try:
        w, h = PAPERS[paper.lower()]
    except KeyError:
        raise SheetError(f"paper {paper!r} is not one of {', '.join(PAPERS)}") from None
    return (h, w) if landscape else (w, h)


def scale_bar(sheet: Sheet, x: float, y: float, length_mm: float) -> None:
    """A ruler ``length_mm`` long (whole cm) at (x, y) (its left end, top of the ticks): ticks
    every 10 mm (long) and 5 mm, numbered in cm; its length written after it."""
    length_mm = float(max(10, 10 * math.floor(length_mm / 10)))
    sheet.items.append(Rect(x, y + 4.0, length_mm, 0.5))
    for i in range(int(length_mm / 5) + 1):
        tick = 4.0 if i % 2 == 0 else 2.0
        sheet.items.append(Rect(x + 5.0 * i - 0.15, y + 4.0 - tick, 0.3, tick))
        if i % 2 == 0 and i:
            sheet.items.append(Text(x + 5.0 * i - 1.0, y - 0.8, 2.0, f"{i // 2}"))
    sheet.items.append(Text(x + length_mm + 3.0, y + 4.5, 2.5,
                            f"{length_mm:.0f} mm: measure this to check the print scale"))
    sheet.marks["scale bar"] = (x, y + 4.0, length_mm)


def tag_rects(tag_id: int, x: float, y: float, size_mm: float) -> list[Rect]:
    """The black cells of tag36h11 ``tag_id`` upright with its black square's top-left corner
    at (x, y) mm, edge ``size_mm`` (8 cells), as one rectangle per run of black cells in a row."""
    from vision.tag36h11 import BLACK_CELLS, tag_bitmap

    cells = tag_bitmap(tag_id)[1:-1, 1:-1]  # 8 x 8: black ring + data; 0 black
    cell = size_mm / BLACK_CELLS
    out = []
    for r in range(cells.shape[0]):
        c = 0
        while c < cells.shape[1]:
            if cells[r, c] == 0:
                start = c
                while c < cells.shape[1] and cells[r, c] == 0:
                    c += 1
                out.append(Rect(x + start * cell, y + r * cell, (c - start) * cell, cell,
                                (x, y)))
            else:
                c += 1
    return out


def tag_sheet(ids: Sequence[int], size_mm: float, paper: str = "a4", *,
              margin_mm: float = 12.0, gap_mm: float | None = None) -> Sheet:
    """A page of tag36h11 tags ``ids`` (black square ``size_mm``), in rows, each with
    ``id N  S mm`` under it, a header and a scale bar. ``gap_mm``: white space between tags
    (default: a quarter of the size, at least 2 white cells and 8 mm, so that the label fits and
    each tag keeps its white ring). ``SheetError`` when they do not fit on the page."""
    if not ids:
        raise SheetError("no tag ids given")
    if not (size_mm > 0 and math.isfinite(size_mm)):
        raise SheetError(f"the tag size must be a positive length in mm, not {size_mm}")
    from vision.tag36h11 import FAMILY_SIZE

    bad = [i for i in ids if not 0 <= int(i) < FAMILY_SIZE]
    if bad:
        raise SheetError(f"tag36h11 ids are 0..{FAMILY_SIZE - 1}, not {bad[0]}")
    w, h = page_size(paper)
    gap = max(size_mm / 4, 2 * size_mm / 8, 8.0) if gap_mm is None else float(gap_mm)
    label = 4.0
    top = margin_mm + 14.0
    bottom = margin_mm + 12.0
    cols = int((w - 2 * margin_mm + gap) // (size_mm + gap))
    rows = int((h - top - bottom + gap) // (size_mm + label + gap))
    if cols < 1 or rows < 1:
        raise SheetError(f"a {size_mm:g} mm tag does not fit on {paper} paper with "
                         f"{margin_mm:g} mm margins")
    if len(ids) > cols * rows:
        raise SheetError(f"{len(ids)} tags of {size_mm:g} mm do not fit on one {paper} page "
                         f"(at most {cols * rows}); give fewer ids or a smaller --size")
    sheet = Sheet(w, h)
    sheet.items.append(Text(margin_mm, margin_mm + 4.0, 3.5,
                            f"armsm tag36h11 tags, black square {size_mm:g} mm"))
    sheet.items.append(Text(margin_mm, margin_mm + 9.0, 2.6,
                            f"print at 100 % (actual size) on {paper}; cut leaving a white "
                            "border; check the scale bar"))
    used_w = min(len(ids), cols) * (size_mm + gap) - gap
    x0 = (w - used_w) / 2
    for n, tid in enumerate(ids):
        r, c = divmod(n, cols)
        x = x0 + c * (size_mm + gap)
        y = top + r * (size_mm + label + gap)
        sheet.items.extend(tag_rects(int(tid), x, y, size_mm))
        sheet.items.append(Text(x, y + size_mm + label - 0.5, min(3.0, max(1.8, size_mm / 12)),
                                f"id {int(tid)}  {size_mm:g} mm"))
        sheet.marks[f"tag {int(tid)}"] = (x, y, size_mm)
    scale_bar(sheet, margin_mm, h - bottom + 2.0, min(100.0, w - 2 * margin_mm - 70.0))
    return sheet


def board_sheet(board: tuple[int, int], square_mm: float, paper: str = "a4", *,
                margin_mm: float = 6.0) -> Sheet:
    """A page with a chessboard of ``board`` inner corners (columns x rows, as ``armsm
    calibrate camera --board`` takes them: (board[0] + 1) x (board[1] + 1) squares of
    ``square_mm``), the top-left square black, centred, in portrait or (when only that fits)
    landscape, with its sizes and the command that calibrates with it written under it and a
    scale bar. ``SheetError`` when it does not fit."""
    nx, ny = (int(v) for v in board)
    if nx < 2 or ny < 2:
        raise SheetError(f"a board needs at least 2 x 2 inner corners, not {nx}x{ny}")
    if not (square_mm > 0 and math.isfinite(square_mm)):
        raise SheetError(f"the square size must be a positive length in mm, not {square_mm}")
    cols, rows = nx + 1, ny + 1
    bw, bh = cols * square_mm, rows * square_mm
    below = 14.0  # the label line and the scale bar, under the board
    for landscape in (False, True):
        w, h = page_size(paper, landscape)
        if bw + 2 * margin_mm <= w + 1e-9 and bh + below + 2 * margin_mm <= h + 1e-9:
            break
    else:
        wmax, hmax = page_size(paper)
        fit = min(max(wmax, hmax) - 2 * margin_mm,
                  (min(wmax, hmax) - 2 * margin_mm - below) * cols / rows) / cols
        raise SheetError(f"a {cols} x {rows}-square board of {square_mm:g} mm squares "
                         f"({bw:g} x {bh:g} mm) does not fit on {paper} paper; at most "
                         f"{math.floor(fit * 10) / 10:g} mm squares")
    sheet = Sheet(w, h)
    # centred in the space above the text, which keeps a white border all round the squares
    x0 = (w - bw) / 2
    y0 = margin_mm + max(0.0, (h - 2 * margin_mm - below - bh) / 2)
    for r in range(rows):
        for c in range(cols):
            if (r + c) % 2 == 0:
                sheet.items.append(Rect(x0 + c * square_mm, y0 + r * square_mm, square_mm,
                                        square_mm, (x0, y0)))
    sheet.marks["board"] = (x0, y0, square_mm, cols, rows)
    y = y0 + bh + 4.5
    sheet.items.append(Text(margin_mm, y, 2.6,
                            f"armsm chessboard {cols} x {rows} squares of {square_mm:g} mm "
                            f"({nx}x{ny} inner corners): armsm calibrate camera IMAGES --board "
                            f"{nx}x{ny} --square {square_mm:g}; print at 100 %, keep it flat"))
    scale_bar(sheet, margin_mm, y + 3.0, min(100.0, w - 2 * margin_mm - 70.0))
    return sheet


# ---------------------------------------------------------------------------------------------
# Output
# ---------------------------------------------------------------------------------------------
def to_png_image(sheet: Sheet, dpi: float = 300) -> np.ndarray:
    """The sheet rasterised: a uint8 grey image (255 white), ``dpi`` pixels per inch."""
    import cv2

    k = float(dpi) / MM_PER_INCH
    img = np.full((round(sheet.height * k), round(sheet.width * k)), 255, np.uint8)
    for it in sheet.items:
        if isinstance(it, Rect):
            ax, ay = it.anchor or (0.0, 0.0)
            bx, by = round(ax * k), round(ay * k)
            x0, y0 = bx + round((it.x - ax) * k), by + round((it.y - ay) * k)
            x1, y1 = bx + round((it.x + it.w - ax) * k), by + round((it.y + it.h - ay) * k)
            img[max(0, y0):max(0, y1), max(0, x0):max(0, x1)] = 0
        elif isinstance(it, Line):
            cv2.line(img, (round(it.x0 * k), round(it.y0 * k)),
                     (round(it.x1 * k), round(it.y1 * k)), 0,
                     max(1, round(it.width * k)), cv2.LINE_AA)
        else:
            # FONT_HERSHEY_SIMPLEX capitals are about 21.5 units high at scale 1
            px = it.size * k
            cv2.putText(img, it.text, (round(it.x * k), round(it.y * k)),
                        cv2.FONT_HERSHEY_SIMPLEX, px / 21.5, 0, max(1, round(px / 10)),
                        cv2.LINE_AA)
    return img


def to_png(sheet: Sheet, dpi: float = 300) -> bytes:
    """PNG bytes of ``to_png_image``, with a ``pHYs`` chunk giving the resolution."""
    import cv2

    ok, buf = cv2.imencode(".png", to_png_image(sheet, dpi))
    if not ok:
        raise SheetError("could not encode the PNG")
    data = buf.tobytes()
    ppm = round(float(dpi) / 0.0254)
    body = b"pHYs" + struct.pack(">IIB", ppm, ppm, 1)
    chunk = struct.pack(">I", 9) + body + struct.pack(">I", zlib.crc32(body) & 0xFFFFFFFF)
    end_ihdr = 8 + 8 + 13 + 4  # signature, IHDR length+type, its data, its CRC
    return data[:end_ihdr] + chunk + data[end_ihdr:]


def to_pdf(sheet: Sheet, dpi: float = 300) -> bytes:
    """A one-page PDF of the sheet at exact size: ``to_png_image`` at ``dpi`` written by Pillow
    (``pip install 'armsm[print]'``) with that resolution, so the page is ``width`` x
    ``height`` mm. ImportError naming the package without Pillow."""
    import io

    try:
        from PIL import Image
    except ImportError:
        raise ImportError("a PDF needs Pillow: pip install 'armsm[print]' (or write .png "
                          "or .svg)") from None
    out = io.BytesIO()
    Image.fromarray(to_png_image(sheet, dpi)).save(out, "PDF", resolution=float(dpi))
    return out.getvalue()


def _xml(text: str) -> str:
    return text.replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;")


def to_svg(sheet: Sheet) -> str:
    """SVG text of the sheet: width and height in mm, user units mm."""
    out = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{sheet.width:g}mm" '
           f'height="{sheet.height:g}mm" viewBox="0 0 {sheet.width:g} {sheet.height:g}">',
           f'<rect x="0" y="0" width="{sheet.width:g}" height="{sheet.height:g}" fill="#fff"/>',
           '<g fill="#000" shape-rendering="crispEdges">']
    for it in sheet.items:
        if isinstance(it, Rect):
            out.append(f'<rect x="{it.x:.4f}" y="{it.y:.4f}" width="{it.w:.4f}" '
                       f'height="{it.h:.4f}"/>')
    out.append("</g>")
    for it in sheet.items:
        if isinstance(it, Line):
            out.append(f'<line x1="{it.x0:.4f}" y1="{it.y0:.4f}" x2="{it.x1:.4f}" '
                       f'y2="{it.y1:.4f}" stroke="#000" stroke-width="{it.width:g}"/>')
        elif isinstance(it, Text):
            # cap height of Helvetica/Arial is ~0.72 em
            out.append(f'<text x="{it.x:.3f}" y="{it.y:.3f}" font-family="Helvetica, Arial, '
                       f'sans-serif" font-size="{it.size / 0.72:.3f}">{_xml(it.text)}</text>')
    out.append("</svg>\n")
    return "\n".join(out)
