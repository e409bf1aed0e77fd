"""Image files: 8-bit frames (PNG/JPEG), HDR maps (OpenEXR, Radiance .hdr).

Convention
----------
In memory, colour images are RGB (not OpenCV's BGR), row 0 at the top. HDR images are
(H, W, 3) float32, scene-linear. EXR files are written float32 unless ``half=True`` is asked
for and every value fits float16 (|x| <= 65504): a real sun does not. Radiance ``.hdr`` files
are RGBE: an 8-bit mantissa per channel and one shared exponent per pixel, so a channel keeps
about 1 % of the pixel's brightest channel (see :func:`write_hdr`).

Reading HDR files made by other tools: an EXR's R, G, B are read whatever their pixel types
(half, float, uint, mixed), a luminance-only (Y) file as grey; alpha, other channels, layers
and parts are left out and logged. A Radiance file is read in any of its eight orientations
and with header lines before its ``#?`` line. A file whose content is the other format than
its suffix says is read as what it is (logged). What cannot be read is refused naming the
file, on one line: OpenEXR and OpenCV print their own reports of a bad file on the process's
stderr, so those are caught and logged instead (:mod:`ar_relight.core.native_output`), and a
JPEG or PNG its decoder calls corrupt is refused rather than read in part. Every reader
checks the header's size against memory first (:mod:`ar_relight.core.image_header`).
"""

import logging
import re
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from ar_relight.core.atomic import atomic_path, write_bytes
from ar_relight.core.errors import InputError
from ar_relight.core.image_header import HEADER_BYTES, check_image_file
from ar_relight.core.native_output import quietly
from ar_relight.core.validate import check_array

log = logging.getLogger(__name__)

FLOAT16_MAX = 65504.0
# RGBE's exponent byte holds 2^-128 .. 2^127: OpenCV wraps the exponent of a pixel of 2^127 or
# more to 0, which reads back black.
RGBE_MAX = 2.0 ** 127


# What a decoder prints when it read a file whose data is damaged and gave pixels anyway
# (libjpeg fills what is missing with grey): such a file is refused, not read in part.
_CORRUPT = re.compile(r"Corrupt JPEG data|Premature end of JPEG file|JPEG datastream|"
                      r"libpng error", re.I)


def decode_image(path, noun="image"):
    """An image file decoded by OpenCV as stored: (H, W) or (H, W, C) of its own dtype, the
    channels in OpenCV's order (BGR, BGRA). The header's size is checked first
    (:func:`ar_relight.core.image_header.check_image_file`), what the decoder prints is
    caught (logged at DEBUG), and a file it calls corrupt is refused.

    Raises
    ------
    InputError
        Naming the file (``noun`` says what it is: ``"image"``, ``"the photo"``): missing,
        empty, a size that cannot be decoded, truncated, not an image, or corrupt (with the
        decoder's words).
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(path, f"{noun.removeprefix('the ')} file not found")
    data = np.fromfile(path, dtype=np.uint8)
    if not data.size:
        raise InputError(path, "empty file (0 bytes)")
    check_image_file(path, data[:HEADER_BYTES].tobytes())
    img, error, lines = _decoded(data)
    if img is None:
        said = f": {_native_reason(path, error, lines)}" if error or lines else ""
        raise InputError(path, f"cannot decode {noun} ({data.size} bytes; truncated or not an "
                               f"image{said})")
    corrupt = [line for line in lines if _CORRUPT.search(line)]
    if corrupt:
        raise InputError(path, f"corrupt: the decoder says {corrupt[0]!r}; refused rather "
                               "than read in part")
    return img


def _decoded(data):
    """``cv2.imdecode`` of the file's bytes with what it printed: (image or None, error or
    None, lines). Lines that would refuse the file but may be another thread's (the window
    was shared) are checked by decoding it again alone."""
    img, error, window = quietly(lambda: cv2.imdecode(data, cv2.IMREAD_UNCHANGED))
    if window.shared and (img is None or any(_CORRUPT.search(x) for x in window.lines)):
        img, error, window = quietly(lambda: cv2.imdecode(data, cv2.IMREAD_UNCHANGED),
                                     alone=True)
    return img, error, window.lines


def read_image8(path):
    """Read an 8-bit image as (H, W, 3) uint8 RGB, or (H, W) for a grey file.

    Raises
    ------
    InputError
        Naming the file when it is missing, truncated, corrupt, too large or not an image
        (:func:`decode_image`), or not 8-bit.
    """
    path = Path(path)
    img = decode_image(path)
    if img.dtype != np.uint8:
        raise InputError(path, f"expected an 8-bit image, got {img.dtype}")
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGRA2RGB if img.shape[2] == 4 else cv2.COLOR_BGR2RGB)
    return img


def write_image8(path, img, jpeg_quality=95):
    """Write an (H, W, 3) uint8 RGB or (H, W) grey image atomically; format from the suffix."""
    img = np.asarray(img)
    if img.dtype != np.uint8:
        raise InputError("img", f"expected uint8, got {img.dtype}")
    suffix = Path(path).suffix.lower()
    bgr = cv2.cvtColor(img, cv2.COLOR_RGB2BGR) if img.ndim == 3 else img
    params = [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality), cv2.IMWRITE_JPEG_SAMPLING_FACTOR,
              cv2.IMWRITE_JPEG_SAMPLING_FACTOR_444] if suffix in (".jpg", ".jpeg") else [
        cv2.IMWRITE_PNG_COMPRESSION, 4]
    ok, buf = cv2.imencode(suffix, bgr, params)
    if not ok:
        raise InputError(path, f"cannot encode an image as {suffix!r}")
    write_bytes(path, buf.tobytes())


def write_exr(path, rgb, half=False):
    """Write (H, W, 3) float32 scene-linear RGB to an OpenEXR file atomically (ZIP).

    ``half=True`` stores float16, only if every value fits; otherwise float32 is kept.
    """
    import OpenEXR

    rgb = check_array("rgb", rgb, (None, None, 3), finite=True).astype(np.float32)
    if half and np.abs(rgb).max(initial=0.0) <= FLOAT16_MAX:
        rgb = rgb.astype(np.float16)
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    with atomic_path(path) as tmp, OpenEXR.File(header, {"RGB": np.ascontiguousarray(rgb)}) as f:
        f.write(str(tmp))


EXR_MAGIC = b"\x76\x2f\x31\x01"
RGBE_MAGIC = b"#?"


def _sniff(path):
    """'exr', 'hdr' or None: the format ``path``'s first bytes say (a Radiance header may
    carry lines before its ``#?`` line, as some tools write it)."""
    with open(path, "rb") as f:
        head = f.read(4096)
    if head.startswith(EXR_MAGIC):
        return "exr"
    if head.startswith(RGBE_MAGIC) or b"\n#?RADIANCE" in head or b"\n#?RGBE" in head:
        return "hdr"
    return None


def _existing(path, kind):
    """``path`` as a Path, refused when missing or empty."""
    path = Path(path)
    if not path.is_file():
        raise InputError(path, f"{kind} file not found")
    if path.stat().st_size == 0:
        raise InputError(path, "empty file (0 bytes)")
    return path


def _quietly(read):
    """Call ``read()`` with what native libraries print caught rather than shown
    (:func:`ar_relight.core.native_output.quietly`): (value or None, the exception or None,
    the lines printed meanwhile)."""
    value, error, window = quietly(read)
    return value, error, window.lines


# OpenCV's error text: "OpenCV(5.1.0) FILE:LINE: error: (-2:Unspecified error) WHAT in
# function 'WHERE'".
_CV_ERROR = re.compile(r"error: \(-?\d+:[^)]*\) (.*?)(?: in function '[^']*')?\s*$")


def _native_reason(path, error, lines):
    """The most telling line of a native reader's failure, without the file's name."""
    said = [line for line in lines if not line.startswith("Warning: Exception raised")]
    text = said[-1] if said else str(error)
    if (m := _CV_ERROR.search(text)) is not None:
        text = m[1]
    for prefix in (f"{path}: ", f"{path.name}: "):
        text = text.removeprefix(prefix)
    return text.strip() or type(error).__name__


@dataclass(frozen=True)
class _ExrChannel:
    """One channel as read: pixels (h, w) of its own dtype, its sampling and pixel type."""

    pixels: np.ndarray
    sampling: tuple
    type: str


def _exr_parts(path):
    """Every part of an EXR file as (header, {name: _ExrChannel}), read with OpenEXR (any
    pixel type: each channel its own array). Closing the file empties OpenEXR's own dicts,
    so what is needed is copied out first."""
    import OpenEXR

    with OpenEXR.File(str(path), separate_channels=True) as f:
        return [(dict(f.header(i)), {
            name: _ExrChannel(np.array(ch.pixels), (ch.xSampling, ch.ySampling),
                              str(ch.type()).rsplit(".", 1)[-1])
            for name, ch in f.channels(i).items()}) for i in range(len(f.parts))]


def _colour_names(names):
    """Which channels of a part hold its colour: ``(R, G, B)`` names, ``(Y,)`` for a
    luminance image, or None; and a note on how they were chosen (or None)."""
    if {"R", "G", "B"} <= names:
        return ("R", "G", "B"), None
    prefixes = {n.rsplit(".", 1)[0] for n in names if "." in n}
    layers = sorted(p for p in prefixes if {f"{p}.{c}" for c in "RGB"} <= names)
    if len(layers) == 1:
        return tuple(f"{layers[0]}.{c}" for c in "RGB"), f"colour from layer {layers[0]!r}"
    if layers:
        return None, f"layers {', '.join(repr(x) for x in layers)} all hold R, G, B and " \
                     "none is the top-level colour"
    if "Y" in names:
        return ("Y",), "luminance only (Y): read as grey"
    return None, None


def _exr_window(header, rgb, path):
    """Place the data window's pixels in the display window (outside: 0), as OpenEXR
    defines the image; logged when the two differ."""
    (dx0, dy0), (dx1, dy1) = (np.asarray(v, np.int64) for v in header["dataWindow"])
    (wx0, wy0), (wx1, wy1) = (np.asarray(v, np.int64) for v in header["displayWindow"])
    if (dx0, dy0, dx1, dy1) == (wx0, wy0, wx1, wy1):
        return rgb
    out = np.zeros((wy1 - wy0 + 1, wx1 - wx0 + 1, 3), np.float32)
    x0, y0, x1, y1 = max(dx0, wx0), max(dy0, wy0), min(dx1, wx1), min(dy1, wy1)
    if x0 <= x1 and y0 <= y1:
        out[y0 - wy0:y1 - wy0 + 1, x0 - wx0:x1 - wx0 + 1] = \
            rgb[y0 - dy0:y1 - dy0 + 1, x0 - dx0:x1 - dx0 + 1]
    log.warning("%s: data window %s..%s differs from the display window %s..%s: pixels "
                "placed in the display window, 0 where there is no data", path,
                (int(dx0), int(dy0)), (int(dx1), int(dy1)), (int(wx0), int(wy0)),
                (int(wx1), int(wy1)))
    return out


def _exr_colour(path, parts):
    """(H, W, 3) float32 colour of the first part that has any, and what was left out."""
    for index, (header, channels) in enumerate(parts):
        names, note = _colour_names(set(channels))
        if names is None:
            if note:
                raise InputError(path, f"cannot tell which channels are the colour: {note}")
            continue
        for n in names:
            if channels[n].sampling != (1, 1):
                raise InputError(path, f"channel {n!r} is subsampled "
                                       f"{'x'.join(map(str, channels[n].sampling))}; only "
                                       "full-resolution colour is read")
        planes = [channels[n].pixels.astype(np.float32) for n in names]
        rgb = np.stack(planes * 3 if len(planes) == 1 else planes, axis=-1)
        types = sorted({channels[n].type for n in names})
        left = sorted(set(channels) - set(names))
        _log_exr_choice(path, index, len(parts), names, types, left, note)
        return _exr_window(header, rgb, path)
    found = sorted({n for _, channels in parts for n in channels})
    raise InputError(path, f"no colour channels (R, G, B or Y); it has {', '.join(found)}")


def _log_exr_choice(path, index, n_parts, names, types, left, note):
    """Say what was read of an EXR and what was left out."""
    if note and names == ("Y",):
        log.warning("%s: %s", path, note)
    elif note:
        log.info("%s: %s", path, note)
    if "UINT" in types:
        log.info("%s: %s stored as unsigned integers, read as numbers", path, ", ".join(names))
    out = "; left out " + ", ".join("A (alpha)" if n == "A" else n for n in left) if left else ""
    log.info("%s: read %s (%s)%s", path, ", ".join(names), "/".join(types), out)
    if n_parts > 1:
        log.info("%s: read part %d; left out the other %d parts", path, index, n_parts - 1)


def read_exr(path):
    """Read an OpenEXR file's colour as (H, W, 3) float32.

    R, G, B (top level, or of the one layer that has them) of any pixel type, each cast to
    float32; a file with only Y (luminance) is read as grey (a warning). Alpha, other
    channels, layers and parts are left out (logged). Pixels outside the data window are 0.

    Raises
    ------
    InputError
        Naming the file: missing, empty, not an EXR, truncated or corrupt (with OpenEXR's
        reason), no colour channels (listing those it has), colour in several layers, or
        subsampled colour.
    """
    path = _existing(path, "EXR")
    check_image_file(path)
    parts, error, lines = _quietly(lambda: _exr_parts(path))
    # A truncated file opens with no parts, or with OpenEXR's error codes printed: refused,
    # never read in part.
    if error is not None or not parts or any("EXR_ERR_" in line for line in lines):
        what = "truncated or corrupt" if _sniff(path) == "exr" else "not an OpenEXR file"
        raise InputError(path, f"cannot read EXR: {_native_reason(path, error, lines)}; "
                               f"{what}")
    if lines:
        log.warning("%s: OpenEXR said: %s", path, " | ".join(lines))
    return np.ascontiguousarray(_exr_colour(path, parts), dtype=np.float32)


def write_hdr(path, rgb):
    """Write (H, W, 3) float32 scene-linear RGB to a Radiance ``.hdr`` (RGBE) file atomically.

    Rows are written top first (``-Y H +X W``), channels in the file's R, G, B order; OpenCV's
    encoder run-length encodes the scanlines where the format allows (widths 8..32767), as
    Radiance's own tools do.

    Precision: each pixel keeps one exponent, that of its brightest channel ``m``, and an 8-bit
    mantissa per channel, truncated (not rounded). A channel ``c`` reads back as ``c'`` with
    ``c - 2^-7 * m < c' <= c``: under 0.8 % of ``m``, so dim channels beside a bright one lose
    relative precision, and a pixel with ``m < 1e-32`` reads back black.

    Raises
    ------
    ShapeError
        ``rgb`` is not (H, W, 3) or holds NaN/Inf.
    InputError
        ``rgb`` has a negative value or one of 2^127 or more (RGBE stores neither).
    """
    rgb = check_array("rgb", rgb, (None, None, 3), finite=True).astype(np.float32)
    lo, hi = float(rgb.min(initial=0.0)), float(rgb.max(initial=0.0))
    if lo < 0 or hi >= RGBE_MAX:
        raise InputError("rgb", f"values {lo:g}..{hi:g}; Radiance RGBE stores 0 <= x < 2^127")
    ok, buf = cv2.imencode(".hdr", np.ascontiguousarray(rgb[..., ::-1]))  # OpenCV takes BGR
    if not ok:
        raise InputError(path, "cannot encode a Radiance HDR image")
    write_bytes(path, buf.tobytes())


# A Radiance resolution line: two axes, each a sign, X or Y and a count.
_RESOLUTION = re.compile(rb"^([+-])([XY]) (\d+) ([+-])([XY]) (\d+)$")
_RGBE_HEADER_MAX = 65536


def _rgbe_header(path, data):
    """Parse a Radiance header: (offset of the pixel data, resolution match).

    Header lines up to the blank line, then the resolution line; a ``#?`` line must be among
    the header lines (not necessarily the first: some tools write one before it)."""
    end = data.find(b"\n\n", 0, _RGBE_HEADER_MAX)
    if end < 0:
        raise InputError(path, "not a Radiance HDR file (no header ending in a blank line)")
    header = data[:end].split(b"\n")
    if not any(line.startswith(RGBE_MAGIC) for line in header):
        raise InputError(path, f"not a Radiance HDR file (starts with {data[:16]!r})")
    for line in header:
        if line.startswith(b"FORMAT=") and line.strip() != b"FORMAT=32-bit_rle_rgbe":
            raise InputError(path, f"Radiance pixel format {line[7:].decode(errors='replace')!r}"
                                   " is not read (only 32-bit_rle_rgbe)")
    eol = data.find(b"\n", end + 2)
    eol = len(data) if eol < 0 else eol
    line = data[end + 2:eol].strip()
    res = _RESOLUTION.match(line)
    if res is None or res[2] == res[5]:
        raise InputError(path, f"bad Radiance resolution line {line[:40]!r}")
    return eol + 1, res


def _rgbe_min_bytes(scanlines, width):
    """The fewest bytes ``scanlines`` RGBE scanlines of ``width`` pixels can take: flat
    (4 bytes a pixel) or run-length encoded (a 4-byte marker, then runs of up to 127)."""
    flat = 4 * width
    rle = 4 + 8 * -(-width // 127) if 8 <= width <= 0x7FFF else flat
    return scanlines * min(flat, rle)


def _orient(img, res):
    """Decoded scanlines (n1, n2, 3) → the image, row 0 at the top, column 0 at the left,
    for any of Radiance's eight resolution lines (``-Y N +X M`` is the usual one)."""
    s1, a1, _, s2, _, _ = (g.decode() for g in res.groups())
    if a1 == "Y":
        return img[::-1 if s1 == "+" else 1, ::-1 if s2 == "-" else 1]
    img = img.transpose(1, 0, 2)  # scanlines are columns
    return img[::-1 if s2 == "+" else 1, ::-1 if s1 == "-" else 1]


def read_hdr(path):
    """Read a Radiance .hdr (RGBE) file as (H, W, 3) float32 RGB.

    Any of the eight orientations of the resolution line, and header lines before the ``#?``
    line, are read (OpenCV reads neither: the header is rewritten in memory for it).

    Raises
    ------
    InputError
        Naming the file: missing, empty, not a Radiance file, a pixel format other than RGBE,
        a bad resolution line, or pixel data that is truncated or corrupt (with the sizes).
    """
    path = _existing(path, "HDR")
    data = path.read_bytes()
    check_image_file(path, data[:HEADER_BYTES])
    start, res = _rgbe_header(path, data)
    n1, n2 = int(res[3]), int(res[6])
    pixels = len(data) - start
    need = _rgbe_min_bytes(n1, n2)
    if n1 == 0 or n2 == 0 or pixels < need:
        raise InputError(path, f"truncated: {pixels} bytes of pixel data, at least {need} "
                               f"needed for {n1} scanlines of {n2} pixels")
    standard = data.startswith(RGBE_MAGIC) and res[1] + res[2] + res[4] + res[5] == b"-Y+X"
    if standard:
        def decode():
            return cv2.imread(str(path), cv2.IMREAD_ANYDEPTH | cv2.IMREAD_COLOR)
    else:
        rewritten = b"#?RADIANCE\nFORMAT=32-bit_rle_rgbe\n\n-Y %d +X %d\n" % (n1, n2)

        def decode():
            buf = np.frombuffer(rewritten + data[start:], np.uint8)
            return cv2.imdecode(buf, cv2.IMREAD_ANYDEPTH | cv2.IMREAD_COLOR)
    img, error, lines = _quietly(decode)
    if img is None or img.dtype != np.float32 or img.shape[:2] != (n1, n2):
        reason = _native_reason(path, error, lines) if (error or lines) else "no image"
        raise InputError(path, f"cannot decode the Radiance pixel data ({pixels} bytes for "
                               f"{n1} scanlines of {n2} pixels: {reason}); truncated or "
                               "corrupt")
    if res[1] + res[2] + res[4] + res[5] != b"-Y+X":
        log.info("%s: resolution line %r: turned to rows from the top", path, res[0].decode())
    return np.ascontiguousarray(_orient(img[..., ::-1], res))


def read_hdr_image(path):
    """Read an HDR image: ``.exr``, or ``.hdr``/``.pic`` (Radiance), as (H, W, 3) float32 RGB.

    The suffix chooses the format; a file whose content is the other format is read as what
    it is, with a warning.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".exr", ".hdr", ".pic"):
        raise InputError(path, f"unknown HDR image type {suffix!r} (expected .exr or .hdr)")
    kind = "exr" if suffix == ".exr" else "hdr"
    found = _sniff(_existing(path, "EXR" if kind == "exr" else "HDR"))
    if found is not None and found != kind:
        log.warning("%s: the file is %s despite its suffix; read as such", path,
                    "OpenEXR" if found == "exr" else "Radiance RGBE")
        kind = found
    return read_exr(path) if kind == "exr" else read_hdr(path)
