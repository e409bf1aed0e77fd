"""One-Euro pose filter: jitter at rest, lag under motion, valid rotations, timestamps."""

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from ar_relight.core.errors import InputError, ShapeError
from ar_relight.tracking.filter import MAX_GAP_S, OneEuroPose

FPS = 30.0
FRAME_S = 1.0 / FPS
BASE_R = Rotation.from_rotvec([2.5, 0.3, -0.2]).as_matrix()  # a camera looking down at a table
BASE_T = np.array([0.05, -0.02, 0.5])  # the board's corner 0.5 m in front


def pose(R, t):
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return T


def rot_err(Ra, Rb):
    """Rotation vector (3,) of Raᵀ Rb, radians."""
    return Rotation.from_matrix(Ra.T @ Rb).as_rotvec()


def smoothing(dt, cutoff_hz):
    """Smoothing factor of a first-order low-pass at ``cutoff_hz`` sampled every ``dt`` s
    (exponential smoothing with time constant 1 / (2 pi cutoff))."""
    return 1.0 / (1.0 + 1.0 / (2.0 * math.pi * cutoff_hz * dt))


def test_static_jitter_is_reduced():
    """White jitter of 0.5 mm and 0.05 degree per axis (about what corner noise gives a board
    at 0.5 m), 10 s at 30 fps. At rest the filter is a first-order low-pass at the cutoff its
    speed estimate gives (min_cutoff + beta x the noise's speed), which leaves
    sqrt(alpha / (2 - alpha)) of white jitter: checked against the cutoffs it reports, and
    never better than the fixed filter at min_cutoff (3.2x at 1 Hz), since noise can only
    raise the cutoff. The mean must stay put (no bias): within 0.1 mm, 5x the standard error
    of a mean over ~30 correlated samples."""
    rng = np.random.default_rng(5)
    f = OneEuroPose()
    raw, out, alphas = [], [], []
    for k in range(300):
        T = pose(BASE_R @ Rotation.from_rotvec(rng.normal(0, math.radians(0.05), 3)).as_matrix(),
                 BASE_T + rng.normal(0, 0.5e-3, 3))
        F = f.filter(k * FRAME_S, T)
        if k >= 30:  # after the start-up transient (~1/min_cutoff)
            raw.append(np.r_[T[:3, 3] - BASE_T, rot_err(BASE_R, T[:3, :3])])
            out.append(np.r_[F[:3, 3] - BASE_T, rot_err(BASE_R, F[:3, :3])])
            alphas.append(smoothing(FRAME_S, f.last_cutoff_hz))
    raw, out, alphas = np.array(raw), np.array(out), np.array(alphas)

    def rms(a):
        return float(np.sqrt(np.mean(np.sum(a ** 2, axis=1))))

    def reduction(alpha):  # white noise through a first-order low-pass: variance alpha/(2-alpha)
        return 1.0 / math.sqrt(float(np.mean(alpha / (2.0 - alpha))))

    expected = reduction(alphas)
    at_rest = reduction(np.array([smoothing(FRAME_S, f.min_cutoff)]))
    gain_t = rms(raw[:, :3]) / rms(out[:, :3])
    gain_r = rms(raw[:, 3:]) / rms(out[:, 3:])
    msg = (f"jitter reduction: translation {gain_t:.2f}x ({rms(raw[:, :3]) * 1e3:.3f} → "
           f"{rms(out[:, :3]) * 1e3:.3f} mm), rotation {gain_r:.2f}x, expected {expected:.2f}x "
           f"from the cutoffs, {at_rest:.2f}x at min_cutoff")
    print(msg)
    assert expected <= at_rest, msg
    # An RMS over 270 frames whose output is correlated over ~2/alpha ~ 7 frames: ~110
    # independent samples over 3 axes, so ~7 % standard error; 3 of them is 20 %.
    assert 0.8 * expected <= min(gain_t, gain_r) and max(gain_t, gain_r) <= 1.2 * at_rest, msg
    assert np.all(np.abs(out[:, :3].mean(axis=0)) < 1e-4), msg


def _run(make_pose, n=60):
    """(true, filtered) pose pairs for frames 0..n-1 of ``make_pose(k)``, from rest."""
    f = OneEuroPose()
    return [(make_pose(k), f.filter(k * FRAME_S, make_pose(k))) for k in range(n)]


def test_translation_ramp_lags_less_than_a_frame():
    """Hand motion at 0.3 m/s along x. Once the speed estimate has settled (after 0.5 s) the
    lag is 1 / (2 pi (min_cutoff + beta v)) = 3.5 ms; starting from rest it is largest in the
    first frames, while the speed estimate catches up: still under one frame (33 ms)."""
    v = 0.3

    def make(k):
        return pose(BASE_R, BASE_T + [v * k * FRAME_S, 0, 0])

    lags = np.array([(T[0, 3] - F[0, 3]) / v for T, F in _run(make)])
    msg = (f"ramp at {v} m/s: lag {lags[15:].max() * 1e3:.1f} ms after 0.5 s, "
           f"{lags.max() * 1e3:.1f} ms at worst")
    assert lags[15:].max() < 0.25 * FRAME_S, msg
    assert lags.max() < FRAME_S, msg
    assert np.all(lags >= -1e-12), msg  # a first-order filter never runs ahead of a ramp


def test_rotation_ramp_lags_less_than_a_frame():
    """Turning at 0.6 rad/s with the board 0.5 m away: 0.3 m/s at the board, the same lag."""
    w = 0.6

    def make(k):
        return pose(Rotation.from_rotvec([0, 0, w * k * FRAME_S]).as_matrix() @ BASE_R, BASE_T)

    lags = np.array([np.linalg.norm(rot_err(F[:3, :3], T[:3, :3])) / w
                     for T, F in _run(make)])
    msg = f"rotation at {w} rad/s: lag {lags[15:].max() * 1e3:.1f} ms, worst {lags.max() * 1e3:.1f}"
    assert lags[15:].max() < 0.25 * FRAME_S and lags.max() < FRAME_S, msg


def test_step_settles_without_overshoot():
    """A 1 cm jump in one frame: the speed it implies (0.3 m/s) opens the filter, so 90 % of
    the step is taken within 5 frames (measured: 4); never beyond the target."""
    f = OneEuroPose()
    for k in range(10):
        f.filter(k * FRAME_S, pose(BASE_R, BASE_T))
    target = BASE_T + [0.01, 0, 0]
    left = [target[0] - f.filter((10 + k) * FRAME_S, pose(BASE_R, target))[0, 3]
            for k in range(10)]
    assert left[4] < 1e-3, f"left after 5 frames: {np.round(np.array(left) * 1e3, 2)} mm"
    assert np.all(np.diff(left) < 0) and min(left) > 0


def test_rotation_output_is_a_rotation_through_half_turns():
    """Rotations near 180 degrees (where a rotation vector flips to the opposite side and a
    quaternion's sign convention changes), with heavy noise: the output is an exact rotation
    and follows the motion across 180 degrees without swinging the long way round."""
    rng = np.random.default_rng(9)
    f = OneEuroPose()
    worst = 0.0
    for k in range(90):
        angle = math.radians(170 + 20 * k / 89)  # 170 → 190 degrees about z in 3 s
        R = Rotation.from_rotvec([0, 0, angle]).as_matrix()
        # Build the input from a quaternion of random sign: q and -q are one rotation
        q = Rotation.from_matrix(R).as_quat() * rng.choice([-1, 1])
        R_in = (Rotation.from_quat(q) * Rotation.from_rotvec(rng.normal(0, 0.01, 3))).as_matrix()
        F = f.filter(k * FRAME_S, pose(R_in, BASE_T))[:3, :3]
        assert np.abs(F.T @ F - np.eye(3)).max() < 1e-12 and np.linalg.det(F) == pytest.approx(1)
        if k >= 10:
            worst = max(worst, math.degrees(np.linalg.norm(rot_err(R, F))))
    # noise 0.01 rad = 0.6 degree per axis, filtered; any wrong-way blend would be ~180 degrees
    assert worst < 2.0, f"worst error {worst:.2f} degrees"


def test_timestamps_must_increase():
    f = OneEuroPose()
    f.filter(1.0, pose(BASE_R, BASE_T))
    with pytest.raises(InputError, match=r"timestamp_s: 1\.0 is not after the previous "
                                         r"timestamp 1\.0"):
        f.filter(1.0, pose(BASE_R, BASE_T))
    with pytest.raises(InputError, match=r"0\.5 is not after"):
        f.filter(0.5, pose(BASE_R, BASE_T))
    with pytest.raises(InputError, match="nan"):
        f.filter(math.nan, pose(BASE_R, BASE_T))


def test_long_gap_restarts_the_filter():
    f = OneEuroPose()
    f.filter(0.0, pose(BASE_R, BASE_T))
    moved = pose(BASE_R, BASE_T + [0.05, 0, 0])
    # a gap just within MAX_GAP_S still blends (lags); a longer one restarts: output = input
    assert not np.allclose(f.filter(MAX_GAP_S * 0.99, moved), moved)
    far = pose(BASE_R, BASE_T + [0.2, 0, 0])
    np.testing.assert_array_equal(f.filter(MAX_GAP_S * 0.99 + MAX_GAP_S * 1.01, far), far)
    f.reset()
    np.testing.assert_array_equal(f.filter(0.0, moved), moved)  # reset forgets the clock too


def test_parameters_and_poses_are_checked():
    for kwargs in ({"min_cutoff": 0}, {"min_cutoff": math.inf}, {"beta": -1},
                   {"beta": math.nan}, {"d_cutoff": 0}, {"min_cutoff": "1"}):
        name = next(iter(kwargs))
        with pytest.raises(InputError, match=f"{name}: .*got {kwargs[name]!r}"):
            OneEuroPose(**kwargs)
    assert OneEuroPose(beta=0).beta == 0.0  # beta = 0: a plain low-pass, allowed
    f = OneEuroPose()
    with pytest.raises(ShapeError):
        f.filter(0.0, np.eye(3))
    skewed = pose(BASE_R, BASE_T)
    skewed[:3, :3] *= 1.01
    with pytest.raises(InputError, match="rigid"):
        f.filter(0.0, skewed)
    mirrored = pose(BASE_R @ np.diag([1.0, 1.0, -1.0]), BASE_T)
    with pytest.raises(InputError, match="rigid"):
        f.filter(0.0, mirrored)
