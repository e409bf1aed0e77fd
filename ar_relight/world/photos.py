"""Bracketed photo files of a radiance image, as a camera writes them.

A radiance image (H, W, 3) float32 in relative units is exposed through a
``world.sensor.Sensor`` at several exposure times (optionally other apertures and ISOs: the
sensor's linear signal is ``radiance * t * (N0 / N)^2 * ISO / ISO0``), and written as JPEG
(quality 92, 4:4:4), 8-bit PNG or 16-bit linear PNG/TIFF (a raw developer's linear output:
electrons / full well * 65535), each with EXIF ExposureTime, FNumber and ISO in the Exif IFD.
Optional hand-held shake (per photo: a sub-pixel shift and a small rotation about the image
centre, applied to the radiance before exposure) and a moving ghost (a dark blob, radiance
times ``ghost_factor``, at another place in each photo).
"""

import io
import struct
import zlib
from dataclasses import dataclass, field
from fractions import Fraction
from pathlib import Path

import cv2
import numpy as np

from ar_relight.core.atomic import write_bytes
from ar_relight.core.validate import check_array

EXIF_IFD, EXPOSURE_TIME, F_NUMBER, ISO_SPEED = 0x8769, 0x829A, 0x829D, 0x8827
FORMATS = ("jpg", "png", "png16", "tiff16")


@dataclass
class PhotoSet:
    """What :func:`write_bracket` wrote.

    Attributes
    ----------
    files : list of Path; times_s, f_numbers, isos : lists of float, per photo.
    relative : (E,) float64, exposure relative to the first photo's aperture and ISO (s).
    truth : (H, W, 3) float32, the radiance without shake or ghost.
    shakes : list of (dx, dy, rot_deg) per photo.
    ghost_masks : (E, H, W) bool or None, where each photo's ghost is.
    """

    files: list
    times_s: list
    f_numbers: list
    isos: list
    relative: np.ndarray
    truth: np.ndarray
    shakes: list = field(default_factory=list)
    ghost_masks: np.ndarray | None = None


def exif_bytes(time_s, f_number, iso):
    """An EXIF block (``Exif\\0\\0`` + TIFF) with the Exif IFD's exposure tags (Pillow)."""
    from PIL import Image

    exif = Image.Exif()
    ifd = exif.get_ifd(EXIF_IFD)
    ifd[EXPOSURE_TIME] = _rational(time_s)
    ifd[F_NUMBER] = _rational(f_number)
    ifd[ISO_SPEED] = round(iso)
    return exif.tobytes()


def _rational(v):
    from PIL.TiffImagePlugin import IFDRational

    f = Fraction(v).limit_denominator(1_000_000)
    return IFDRational(f.numerator, f.denominator)


def _png_with_exif(png, exif):
    """Insert an ``eXIf`` chunk (TIFF data, no ``Exif\\0\\0``) after the PNG's IHDR."""
    data = exif[6:] if exif.startswith(b"Exif\x00\x00") else exif
    chunk = struct.pack(">I", len(data)) + b"eXIf" + data + struct.pack(
        ">I", zlib.crc32(b"eXIf" + data) & 0xFFFFFFFF)
    ihdr_end = 8 + 8 + 13 + 4
    return png[:ihdr_end] + chunk + png[ihdr_end:]


def tiff16_bytes(rgb16, time_s, f_number, iso):
    """A baseline little-endian TIFF: (H, W, 3) uint16 RGB, one strip, uncompressed, with an
    Exif IFD holding ExposureTime, FNumber and ISO (Pillow writes no 16-bit RGB)."""
    rgb16 = check_array("rgb16", rgb16, (None, None, 3), dtype=np.uint16)
    h, w = rgb16.shape[:2]
    pixels = np.ascontiguousarray(rgb16).astype("<u2").tobytes()
    n0, ne = 11, 3
    ifd0 = 8 + len(pixels)                          # pixels right after the header
    extra = ifd0 + 2 + 12 * n0 + 4                  # bits-per-sample array
    exif = extra + 6
    exif_data = exif + 2 + 12 * ne + 4              # two rationals
    r = [Fraction(time_s).limit_denominator(1_000_000),
         Fraction(f_number).limit_denominator(10_000)]
    SHORT, LONG, RATIONAL = 3, 4, 5

    def entry(tag, kind, count, value):
        pack = "<HHI" + ("HH" if kind == SHORT and count == 1 else "I")
        vals = (value, 0) if kind == SHORT and count == 1 else (value,)
        return struct.pack(pack, tag, kind, count, *vals)

    out = [b"II*\x00", struct.pack("<I", ifd0), pixels, struct.pack("<H", n0)]
    out += [entry(256, LONG, 1, w), entry(257, LONG, 1, h), entry(258, SHORT, 3, extra),
            entry(259, SHORT, 1, 1), entry(262, SHORT, 1, 2), entry(273, LONG, 1, 8),
            entry(277, SHORT, 1, 3), entry(278, LONG, 1, h), entry(279, LONG, 1, len(pixels)),
            entry(284, SHORT, 1, 1), entry(EXIF_IFD, LONG, 1, exif), struct.pack("<I", 0)]
    out += [struct.pack("<HHH", 16, 16, 16), struct.pack("<H", ne)]
    out += [entry(EXPOSURE_TIME, RATIONAL, 1, exif_data),
            entry(F_NUMBER, RATIONAL, 1, exif_data + 8),
            entry(ISO_SPEED, SHORT, 1, round(iso)), struct.pack("<I", 0)]
    out += [struct.pack("<II", r[0].numerator, r[0].denominator),
            struct.pack("<II", r[1].numerator, r[1].denominator)]
    return b"".join(out)


def _encode(path, levels, fmt, time_s, f_number, iso):
    from PIL import Image

    exif = exif_bytes(time_s, f_number, iso)
    if fmt in ("jpg", "png"):
        buf = io.BytesIO()
        kw = {"quality": 92, "subsampling": 0} if fmt == "jpg" else {"compress_level": 4}
        Image.fromarray(levels).save(buf, "JPEG" if fmt == "jpg" else "PNG", exif=exif, **kw)
        data = buf.getvalue()
    elif fmt == "png16":
        ok, png = cv2.imencode(".png", cv2.cvtColor(levels, cv2.COLOR_RGB2BGR))
        if not ok:
            raise RuntimeError("cannot encode a 16-bit PNG")
        data = _png_with_exif(png.tobytes(), exif)
    else:
        data = tiff16_bytes(levels, time_s, f_number, iso)
    write_bytes(path, data)


def _linear16(sensor, radiance, exposure_s, rng):
    """The sensor's linear signal as a raw developer writes it: 16-bit, full well = 65535."""
    x = np.clip(np.nan_to_num(radiance * exposure_s, nan=2.0, posinf=2.0), 0.0, 2.0)
    e = rng.poisson(x * sensor.full_well_e).astype(np.float64)
    e += rng.normal(0.0, sensor.read_noise_e, e.shape)
    return np.clip(np.rint(e / sensor.full_well_e * 65535.0), 0, 65535).astype(np.uint16)


def _warp(img, dx, dy, rot_deg):
    h, w = img.shape[:2]
    m = cv2.getRotationMatrix2D(((w - 1) / 2, (h - 1) / 2), rot_deg, 1.0)
    m[:, 2] += (dx, dy)
    return cv2.warpAffine(img, m, (w, h), flags=cv2.INTER_LINEAR,
                          borderMode=cv2.BORDER_REFLECT101)


def write_bracket(radiance, folder, times_s, fmt="jpg", sensor=None, f_numbers=None,
                  isos=None, shake=None, ghost=None, ghost_factor=0.05, seed=0,
                  name="photo"):
    """Expose ``radiance`` at each time and write the photos with EXIF.

    Parameters
    ----------
    radiance : (H, W, 3) float32, relative units (sensor X = radiance * t at N0, ISO0).
    folder : where the files go (``NAME_00.jpg`` ...).
    times_s : exposure times (s), one per photo, any order.
    fmt : ``jpg``, ``png`` (8-bit, through the sensor's response), ``png16``, ``tiff16``
        (linear).
    sensor : ``world.sensor.Sensor`` (default: the stand-in probe camera's).
    f_numbers, isos : per photo (default f/8, ISO 100 for all).
    shake : per photo (dx, dy, rot_deg) in pixels and degrees, or None.
    ghost : (radius_px, positions) with positions a list of (x, y) per photo (None: no blob
        in that photo), or None.

    Returns
    -------
    PhotoSet
    """
    from ar_relight.world.config import PROBE_CAMERA

    radiance = check_array("radiance", radiance, (None, None, 3)).astype(np.float32)
    if fmt not in FORMATS:
        raise ValueError(f"fmt must be one of {FORMATS}, got {fmt!r}")
    sensor = sensor or PROBE_CAMERA.sensor
    n = len(times_s)
    f_numbers = list(f_numbers) if f_numbers is not None else [8.0] * n
    isos = list(isos) if isos is not None else [100.0] * n
    shakes = list(shake) if shake is not None else [(0.0, 0.0, 0.0)] * n
    h, w = radiance.shape[:2]
    masks = np.zeros((n, h, w), bool) if ghost is not None else None
    folder = Path(folder)
    suffix = {"jpg": ".jpg", "png": ".png", "png16": ".png", "tiff16": ".tif"}[fmt]
    files, rel = [], []
    yy, xx = np.mgrid[0:h, 0:w]
    for e, t in enumerate(times_s):
        gain = (f_numbers[0] / f_numbers[e]) ** 2 * isos[e] / isos[0]
        img = radiance
        if ghost is not None and ghost[1][e] is not None:
            cx, cy = ghost[1][e]
            masks[e] = (xx - cx) ** 2 + (yy - cy) ** 2 <= ghost[0] ** 2
            img = np.where(masks[e][..., None], radiance * np.float32(ghost_factor), radiance)
        dx, dy, rot = shakes[e]
        if dx or dy or rot:
            img = _warp(img, dx, dy, rot)
        rng = np.random.default_rng([seed, 41, e])
        if fmt in ("jpg", "png"):
            levels = sensor.expose(img * gain, t, rng)
        else:
            levels = _linear16(sensor, img * gain, t, rng)
        path = folder / f"{name}_{e:02d}{suffix}"
        _encode(path, levels, fmt, t, f_numbers[e], isos[e])
        files.append(path)
        rel.append(t * gain)
    return PhotoSet(files, list(times_s), f_numbers, isos, np.asarray(rel), radiance, shakes,
                    masks)
