"""The probe camera's watch between brackets: whether a frame shows another light than the
picture taken right after the last bracket (a
:class:`~ar_relight.pipeline.probe_device.DeviceProbe` brackets again at once when it does).

Convention
----------
Frames are (H, W, 3) uint8 RGB at one exposure; a response table is (256, 3) float64, the
linear level of each 8-bit level per channel.
"""

import numpy as np

# Between brackets one frame is read this often and compared with the bracket's frame at
# that exposure (see :func:`picture_change`).
WATCH_S = 0.1
# A pixel changed when its linear level moved by more than this factor (a flicker-safe
# exposure; a shorter one sees the lamps' flicker, up to 1.2 / 0.8 = 1.5 at 20 % depth) ...
CHANGE_RATIO = 1.5
CHANGE_RATIO_FLICKER = 2.0
# ... and the picture changed when this share of its pixels did (a lamp 4 degrees across in
# a 180 degree fisheye of 240 rows is ~0.2 % of the image circle), at least CHANGE_MIN_PX.
CHANGE_SHARE = 0.0005
CHANGE_MIN_PX = 8
# Frames read at most, after the watch's exposure took effect, until two in a row agree (its
# reference).
WATCH_AGREE_FRAMES = 6


def picture_change(ref, frame, ratio, mask, table):
    """Why ``frame`` shows another light than ``ref``, or None: pixels inside ``mask`` ((H, W)
    bool, or None: all), at most ~100k of them, whose linear level (``table``) moved by more
    than ``ratio`` where either is well above black (level 32) and not both clipped, more
    than :data:`CHANGE_SHARE` of them (at least :data:`CHANGE_MIN_PX`)."""
    step = max(1, int(np.sqrt(ref.shape[0] * ref.shape[1] / 1e5)))
    a, b = ref[::step, ::step], frame[::step, ::step]
    if mask is not None:
        a, b = a[mask[::step, ::step]], b[mask[::step, ::step]]
    a, b = a.reshape(-1, 3), b.reshape(-1, 3)
    ch = np.arange(3)
    la, lb = table[a, ch], table[b, ch]
    moved = np.abs(np.log(np.maximum(la, 1e-6) / np.maximum(lb, 1e-6))) > np.log(ratio)
    moved &= (np.maximum(a, b) >= 32) & ~((a >= 251) & (b >= 251))
    n = int(moved.any(axis=1).sum())
    if n <= max(CHANGE_MIN_PX, CHANGE_SHARE * len(a)):
        return None
    return f"{n} of {len(a)} pixels changed by more than {ratio:g}x"
