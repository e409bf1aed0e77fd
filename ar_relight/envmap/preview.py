"""8-bit sRGB previews of environment maps, for people to look at (never fed back in).

Previews are the one place this stage leaves scene-linear values: a sink, per the
architecture's rule that encoding happens only at a sink.
"""

from pathlib import Path

import numpy as np

from ar_relight.core.equirect import REC709_LUMINANCE, check_envmap
from ar_relight.core.errors import InputError
from ar_relight.core.imageio import write_image8
from ar_relight.core.validate import check_array, check_number

# Key value: the median luminance is shown as photographic middle grey.
MIDDLE_GREY = 0.18


def default_exposure(env):
    """Exposure (a scale on radiance) that maps the median pixel luminance to 0.18.

    Parameters
    ----------
    env : (H, 2H, 3) float array, scene-linear RGB, world frame.

    Returns
    -------
    float
        0.18 / median luminance. Where more than half the pixels are black the median of the
        non-black pixels is used; an all-black map gives 1.0 (the image is black anyway).
    """
    y = np.clip(np.asarray(env, dtype=np.float64), 0.0, None) @ REC709_LUMINANCE
    median = float(np.median(y))
    if median <= 0.0:
        lit = y[y > 0]
        median = float(np.median(lit)) if lit.size else 0.0
    return MIDDLE_GREY / median if median > 0.0 else 1.0


def tonemap(env, exposure=None):
    """Tone-map an environment map to 8-bit sRGB.

    The exposed luminance Y = exposure * Y(L) is compressed by Reinhard's curve
    Y / (1 + Y), applied as one scale per pixel on all three channels so the hue is kept
    (channels that then exceed 1 are clipped). The scale 1 / (1 + Y) stays finite for any
    finite radiance, so a sun 10^6 x the median is white, not NaN.

    Parameters
    ----------
    env : (H, 2H, 3) float array, scene-linear RGB, world frame; finite. Negative values are
        shown as 0.
    exposure : float, optional
        Positive scale on radiance; default :func:`default_exposure` (median luminance ->
        0.18).

    Returns
    -------
    (H, 2H, 3) uint8, sRGB-encoded (IEC 61966-2-1 curve), row 0 at the zenith.

    Raises
    ------
    InputError
        Naming ``exposure`` when it is not a positive finite number.
    """
    import colour  # heavy import (~1 s): only where a preview is made

    env = check_envmap(check_array("env", env, (None, None, 3), finite=True))
    rgb = np.clip(env.astype(np.float64), 0.0, None)
    if exposure is None:
        exposure = default_exposure(rgb)
    else:
        exposure = check_number(exposure, "exposure", 0, lo_open=True)
    rgb *= float(exposure)
    rgb /= (1.0 + rgb @ REC709_LUMINANCE)[..., None]
    encoded = colour.cctf_encoding(np.clip(rgb, 0.0, 1.0), function="sRGB")
    return np.round(np.clip(encoded, 0.0, 1.0) * 255.0).astype(np.uint8)


def write_preview(path, env, exposure=None):
    """Write :func:`tonemap`'s preview of ``env`` as a PNG file atomically.

    Parameters
    ----------
    path : str or Path
        Must end in ``.png`` (lossless: a preview is for judging the capture).
    env : (H, 2H, 3) float array, scene-linear RGB, world frame; finite.
    exposure : float, optional
        As for :func:`tonemap`.
    """
    path = Path(path)
    if path.suffix.lower() != ".png":
        raise InputError(path, f"previews are written as PNG: the name must end in .png, got "
                               f"{path.suffix!r}")
    write_image8(path, tonemap(env, exposure))
