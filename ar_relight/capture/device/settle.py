"""The settle judgement: whether a frame after a change of exposure shows the new exposure.

Settling (``bracketer.Bracketer.take``): a camera applies a new exposure a few frames after the
driver accepted it, so the frames after a change are judged, not counted, pixel by pixel
(every channel of up to 20k pixels): for each, the *stale* band (its level in the last
exposure's frame, +- two frames' noise, and flicker where that exposure is flicker-unsafe)
and the *predicted* interval at the new time (from the last frame and from the nearest
exposure taken, scaled by the time ratio through the inverse response with the curve's
uncertainty, a level within the noise of black or of clipping being only a bound). A
sample whose predicted interval lies outside its stale band *must* move; one whose interval
only reaches beyond it (a clipped pixel going shorter, a black one going longer) *may*.
With enough samples that must move, a frame is the new exposure's when most of them moved
into their interval, stale when most stayed, and otherwise the light changed; with only
samples that may move, it is the new exposure's when clipped or black ones left full scale
or black (a stale frame moves none), or enough mid-level ones moved as predicted. The mean
level is not the test: a small lamp or a mostly clipped view moves it by less than the
noise. When no sample can tell (the view black or clipped at both exposures)
:data:`MAX_SETTLE_FRAMES` frames are dropped, twice the longest UVC latency (1-4 frames),
and the take says it was counted (``judged`` False). A frame that moved otherwise after
:data:`MAX_SETTLE_FRAMES` means the light changed: the bracket starts again from it. An
exposure whose frames still show the one before is left out of the bracket (said in its
log), and two such takes in a row mean the auto exposure stayed on (one-line
:class:`DeviceError`).
"""

import numpy as np

from ar_relight.capture.device.schedule import is_flicker_safe
from ar_relight.capture.merge import CLIP_LEVEL

#: Frames dropped at most while waiting for a new exposure to show (UVC cameras: 1-4).
MAX_SETTLE_FRAMES = 8
# One frame's temporal noise stays within this many levels of its expectation: an 8-bit
# webcam's is 1-1.5 levels rms (the stand-in probe's at most 1.5), so a frame pair differs by
# at most twice this but in ~1 % of samples.
_NOISE_LEVELS = 3
# A single frame's flickering light at most this factor from its mean (20 % mains flicker
# reads 0.8..1.2 of the mean), allowed for at flicker-unsafe exposures.
_FLICKER_BOUND = 1.3
# What a level at one exposure says of the level at another: the ln-move of linear
# exposure through the settle curve is ln(ratio) times an exponent in this range. Unknown
# curve (a gamma 2.2 assumed): a camera's linear toe doubles the move in dark frames (to
# 2.05x measured on the stand-in probe at level 5), a soft shoulder halves it; known curve:
# flicker and the curve's fit.
_CURVE_EXPONENTS = (0.5, 2.5)
_CURVE_EXPONENTS_KNOWN = (0.8, 1.25)
# Samples (pixel-channels) a verdict needs: a 4-degree lamp in a 120-row fisheye covers
# ~20 pixels, 60 samples.
_MIN_SAMPLES = 16
# Samples whose move can only be one-sided (the stale level clipped or black, or a
# prediction too wide) from mid levels: noise crosses the band in ~1 % of them, so they
# tell a new exposure only when more than this share moved.
_MID_SHARE = 0.03
# Pixels judged at most (every k-th row and column above): the test runs on every frame.
_JUDGED_PIXELS = 20_000


def gamma_table():
    """(256, 3) float64: a gamma 2.2 inverse response, the settle curve when none is known."""
    z = np.arange(256, dtype=np.float64)[:, None] / 255.0
    return np.repeat(z ** 2.2, 3, axis=1)


class SettleJudge:
    """The settle test of one camera (see the module).

    Parameters
    ----------
    table : (256, 3) float64 inverse response (linear exposure per level) the frames are
        predicted through; known : whether it is the camera's (narrower curve exponents) or
        :func:`gamma_table`'s guess; mains_hz : the lamps' mains frequency.
    """

    def __init__(self, table, known, mains_hz):
        self.table, self.known, self.mains_hz = table, known, mains_hz

    def forward(self, x):
        """Linear exposure (..., 3) -> predicted 8-bit level, through the inverse table."""
        out = np.empty(x.shape, np.float64)
        for c in range(3):
            col = self.table[:, c]
            out[..., c] = np.interp(x[..., c], col, np.arange(256.0))
        return np.where(x >= self.table[255], 255.0, out)

    def sub(self, frame):
        h, w = frame.shape[:2]
        k = max(1, int(np.ceil(np.sqrt(h * w / _JUDGED_PIXELS))))
        return frame[::k, ::k].reshape(-1, 3)

    def interval(self, z, ratio, flicker):
        """Level interval (lo, hi) of a frame ``ratio`` times as long as the one that read
        ``z`` ((N, 3) uint8), each bound :data:`_NOISE_LEVELS` wide for both frames' noise:
        a level within the noise of black says only an upper bound, one within the noise of
        clipping only a lower bound; ``flicker`` widens for a single flicker-unsafe frame."""
        n, ch = _NOISE_LEVELS, np.arange(3)
        z = z.astype(np.int64)
        x_lo = np.where(z - n <= 0, 0.0, self.table[np.clip(z - n, 0, 255), ch])
        x_hi = np.where(z + n >= CLIP_LEVEL, np.inf, self.table[np.clip(z + n, 0, 255), ch])
        a0, a1 = _CURVE_EXPONENTS_KNOWN if self.known else _CURVE_EXPONENTS
        if ratio < 1:
            a0, a1 = a1, a0
        f = _FLICKER_BOUND if flicker else 1.0
        with np.errstate(invalid="ignore"):  # inf * ratio stays inf
            lo, hi = x_lo * ratio ** a0 / f, x_hi * ratio ** a1 * f
        return self.forward(lo) - n, self.forward(hi) + n

    def plan(self, last, t, source):
        """What the frames after a change to ``t`` must show (see the module): the samples
        that can tell the stale exposure (``last``: (frame, time), the last frame taken) from
        ``t``, their stale band and the direction the new exposure moves them. None: ``t`` is
        the stale frame's exposure (nothing to wait for)."""
        stale, t_stale = last
        if t == t_stale:
            return None
        z_s = self.sub(stale)
        unsafe = not is_flicker_safe(t, self.mains_hz)
        b_lo, b_hi = self.interval(z_s, 1.0, not is_flicker_safe(t_stale, self.mains_hz))
        p_lo, p_hi = self.interval(z_s, t / t_stale, unsafe)
        if source is not None and source[1] != t_stale:
            q_lo, q_hi = self.interval(self.sub(source[0]), t / source[1], unsafe)
            lo, hi = np.maximum(p_lo, q_lo), np.minimum(p_hi, q_hi)
            ok = lo <= hi  # the two predictions agree; else the source's (nearer) alone
            p_lo, p_hi = np.where(ok, lo, q_lo), np.where(ok, hi, q_hi)
        must = (p_lo > b_hi) | (p_hi < b_lo)
        # A sample tells when the new exposure may put it a frame's noise beyond the band.
        tell = (p_hi > b_hi + _NOISE_LEVELS) | (p_lo < b_lo - _NOISE_LEVELS)
        z = z_s[tell]
        ext = (z >= CLIP_LEVEL) | (z <= 2 * _NOISE_LEVELS)
        return {"index": np.flatnonzero(tell), "b": (b_lo[tell], b_hi[tell]),
                "p": (p_lo[tell], p_hi[tell]), "must": must[tell], "ext": ext,
                "pred": 0.5 * np.clip(p_lo[tell] + p_hi[tell], 0, 510),
                "stale": float(z.mean()) if z.size else float(z_s.mean())}

    def verdict(self, frame, plan):
        """"new" (``frame`` shows the plan's exposure), "stale" (it shows the one before),
        "other" (neither: the light changed) or "unknown" (no sample can tell), and the mean
        levels (observed, predicted, stale) of the samples that could."""
        if not plan["index"].size:
            return "unknown", (float(frame.mean()), plan["stale"], plan["stale"])
        f = self.sub(frame).reshape(-1)[plan["index"]]
        inside = (f >= plan["b"][0]) & (f <= plan["b"][1])
        moved = ~inside & (f >= plan["p"][0]) & (f <= plan["p"][1])  # as predicted
        wrong = ~inside & ~moved
        levels = (float(f.mean()), float(plan["pred"].mean()), plan["stale"])
        must = plan["must"]
        n_must = int(must.sum())
        if n_must >= _MIN_SAMPLES:  # samples the new exposure must move decide
            if moved[must].sum() * 2 > n_must:
                return "new", levels
            if inside[must].sum() * 2 > n_must:
                return "stale", levels
            return "other", levels
        # Only one-sided evidence: a clipped sample leaving full scale, a black one leaving
        # black, or many mid-level ones moving the way the new exposure may move them.
        # A stale frame moves none of the first two, and few of the last.
        mid = ~plan["ext"] & ~must
        n_moved, n_wrong = int(moved.sum()), int(wrong.sum())
        if n_wrong > max(_MIN_SAMPLES, _MID_SHARE * f.size) and n_wrong > n_moved:
            return "other", levels
        if n_wrong * 4 <= n_moved and (int((moved & ~mid).sum()) >= _MIN_SAMPLES or int(
                (moved & mid).sum()) >= max(_MIN_SAMPLES, _MID_SHARE * int(mid.sum()))):
            return "new", levels
        return "unknown", levels
