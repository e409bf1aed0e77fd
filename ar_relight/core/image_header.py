"""An image file's size from its header, checked against memory before any decoder runs.

A header can claim any size: a 100-byte PNG saying 20000 x 20000 made Pillow raise its
``DecompressionBombError`` while the photo's EXIF was read, and a decoder given such a file
allocates what the header says before it finds the data missing. So every reader of image
files (:mod:`ar_relight.core.imageio`, the photos' EXIF) first reads the header here and
refuses, naming the file and the size, what would not fit: more pixels than OpenCV decodes
(``CV_IO_MAX_IMAGE_PIXELS``, 2^30 unless set) or more memory than is available
(:mod:`ar_relight.core.memory`). This check is the one guard: Pillow's own pixel limit is
turned off where Pillow opens a file (:func:`pillow_open`), so a photo that fits is read
whatever its size, and one that does not is refused on one line.

Formats read: PNG, JPEG, TIFF, BMP, GIF, WebP, PNM, OpenEXR, Radiance RGBE. A file of
another format, or a header that does not say its size, passes: its decoder's own checks
apply.
"""

import contextlib
import os
import re
import struct
from dataclasses import dataclass
from pathlib import Path

from ar_relight.core.errors import InputError
from ar_relight.core.memory import MEMORY_SHARE, available_bytes, gib

#: Bytes of the file's start read for its header (an EXR's attributes, a JPEG's markers
#: after an EXIF block of up to 64 KiB).
HEADER_BYTES = 1 << 18
#: Copies of the decoded pixels a read may hold at once (the decoder's buffer, the colour
#: conversion, the caller's float32 copy): the need is this times the decoded size.
DECODE_COPIES = 3


@dataclass(frozen=True)
class ImageHeader:
    """What a header says: ``format`` ('png', ...), ``width`` and ``height`` in pixels,
    ``channels`` as decoded, ``bytes_per_sample`` as decoded."""

    format: str
    width: int
    height: int
    channels: int
    bytes_per_sample: int

    @property
    def decoded_bytes(self):
        return self.width * self.height * self.channels * self.bytes_per_sample


def opencv_max_pixels():
    """The most pixels OpenCV decodes (its ``CV_IO_MAX_IMAGE_PIXELS``, default 2^30)."""
    with contextlib.suppress(ValueError):
        return int(os.environ.get("CV_IO_MAX_IMAGE_PIXELS", 1 << 30))
    return 1 << 30


def read_header(head, read_at=None):
    """The :class:`ImageHeader` of a file whose first bytes are ``head``, or None when the
    format is not one of those read here or its header does not say the size.
    ``read_at(offset, n)`` → bytes reads further into the file (a TIFF's IFD may lie at
    its end).

    >>> read_header(b"GIF89a" + bytes([64, 0, 32, 0]) + bytes(8))
    ImageHeader(format='gif', width=64, height=32, channels=3, bytes_per_sample=1)
    """
    with contextlib.suppress(struct.error, IndexError, ValueError, OSError):
        header = _tiff(head, read_at)
        if header is not None:
            return header
    for parse in (_png, _jpeg, _bmp, _gif, _webp, _pnm, _exr, _rgbe):
        with contextlib.suppress(struct.error, IndexError, ValueError):
            header = parse(head)
            if header is not None:
                return header
    return None


def check_image_file(path, head=None):
    """Refuse ``path`` when its header claims a size that cannot be decoded here; returns
    its :class:`ImageHeader` (or None, see :func:`read_header`).

    Raises
    ------
    InputError
        Naming the file, its claimed size and the limit: zero pixels, more than OpenCV
        decodes, or more than :data:`~ar_relight.core.memory.MEMORY_SHARE` of the available
        memory for :data:`DECODE_COPIES` copies.
    """
    path = Path(path)
    if head is None:
        with open(path, "rb") as f:
            head = f.read(HEADER_BYTES)

    def read_at(offset, n):
        with open(path, "rb") as f:
            f.seek(offset)
            return f.read(n)

    header = read_header(bytes(head[:HEADER_BYTES]), read_at)
    if header is None:
        return None
    w, h = header.width, header.height
    said = f"its {header.format.upper()} header says {w}x{h} pixels"
    if w <= 0 or h <= 0:
        raise InputError(path, f"{said}: an image with no pixels")
    if w * h > opencv_max_pixels():
        raise InputError(path, f"{said} ({w * h:,}), more than the {opencv_max_pixels():,} "
                               "an image may have (OpenCV's CV_IO_MAX_IMAGE_PIXELS)")
    need = DECODE_COPIES * header.decoded_bytes
    room = available_bytes()
    if room is not None and need > MEMORY_SHARE * room:
        raise InputError(path, f"{said}: decoding needs {gib(need)}, more than "
                               f"{MEMORY_SHARE:.0%} of the {gib(room)} available")
    return header


def pillow_limit_off():
    """Turn Pillow's own pixel limit off, for images :func:`check_image_file` has passed
    (this module's check is the guard; see the module's doc): a library decoding them (a
    glTF's textures through trimesh) must not refuse by another rule."""
    from PIL import Image

    Image.MAX_IMAGE_PIXELS = None


@contextlib.contextmanager
def pillow_open(path):
    """``PIL.Image.open(path)`` after :func:`check_image_file`, with Pillow's own pixel limit
    off (:func:`pillow_limit_off`)."""
    from PIL import Image

    check_image_file(path)
    pillow_limit_off()
    with Image.open(path) as img:
        yield img


# -- the formats -------------------------------------------------------------------------------

_PNG_CHANNELS = {0: 1, 2: 3, 3: 3, 4: 2, 6: 4}  # colour type → channels decoded


def _png(b):
    if not b.startswith(b"\x89PNG\r\n\x1a\n") or b[12:16] != b"IHDR":
        return None
    w, h, depth, colour = struct.unpack(">IIBB", b[16:26])
    return ImageHeader("png", w, h, _PNG_CHANNELS.get(colour, 4), 2 if depth == 16 else 1)


# SOF markers: baseline, extended, progressive, lossless (not DHT C4, JPG C8, DAC CC).
_SOF = {0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF}


def _jpeg(b):
    if not b.startswith(b"\xff\xd8"):
        return None
    i = 2
    while i + 9 < len(b):
        if b[i] != 0xFF:
            return None
        marker = b[i + 1]
        if marker == 0xFF:  # fill byte
            i += 1
            continue
        if marker in (0x01, *range(0xD0, 0xD8)):  # markers without a length
            i += 2
            continue
        length = struct.unpack(">H", b[i + 2:i + 4])[0]
        if marker in _SOF:
            precision, h, w, n = struct.unpack(">BHHB", b[i + 4:i + 10])
            if h == 0:  # the height comes in a DNL marker after the first scan
                return None
            return ImageHeader("jpeg", w, h, 3 if n >= 3 else n, 2 if precision > 8 else 1)
        i += 2 + length
    return None


def _tiff(b, read_at=None):
    order = {b"II*\x00": "<", b"MM\x00*": ">"}.get(b[:4])
    if order is None:
        return None
    (ifd,) = struct.unpack(order + "I", b[4:8])
    if ifd + 2 > len(b) and read_at is not None:  # many writers put the IFD at the end
        b, ifd = read_at(ifd, 2 + 12 * 4096), 0
    (n,) = struct.unpack(order + "H", b[ifd:ifd + 2])
    tags = {}
    for k in range(n):
        tag, kind, count, raw = struct.unpack(order + "HHI4s", b[ifd + 2 + 12 * k:][:12])
        value = struct.unpack(order + ("H" if kind == 3 else "I"), raw[:2 if kind == 3 else 4])
        tags[tag] = value[0] if count == 1 or tag != 258 else None
    w, h = tags.get(256), tags.get(257)
    if w is None or h is None:
        return None
    bits = tags.get(258) or 16  # several samples: their sizes lie elsewhere; assume 16
    return ImageHeader("tiff", w, h, max(3, tags.get(277, 1)), 2 if bits > 8 else 1)


def _bmp(b):
    if not b.startswith(b"BM"):
        return None
    w, h = struct.unpack("<ii", b[18:26])
    return ImageHeader("bmp", abs(w), abs(h), 3, 1)


def _gif(b):
    if b[:6] not in (b"GIF87a", b"GIF89a"):
        return None
    w, h = struct.unpack("<HH", b[6:10])
    return ImageHeader("gif", w, h, 3, 1)


def _webp(b):
    if b[:4] != b"RIFF" or b[8:12] != b"WEBP":
        return None
    chunk = b[12:16]
    if chunk == b"VP8X":
        w = 1 + int.from_bytes(b[24:27], "little")
        h = 1 + int.from_bytes(b[27:30], "little")
    elif chunk == b"VP8 ":
        w, h = (v & 0x3FFF for v in struct.unpack("<HH", b[26:30]))
    elif chunk == b"VP8L":
        bits = int.from_bytes(b[21:25], "little")
        w, h = 1 + (bits & 0x3FFF), 1 + ((bits >> 14) & 0x3FFF)
    else:
        return None
    return ImageHeader("webp", w, h, 4, 1)


_PNM = re.compile(rb"^P([1-6])(?:\s+|#[^\n]*\n)+(\d+)(?:\s+|#[^\n]*\n)+(\d+)"
                  rb"(?:(?:\s+|#[^\n]*\n)+(\d+))?")


def _pnm(b):
    m = _PNM.match(b[:1024])
    if m is None:
        return None
    kind, w, h = int(m[1]), int(m[2]), int(m[3])
    top = int(m[4]) if m[4] is not None and kind not in (1, 4) else 1
    return ImageHeader("pnm", w, h, 3 if kind in (3, 6) else 1, 2 if top > 255 else 1)


def _exr(b):
    if not b.startswith(b"\x76\x2f\x31\x01"):
        return None
    i, window, channels = 8, None, 3
    while i < len(b) and b[i] != 0:
        name_end = b.index(b"\0", i)
        kind_end = b.index(b"\0", name_end + 1)
        name, kind = b[i:name_end], b[name_end + 1:kind_end]
        (size,) = struct.unpack("<i", b[kind_end + 1:kind_end + 5])
        value = b[kind_end + 5:kind_end + 5 + size]
        if name == b"dataWindow" and kind == b"box2i":
            window = struct.unpack("<iiii", value)
        elif name == b"channels" and kind == b"chlist":
            channels = _exr_channel_count(value)
        i = kind_end + 5 + size
    if window is None:
        return None
    x0, y0, x1, y1 = window
    # Every channel read as float32, then R, G, B as float32 (read_exr).
    return ImageHeader("exr", x1 - x0 + 1, y1 - y0 + 1, max(channels, 3), 4)


def _exr_channel_count(chlist):
    """The channels of an EXR ``chlist`` value: each a name, a zero, then 16 bytes (pixel
    type, linearity, reserved, x and y sampling); an empty name ends it."""
    i, n = 0, 0
    while i < len(chlist) and chlist[i] != 0:
        i = chlist.index(b"\0", i) + 1 + 16
        n += 1
    return max(n, 1)


_RGBE_RESOLUTION = re.compile(rb"\n\n([+-][XY]) (\d+) ([+-][XY]) (\d+)\s*\n")


def _rgbe(b):
    if b"#?" not in b[:4096]:
        return None
    m = _RGBE_RESOLUTION.search(b[:65536 + 64])
    if m is None:
        return None
    rows, cols = int(m[2]), int(m[4])
    return ImageHeader("hdr", cols, rows, 3, 4)
