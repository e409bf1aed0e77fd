"""Image files: 8-bit frames (PNG/JPEG), HDR maps (OpenEXR, Radiance .hdr).

Convention
----------
In memory, colour images are RGB (not OpenCV's BGR), row 0 at the top. HDR images are
(H, W, 3) float32, scene-linear. EXR files are written float32 unless ``half=True`` is asked
for and every value fits float16 (|x| <= 65504): a real sun does not. Radiance ``.hdr`` files
are RGBE: an 8-bit mantissa per channel and one shared exponent per pixel, so a channel keeps
about 1 % of the pixel's brightest channel (see :func:`write_hdr`).
"""

from pathlib import Path

import cv2
import numpy as np

from ar_relight.core.atomic import atomic_path, write_bytes
from ar_relight.core.errors import InputError
from ar_relight.core.validate import check_array

FLOAT16_MAX = 65504.0
# RGBE's exponent byte holds 2^-128 .. 2^127: OpenCV wraps the exponent of a pixel of 2^127 or
# more to 0, which reads back black.
RGBE_MAX = 2.0 ** 127


def read_image8(path):
    """Read an 8-bit image as (H, W, 3) uint8 RGB, or (H, W) for a grey file.

    Raises
    ------
    InputError
        Naming the file when it is missing, truncated or not an image.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "image file not found")
    data = np.fromfile(path, dtype=np.uint8)
    img = cv2.imdecode(data, cv2.IMREAD_UNCHANGED) if data.size else None
    if img is None:
        raise InputError(path, f"cannot decode image ({data.size} bytes; truncated or not an "
                               "image)")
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


def read_exr(path):
    """Read an OpenEXR file's RGB channels as (H, W, 3) float32."""
    import OpenEXR

    path = Path(path)
    if not path.is_file():
        raise InputError(path, "EXR file not found")
    try:
        with OpenEXR.File(str(path)) as f:
            channels = f.channels()
            if "RGB" in channels:
                rgb = channels["RGB"].pixels
            elif "RGBA" in channels:
                rgb = channels["RGBA"].pixels[..., :3]
            else:
                raise InputError(path, f"no RGB channels (has {sorted(channels)})")
    except RuntimeError as e:
        raise InputError(path, f"cannot read EXR ({e}); truncated or not an EXR file") from None
    return np.ascontiguousarray(rgb, dtype=np.float32)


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


def read_hdr(path):
    """Read a Radiance .hdr (RGBE) file as (H, W, 3) float32 RGB."""
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "HDR file not found")
    img = cv2.imread(str(path), cv2.IMREAD_ANYDEPTH | cv2.IMREAD_COLOR)
    if img is None or img.dtype != np.float32:
        raise InputError(path, "cannot read Radiance HDR; truncated or not an .hdr file")
    return np.ascontiguousarray(img[..., ::-1])


def read_hdr_image(path):
    """Read an HDR image by suffix: ``.exr`` or ``.hdr``/``.pic``."""
    suffix = Path(path).suffix.lower()
    if suffix == ".exr":
        return read_exr(path)
    if suffix in (".hdr", ".pic"):
        return read_hdr(path)
    raise InputError(path, f"unknown HDR image type {suffix!r} (expected .exr or .hdr)")
