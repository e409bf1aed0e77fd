"""A marker board to print at its true size: PNG (its DPI in the pHYs chunk) or PDF.

The board is OpenCV's own image of it (``BoardSpec.image``) at ``dpi``, on a white page of the
board plus ``margin_mm`` on every side. A PNG states its resolution (pHYs) and the board in
text chunks; a PDF page measures exactly the board and margins in points (1/72 in) and draws
the image over exactly the board's size, so a printer at "actual size" (not "fit to page")
prints it true. In both, a square edge lies within a pixel of its true place (OpenCV puts
edges on whole pixels): 0.085 mm at 300 dpi.
"""

import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ar_relight.core.atomic import atomic_path, check_target
from ar_relight.core.board import BoardSpec
from ar_relight.core.errors import InputError, ParameterError
from ar_relight.core.params import Param

DPI = Param("dpi", 300, "print resolution, dots per inch", int, lo=72, hi=1200)
MARGIN_MM = Param("margin_mm", 10.0, "white margin around the board on every side, mm", float,
                  lo=0.0, hi=500.0)
SUFFIXES = (".png", ".pdf")
MM_PER_INCH = 25.4
PT_PER_INCH = 72.0
# A marker cell (one bit) of fewer pixels than this is not drawn faithfully.
MIN_CELL_PX = 2.0
# Above this many pixels the page is refused before it is drawn (about 270 MB of grey).
MAX_PIXELS = 2 ** 28


@dataclass(frozen=True)
class PrintedBoard:
    """What was written.

    Attributes
    ----------
    path : Path.
    board : BoardSpec.
    dpi : int.
    board_mm, page_mm : (width, height) of the board and of the page (board + margins), mm.
    pixels : (width, height) of the page's image.
    """

    path: Path
    board: BoardSpec
    dpi: int
    board_mm: tuple
    page_mm: tuple
    pixels: tuple


def check_board_path(path):
    """Refuse an output the board cannot be written to, before any work: a suffix other than
    .png or .pdf (``InputError`` naming the file), or a path ``check_target`` refuses."""
    path = Path(path)
    if path.suffix.lower() not in SUFFIXES:
        raise InputError(path, f"unknown suffix {path.suffix!r}: a board is written as "
                               f"{' or '.join(SUFFIXES)}")
    return check_target(path, "the board")


def page_image(board, dpi=DPI.default, margin_mm=MARGIN_MM.default):
    """The page as an image: the board at ``dpi`` centred on white margins.

    Returns
    -------
    image : (H, W) uint8, 0 black, 255 white; row 0 is the top of the printed page, and pixel
        (r, c) covers page point ((c, r) + 0.5) · 25.4 / dpi mm.
    box : (x, y, width, height) int, the board's pixels in ``image``.

    Raises
    ------
    ParameterError
        ``dpi`` or ``margin_mm`` out of range, a marker cell under ``MIN_CELL_PX`` pixels at
        this ``dpi``, or a page of more than ``MAX_PIXELS``.
    """
    if not isinstance(board, BoardSpec):
        raise ParameterError("board", f"expected a BoardSpec, got {type(board).__name__}")
    dpi, margin_mm = DPI.check(dpi), MARGIN_MM.check(margin_mm)
    px_per_mm = dpi / MM_PER_INCH
    cells = board.cv2_board().getDictionary().markerSize + 2  # the bits and a black border
    cell_px = board.marker_length_m * 1000 * px_per_mm / cells
    if cell_px < MIN_CELL_PX:
        raise ParameterError("dpi", f"at {dpi} dpi a marker cell is {cell_px:.1f} px (under "
                                    f"{MIN_CELL_PX:g}); the board needs at least "
                                    f"{int(np.ceil(dpi * MIN_CELL_PX / cell_px))} dpi")
    board_mm = [v * 1000 for v in board.size_m]
    # The page's pixels, then the board's: each within half a pixel of its true size.
    page_px = [round((v + 2 * margin_mm) * px_per_mm) for v in board_mm]
    board_px = [round(v * px_per_mm) for v in board_mm]
    if page_px[0] * page_px[1] > MAX_PIXELS:
        _refuse_page(board, dpi, margin_mm, page_px, cell_px)
    image = np.full(page_px[::-1], 255, np.uint8)
    x0, y0 = ((p - b) // 2 for p, b in zip(page_px, board_px, strict=True))
    drawn = board.cv2_board().generateImage(tuple(board_px), marginSize=0, borderBits=1)
    image[y0:y0 + board_px[1], x0:x0 + board_px[0]] = drawn
    return image, (x0, y0, *board_px)


def _refuse_page(board, dpi, margin_mm, page_px, cell_px):
    """A page of more than MAX_PIXELS: name ``--dpi`` with the most it may be where a lower
    one still draws the marker cells, else the board (no dpi draws it within the limit)."""
    page = f"the page would be {page_px[0]}x{page_px[1]} px at {dpi} dpi (more than " \
           f"{MAX_PIXELS:,} pixels)"
    fits = int(dpi * np.sqrt(MAX_PIXELS / (page_px[0] * page_px[1])))
    least = max(DPI.lo, int(np.ceil(dpi * MIN_CELL_PX / cell_px)))
    if fits >= least:
        raise ParameterError("dpi", f"{page}: at most {fits} dpi")
    size = "x".join(f"{v * 1000:.0f}" for v in board.size_m)
    raise ParameterError("board", f"{page}, and its marker cells need at least {least} dpi: a "
                                  f"{size} mm board with {margin_mm:g} mm margins is too large "
                                  f"to draw; use fewer or smaller squares (in {board.spec!r})")


def write_board(path, board, dpi=DPI.default, margin_mm=MARGIN_MM.default):
    """Write ``board`` to print at true size, as PNG or PDF by ``path``'s suffix, atomically.

    PNG: 8-bit grey, the DPI in its pHYs chunk (as whole pixels per metre: 300 dpi reads back
    as 299.9994), text chunks ``ar-relight.board`` (the spec), ``ar-relight.board_mm``,
    ``ar-relight.page_mm`` (``WxH``) and ``ar-relight.dpi``. PDF: one page of the board and
    margins in points, the image (Flate, 8-bit grey, not interpolated) drawn over exactly the
    board's size.

    Returns
    -------
    PrintedBoard

    Raises
    ------
    InputError
        The path (:func:`check_board_path`), before anything is drawn.
    ParameterError
        From :func:`page_image`.
    """
    path = check_board_path(path)
    image, box = page_image(board, dpi, margin_mm)
    dpi, margin_mm = DPI.check(dpi), MARGIN_MM.check(margin_mm)
    board_mm = tuple(v * 1000 for v in board.size_m)
    page_mm = tuple(v + 2 * margin_mm for v in board_mm)
    info = PrintedBoard(path, board, dpi, board_mm, page_mm, (image.shape[1], image.shape[0]))
    with atomic_path(path, "the board") as tmp:
        if path.suffix.lower() == ".png":
            _write_png(tmp, image, info)
        else:
            Path(tmp).write_bytes(_pdf_bytes(image, box, info, margin_mm))
    return info


def _write_png(tmp, image, info):
    from PIL import Image, PngImagePlugin

    text = PngImagePlugin.PngInfo()
    text.add_text("ar-relight.board", info.board.spec)
    text.add_text("ar-relight.board_mm", "{:.3f}x{:.3f}".format(*info.board_mm))
    text.add_text("ar-relight.page_mm", "{:.3f}x{:.3f}".format(*info.page_mm))
    text.add_text("ar-relight.dpi", str(info.dpi))
    Image.fromarray(image, "L").save(tmp, format="PNG", dpi=(info.dpi, info.dpi),
                                     pnginfo=text, optimize=True)


def _pdf_bytes(image, box, info, margin_mm):
    """A one-page PDF: MediaBox = the page in points; the board's pixels (``box`` of
    ``image``) drawn over the board's exact size at ``margin_mm`` from the page's edges
    (PDF's y axis points up: the board's bottom edge is a margin above the page's)."""
    pt = PT_PER_INCH / MM_PER_INCH
    x0, y0, bw, bh = box
    pixels = np.ascontiguousarray(image[y0:y0 + bh, x0:x0 + bw])
    page_w, page_h = (v * pt for v in info.page_mm)
    draw_w, draw_h = (v * pt for v in info.board_mm)
    m = margin_mm * pt
    content = f"q {draw_w:.4f} 0 0 {draw_h:.4f} {m:.4f} {m:.4f} cm /Board Do Q\n".encode()
    data = zlib.compress(pixels.tobytes(), 9)
    title = info.board.spec.replace("\\", "\\\\").replace("(", "\\(").replace(")", "\\)")
    objects = [
        b"<< /Type /Catalog /Pages 2 0 R >>",
        b"<< /Type /Pages /Kids [3 0 R] /Count 1 >>",
        (f"<< /Type /Page /Parent 2 0 R /MediaBox [0 0 {page_w:.4f} {page_h:.4f}] "
         f"/Resources << /XObject << /Board 4 0 R >> >> /Contents 5 0 R >>").encode(),
        (f"<< /Type /XObject /Subtype /Image /Width {bw} /Height {bh} /ColorSpace /DeviceGray "
         f"/BitsPerComponent 8 /Interpolate false /Filter /FlateDecode /Length {len(data)} >>"
         f"\nstream\n").encode() + data + b"\nendstream",
        f"<< /Length {len(content)} >>\nstream\n".encode() + content + b"endstream",
        (f"<< /Title (ar-relight board {title}) /Subject (board {info.board_mm[0]:.3f} x "
         f"{info.board_mm[1]:.3f} mm, print at actual size) /Producer (ar-relight) >>"
         ).encode(),
    ]
    out = bytearray(b"%PDF-1.4\n%\xe2\xe3\xcf\xd3\n")
    offsets = []
    for i, body in enumerate(objects, 1):
        offsets.append(len(out))
        out += f"{i} 0 obj\n".encode() + body + b"\nendobj\n"
    xref = len(out)
    out += f"xref\n0 {len(objects) + 1}\n0000000000 65535 f \n".encode()
    out += b"".join(f"{o:010d} 00000 n \n".encode() for o in offsets)
    out += (f"trailer\n<< /Size {len(objects) + 1} /Root 1 0 R /Info {len(objects)} 0 R >>\n"
            f"startxref\n{xref}\n%%EOF\n").encode()
    return bytes(out)
