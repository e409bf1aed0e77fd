"""A live camera's inverse response from static brackets of its own (``capture.response``).

The camera brackets a static view through a :class:`~bracketer.Bracketer`, each exposure the
mean of a few frames, placed so that the longest exposure clips a known share of the view
(the solver's scale needs clipped samples of known radiance).
"""

import numpy as np

from ar_relight.capture.bracket import make_bracket
from ar_relight.capture.device.bracketer import Bracketer
from ar_relight.capture.device.driver import DeviceError
from ar_relight.capture.device.schedule import MAINS, flicker_safe
from ar_relight.capture.device.settle import MAX_SETTLE_FRAMES
from ar_relight.capture.merge import merge_bracket
from ar_relight.capture.response import AR_RESPONSE_BLUR, recover_response
from ar_relight.core.validate import check_int

# Percent of the pixels clipped in a calibration's longest exposure: the solver's scale is
# the boundary between clipped and unclipped samples of known radiance. Measured on six
# views of the stand-in room: 10 % leaves too few flat clipped samples in some, 50 % wastes
# exposures on clipped frames; 20 % gave the smallest errors. Below 0.5 % there is no scale.
_CAL_CLIPPED = 20.0
_CAL_MIN_CLIPPED = 0.5


def _calibration_centre(br, exposures, step_stops):
    """Centre of a calibration bracket: its longest exposure clips the brightest
    :data:`_CAL_CLIPPED` percent of the pixels (the solver's scale needs clipped samples of
    known radiance), its shortest ``(exposures - 1) * step_stops`` stops below. Radiance
    is estimated from an adaptive bracket through the Bracketer's curve (a gamma when
    unknown: only the first guess depends on it), then the clipped share is measured."""
    b = br.bracket().bracket
    rad = merge_bracket(b.frames, b.times, br.table.astype(np.float32),
                        check_motion=False).radiance.max(axis=2)
    if br.mask is not None:
        rad = rad[br.mask]
    t_long = br.clamp(1.0 / max(float(np.percentile(rad, 100 - _CAL_CLIPPED)), 1e-12))
    for _ in range(8):  # the estimate's curve is a guess: measured, a stop at a time
        frame, info = br.take(t_long)
        judged = br.judged(frame).reshape(-1, 3)
        share = (judged.max(axis=1) >= 255).mean() * 100
        if share >= _CAL_CLIPPED or t_long >= br.t_max:
            break
        t_long = br.clamp(2 * info["t_s"])
    if share < _CAL_MIN_CLIPPED:
        raise DeviceError(br.where, f"only {share:.2g} % of the view reaches full scale at the "
                                    f"longest exposure {t_long * 1e3:.3g} ms: point the camera "
                                    "at a static scene with a lamp or a window in view")
    return t_long / 2.0 ** ((exposures - 1) / 2 * step_stops)


def calibrate_response(cap, where, mains_hz=MAINS.default, views=1, exposures=11,
                       step_stops=1.0, centre_s=None, frames_per_exposure=4, between=None,
                       method="debevec", blur=None, samples=6000, bracketer=None):
    """The camera's inverse response from static brackets (``capture.response``).

    Each view is ``exposures`` exposures ``step_stops`` apart around ``centre_s`` (default:
    placed so the longest clips the brightest 20 % of the pixels), each the mean
    of ``frames_per_exposure`` frames (static scene: the mean halves the noise at 4, so more
    5x5 patches pass the solver's flatness test). ``between(i)`` is called before view i > 0
    (turn the camera to another part of the room). The camera must not move during a view.
    A static view of a noisy webcam is what ``capture.response`` meets in the AR camera's
    bracket: its frames are box-filtered ``blur`` x ``blur`` (default ``AR_RESPONSE_BLUR``,
    5) before sampling, so flat patches pass the solver's flatness test in dark exposures.
    ``samples`` per channel go to the solve (its factorisation time grows steeply with
    samples x exposures: 6000 x 11 took 6 s per channel here; a 320 x 240 view of the
    stand-in room came within 1.8 % of the true curve with 6000, 2.4 % with 3000, 5.6 % with
    2000).

    Returns
    -------
    capture.response.InverseResponse (``info`` records the camera and the times).
    """
    views = check_int(views, "views", lo=1)
    exposures = check_int(exposures, "exposures", lo=3)
    frames_per_exposure = check_int(frames_per_exposure, "frames_per_exposure", lo=1)
    br = bracketer or Bracketer(cap, where, mains_hz)
    if centre_s is None:
        centre_s = _calibration_centre(br, exposures, step_stops)
    offsets = (np.arange(exposures) - (exposures - 1) / 2) * step_stops
    q = br.quirks
    # What the driver will make of each time (range, flicker, units); repeats taken once.
    wanted = sorted({round(q.to_seconds(q.to_driver(br.clamp(flicker_safe(
        centre_s * 2.0 ** o, br.mains_hz)))), 9) for o in offsets})
    if len(wanted) < 3:
        raise DeviceError(where, f"the device's exposure range gives only {len(wanted)} "
                                 f"different exposures around {centre_s * 1e3:.3g} ms")
    exposures = len(wanted)
    # Every change of at least 2 steps (the settle test's margin against flicker at 1 stop):
    # even indices up, then odd ones.
    order = list(range(0, exposures, 2)) + list(range(1, exposures, 2))
    brackets = []
    for v in range(views):
        if v and between is not None:
            between(v)
        frames, times = [], []
        for i in order:
            near = int(np.argmin(np.abs(np.log(np.asarray(times) / wanted[i])))) if times \
                else None
            frame, info = br.take(wanted[i], None if near is None else
                                  (frames[near], times[near]))
            if not info["settled"]:
                obs, pred, _ = info["levels"]
                raise DeviceError(where, f"the frames did not follow exposure "
                                         f"{info['t_s'] * 1e3:.3g} ms within "
                                         f"{MAX_SETTLE_FRAMES} frames (mean level {obs:.0f}, "
                                         f"expected {pred:.0f}): auto exposure on, or the "
                                         "scene changed")
            acc = frame.astype(np.float32) * info["averaged"]
            n = info["averaged"]
            while n < frames_per_exposure:
                acc += br.read()
                n += 1
            frames.append(np.clip(np.rint(acc / n), 0, 255).astype(np.uint8))
            times.append(info["t_s"])
        brackets.append(make_bracket(frames, times, [f"{where} view {v} {t * 1e3:.4g} ms"
                                                     for t in times]))
    response = recover_response(brackets, method, samples=samples,
                                blur=AR_RESPONSE_BLUR if blur is None else blur)
    response.info.update({"camera": str(where), "backend": br.quirks.backend,
                          "times_s": [round(float(t), 7) for t in brackets[0].times]})
    return response
