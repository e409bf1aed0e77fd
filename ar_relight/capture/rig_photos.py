"""Loose photos of the scanning rig → one bracket per view, for ``capture.probe.ProbeCapture``.

A list file with four columns (``NAME VALUE YAW_DEG PITCH_DEG``, ``capture.photos.read_list``)
says which view each photo belongs to; photos of one (yaw, pitch) are that view's bracket.
The rig's merge is the recording's (8-bit frames through the probe's response, the panorama
operator of its calibration), so a folder of photos and a recording of the same frames give
the same map.
"""

from ar_relight.capture.bracket import make_bracket
from ar_relight.capture.photos import read_photo
from ar_relight.core.errors import InputError


def rig_brackets(exposures):
    """The views' brackets from ``exposures`` (``capture.photos.read_photo_exposures``).

    Returns
    -------
    list of ``capture.bracket.Bracket`` (RGB uint8 frames, relative exposure times, the view's
    rig angles), in the order their views first appear.

    Raises
    ------
    InputError
        Naming the first photo without rig angles (a list with ``YAW_DEG PITCH_DEG`` columns
        gives them), the first 16-bit photo (the rig merges 8-bit frames through the probe's
        response), or a view with a single exposure.
    """
    views = {}
    for e in exposures:
        if e.yaw_deg is None or e.pitch_deg is None:
            raise InputError(e.path, "no rig angles for this photo: list it as NAME VALUE "
                                     "YAW_DEG PITCH_DEG (--list)")
        views.setdefault((e.yaw_deg, e.pitch_deg), []).append(e)
    brackets = []
    for (yaw, pitch), es in views.items():
        frames = [read_photo(e.path) for e in es]
        for e, img in zip(es, frames, strict=True):
            if img.dtype.itemsize != 1:
                raise InputError(e.path, f"the rig merges 8-bit frames through the probe's "
                                         f"response, got {8 * img.dtype.itemsize}-bit levels")
        if len({e.relative for e in es}) < 2:
            raise InputError(es[0].path, f"view yaw {yaw:g} pitch {pitch:g} deg has "
                                         f"{len(es)} photo(s) at one exposure; a bracket needs "
                                         f"at least two")
        brackets.append(make_bracket(frames, [e.relative for e in es], [e.path for e in es],
                                     yaw, pitch))
    return brackets
