"""The adaptive bracket of a live camera: which exposures to take, and when to start again.

Starting at the exposure the camera is at, a bracket extends shorter in steps of
``schedule.STEP`` until the brightest pixels are unclipped or the shortest exposure is reached,
and longer until the darkest reach ``schedule.DARK_TARGET`` or the longest exposure or the
time budget is reached. A frame that shows neither the new exposure nor the last (the light
changed) starts the bracket again from it; two exposures in a row that never show mean the
auto exposure stayed on. The exposures themselves are taken by ``bracketer.Bracketer.take``.
"""

from dataclasses import dataclass, field

import numpy as np

from ar_relight.capture.bracket import make_bracket
from ar_relight.capture.device.driver import DeviceError
from ar_relight.capture.device.schedule import (
    DARK_PERCENTILE,
    DARK_TARGET,
    STEP,
    flicker_safe,
    is_flicker_safe,
)
from ar_relight.capture.device.settle import MAX_SETTLE_FRAMES
from ar_relight.capture.merge import CLIP_LEVEL, consistent_frames
from ar_relight.core.errors import InputError

_MAX_PASSES = 3  # bracket passes when the light changes under it


@dataclass
class DeviceBracket:
    """One adaptive bracket of the live camera.

    Attributes
    ----------
    bracket : ``capture.bracket.Bracket`` (frames RGB uint8, times ascending, seconds as
        read back).
    clipped : the brightest pixels were still clipped at the shortest exposure the camera
        has (the merge flags them as a lower bound).
    dark : the darkest pixels were still below :data:`DARK_TARGET` at the longest exposure
        allowed (range or budget).
    settle_frames : frames dropped before each exposure showed, in ``bracket.times`` order.
    averaged : frames averaged per exposure (flicker), same order.
    unsettled : exposures whose frames never matched the prediction, same order: always
        False, such exposures are left out (``left_out_s``, said in ``log``).
    elapsed_s : wall time of the bracket.
    budget_hit : the budget stopped an extension (``clipped`` or ``dark`` then says which;
        with ``clipped`` and not ``budget_hit``, the camera's shortest exposure was reached).
    log : one sentence per decision.
    left_out_s : exposures (seconds, read back) whose frames never showed them, left out.
    """

    bracket: object
    clipped: bool
    dark: bool
    settle_frames: list
    averaged: list
    unsettled: list
    elapsed_s: float
    budget_hit: bool = False
    log: list = field(default_factory=list)
    left_out_s: list = field(default_factory=list)


class AdaptiveBracket:
    """One adaptive bracket of a ``bracketer.Bracketer`` ``br`` (:meth:`run`, which
    ``Bracketer.bracket`` calls): the rules that extend it, on the exposures ``br`` takes."""

    def __init__(self, br):
        self.br = br

    def _clipped(self, frame):
        return bool((self.br.judged(frame) >= CLIP_LEVEL).any())

    def _dark_level(self, frame):
        y = self.br.judged(frame).reshape(-1, 3).astype(np.float32) @ np.float32(
            [0.2126, 0.7152, 0.0722])
        return float(np.percentile(y, DARK_PERCENTILE))

    def _cost(self, t):
        """Expected seconds of a take at ``t``: the stale frames run at the current
        exposure's frame period, the new ones at ``t``'s."""
        br = self.br
        k = 1 if is_flicker_safe(t, br.mains_hz) else br.average_k
        period = 1.0 / br.fps
        return (br.expected_settle * max(period, br.exposure_s) + (k + 0.5) * max(period, t))

    def _longer(self, t, level):
        """Next exposure up from ``t`` whose darkest pixels read ``level``: what brings them
        to :data:`DARK_TARGET` by the inverse curve (x 1.25 margin), at least 2x (a step the
        settle test sees) and at most :data:`STEP`."""
        br = self.br
        x = br.table[:, 1]
        need = np.interp(DARK_TARGET, np.arange(256), x) / max(
            np.interp(max(level, 1.0), np.arange(256), x), 1e-12)
        return t * float(np.clip(1.25 * need, 2.0, STEP))

    def _inconsistent(self, taken, notes):
        """With the response known, the merge's own check of times against brightness
        (``capture.merge.consistent_frames``): a light changed exactly while an exposure
        settled makes a frame look like another exposure's, which the settle test cannot
        tell; this catches it. True (and noted) when the bracket must be taken again."""
        br = self.br
        if not br.known or len(taken) < 2:
            return False
        times = sorted(taken)
        try:
            consistent_frames(np.stack([taken[t][0] for t in times]), np.asarray(times),
                              br.table, [f"{t * 1e3:.4g} ms" for t in times])
        except InputError as e:
            notes.append(f"frames inconsistent with their times ({e}); taken again")
            return True
        return False

    def _extend(self, taken, grab, t0, notes, restarted):
        """Extend ``taken`` (time -> (frame, info)) shorter, then longer (see
        :meth:`run`); stops early when ``restarted()`` says the light changed.
        Returns (clipped, dark, budget_hit)."""
        br = self.br
        clipped = dark = budget_hit = False
        while True:  # shorter
            lo = min(taken)
            if not self._clipped(taken[lo][0]):
                break
            if lo <= br.t_min * (1 + 1e-6):
                clipped = True
                notes.append(f"brightest pixels clipped at the shortest exposure "
                             f"{lo * 1e3:.3g} ms: a lower bound")
                break
            t = br.clamp(flicker_safe(lo / STEP, br.mains_hz))
            if br.clock() - t0 + self._cost(t) > br.budget_s:
                clipped = budget_hit = True
                notes.append(f"budget {br.budget_s:g} s reached going shorter; brightest "
                             "pixels still clipped: a lower bound")
                break
            got = grab(t, (taken[lo][0], lo))
            if restarted():
                return clipped, dark, budget_hit
            if got == lo:  # the driver's units cannot go shorter
                clipped = True
                break
        while True:  # longer
            hi = max(taken)
            level = self._dark_level(taken[hi][0])
            if level >= DARK_TARGET:
                break
            if hi >= br.t_max * (1 - 1e-6):
                dark = True
                notes.append(f"darkest pixels at level {level:.0f} at the longest exposure "
                             f"{hi * 1e3:.3g} ms")
                break
            t = br.clamp(flicker_safe(self._longer(hi, level), br.mains_hz))
            if br.clock() - t0 + self._cost(t) > br.budget_s:
                dark = budget_hit = True
                notes.append(f"budget {br.budget_s:g} s reached going longer; darkest "
                             f"pixels at level {level:.0f}")
                break
            got = grab(t, (taken[hi][0], hi))
            if restarted():
                return clipped, dark, budget_hit
            if got == hi:
                dark = True
                break
        return clipped, dark, budget_hit

    def run(self):
        """The bracket: :meth:`Bracketer.bracket <bracketer.Bracketer.bracket>`."""
        br = self.br
        t0 = br.clock()
        notes, taken, left_out = [], {}, []
        misses = 0

        def grab(t, source):
            nonlocal misses
            frame, info = br.take(t, source)
            t_back = info["t_s"]
            if not info["settled"]:
                obs, pred, stale = info["levels"]
                if info["verdict"] == "other":
                    # The frames changed, but not as the exposure says: the light changed.
                    # The frames before are another scene's: start again from this one.
                    notes.append(f"{t_back * 1e3:.3g} ms: the scene changed during the "
                                 f"bracket (mean level {obs:.0f}, expected {pred:.0f}); "
                                 "restarted from this exposure")
                    taken.clear()
                    restarted[0] = True
                    # 8 frames after the request exceed any UVC latency (1-4 frames): the
                    # frame has the new exposure, only the light it shows is new.
                    info = dict(info, settled=True)
                else:
                    misses += 1
                    left_out.append(t_back)
                    notes.append(f"{t_back * 1e3:.3g} ms: frames did not follow the "
                                 f"exposure within {MAX_SETTLE_FRAMES} frames (mean level "
                                 f"{obs:.0f}, expected {pred:.0f}, previous {stale:.0f}); "
                                 "left out of the bracket, restarted from this exposure")
                    if misses >= 2:
                        raise DeviceError(br.where, "auto exposure stays on: the driver "
                                                    "accepted manual exposure but two "
                                                    "exposures in a row did not change "
                                                    f"the frames (last: {t_back * 1e3:.3g}"
                                                    f" ms, mean level {obs:.0f}, expected "
                                                    f"{pred:.0f}); turn auto exposure off "
                                                    "in the camera's own controls")
                    # 8 frames on, a camera with auto exposure off shows t: the light
                    # changed as much as the exposure did (a lamp off while it settled).
                    # Start again from t; a camera stuck in auto exposure misses again.
                    br.rebase(frame, t_back)
                    taken.clear()
                    restarted[0] = True
                    return t_back
            else:
                if info["verdict"] == "new":
                    misses = 0
                if not info["judged"]:
                    notes.append(f"{t_back * 1e3:.3g} ms: no pixel tells it from the exposure "
                                 f"before (black or clipped at both): taken "
                                 f"{MAX_SETTLE_FRAMES} frames after the change")
            taken[t_back] = (frame, info)
            return t_back

        def start():  # the frame the camera is at (again, once, if it is not what it says)
            while not taken:
                grab(br.exposure_s, None)

        restarted = [False]  # set by grab when the light changed under the bracket
        start()
        clipped = dark = budget_hit = False
        for _ in range(_MAX_PASSES):
            restarted[0] = False
            start()
            clipped, dark, budget_hit = self._extend(taken, grab, t0, notes,
                                                     lambda: restarted[0])
            if not restarted[0] and not self._inconsistent(taken, notes):
                break
            if not restarted[0]:  # start again from the frame the camera is at now
                taken.clear()
                start()
        start()
        times = sorted(taken)
        frames = [taken[t][0] for t in times]
        infos = [taken[t][1] for t in times]
        b = make_bracket(frames, times, [f"{br.where} {t * 1e3:.4g} ms" for t in times],
                         br.yaw_deg, br.pitch_deg)
        elapsed = br.clock() - t0
        notes.insert(0, f"{len(times)} exposures {times[0] * 1e3:.3g}..{times[-1] * 1e3:.3g} "
                        f"ms in {elapsed:.2f} s, settled after {[i['settle'] for i in infos]} "
                        "frames")
        return DeviceBracket(b, clipped, dark, [i["settle"] for i in infos],
                             [i["averaged"] for i in infos],
                             [not i["settled"] for i in infos], elapsed, budget_hit, notes,
                             left_out)
