"""The AR camera's path around the table: a hand-held orbit with shake, a stretch where it
swings away from the board, and an occluder (a hand-sized box) crossing the board."""

import numpy as np

from ar_relight.world.geometry import look_at


def _smooth_noise(rng, n, k=4, scale=1.0):
    t = np.arange(n) / max(n - 1, 1)
    out = np.zeros(n)
    for j in range(1, k + 1):
        out += rng.normal(0, 1) * np.sin(2 * np.pi * (j * 1.3 * t + rng.random())) / j
    return scale * out


def ar_trajectory(config, rng):
    """T_cam_world (n_frames, 4, 4) float64 for the AR camera."""
    n = config.n_frames
    bw, bh = config.board.size_m
    centre = np.array([bw / 2, -bh / 2, 0.0])
    s = np.arange(n) / max(n - 1, 1)
    azim = np.radians(-125 + 95 * s) + _smooth_noise(rng, n, scale=0.03)
    elev = np.radians(48 + 10 * np.sin(2 * np.pi * s)) + _smooth_noise(rng, n, scale=0.02)
    radius = 0.5 + 0.04 * np.sin(3 * np.pi * s) + _smooth_noise(rng, n, scale=0.008)
    roll = _smooth_noise(rng, n, scale=0.04)
    target = centre + np.stack([_smooth_noise(rng, n, scale=0.008),
                                _smooth_noise(rng, n, scale=0.008), np.zeros(n)], -1)
    a0, a1 = config.away_frames
    if a1 > a0:  # swing the view away so the board leaves the frame partly, then comes back
        k = np.arange(n)
        ramp = np.clip(np.minimum(k - a0, a1 - k) / max((a1 - a0) / 3, 1), 0, 1)
        target = target + ramp[:, None] * np.array([0.27, 0.15, 0.0])
    poses = np.empty((n, 4, 4))
    for i in range(n):
        eye = centre + radius[i] * np.array([np.cos(elev[i]) * np.cos(azim[i]),
                                             np.cos(elev[i]) * np.sin(azim[i]),
                                             np.sin(elev[i])])
        poses[i] = look_at(eye, target[i], roll[i])
    return poses


def occluder_boxes(config):
    """Per frame: None, or (centre (3,), half-size (3,)) of the occluding box, metres."""
    bw, bh = config.board.size_m
    o0, o1 = config.occluder_frames
    boxes = []
    for i in range(config.n_frames):
        if o0 <= i < o1:
            f = (i - o0) / max(o1 - o0 - 1, 1)
            centre = np.array([-0.05 + f * (bw + 0.1), -bh * 0.45, 0.07])
            boxes.append((centre, np.array([0.04, 0.09, 0.02])))
        else:
            boxes.append(None)
    return boxes
