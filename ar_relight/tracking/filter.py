"""One-Euro filtering of camera poses (Casiez, Roussel, Vogel, CHI 2012).

A first-order low-pass whose cutoff rises with the estimated speed: at rest a low cutoff
removes the pose jitter of corner noise, under motion a high one keeps the lag small. Here the
signal is a rigid pose ``T_cam_world``:

- translation: its 3 components, low-passed as a vector;
- rotation: on the rotation group, not componentwise: each step moves the filtered rotation
  towards the measured one by the fraction ``alpha`` of the geodesic between them,
  ``R ← R · exp(alpha · log(Rᵀ R_meas))``, i.e. a first-order filter of the rotation vector
  relative to the previous filtered rotation. It needs no quaternion hemisphere bookkeeping
  (there is no sign to flip) and always returns an exact rotation.

Translation and rotation share one cutoff, set by the faster of the two motions expressed as a
speed at the board: the translation speed (m/s) and the angular speed (rad/s) times the
distance to the world origin (m). A shared cutoff lags both parts by the same time, so the
filtered pose is close to a real earlier pose of the camera, not a rotation from one instant
combined with a position from another (which would let the overlay slide on the board).
"""

import math

import numpy as np
from scipy.spatial.transform import Rotation

from ar_relight.core.errors import InputError
from ar_relight.core.validate import check_array, check_number

# Defaults, for a hand-held camera at 30 fps about 0.5 m from the board.
# At rest the cutoff is MIN_CUTOFF_HZ: a first-order filter at 1 Hz sampled at 30 fps
# (alpha = 0.17) leaves sqrt(alpha / (2 - alpha)) = 31 % of white jitter, 3.2x less; noise
# alone raises the speed estimate a little, so the measured reduction is somewhat less
# (BENCHMARKS.md, with the test's expectation from the reported cutoffs).
# At speed v the cutoff is MIN_CUTOFF_HZ + BETA_S_PER_M * v and the steady lag of a ramp is
# 1 / (2 pi cutoff): under one frame (33 ms) at 0.3 m/s needs beta > 12.7 s/m. The speed
# estimate itself lags (D_CUTOFF_HZ), so a ramp from rest lags more at first. Lag shows as
# the overlay trailing the board by (image speed x lag), and it is what the composite's
# error on the object's rim measures against the truth frames (bench composite): beta
# 80 / 150 / 200 / 300 s/m leave the knot's object RMS 6.6 / 6.0 / 5.9 / 5.2 % and the cup's
# 5.9 / 4.8 / 4.5 / 4.2 % (PSNR 33.5 / 35.3 / 35.7 / 36.2 dB; unfiltered 4.1 %, 36.4 dB),
# while the jitter left at rest grows: reduced 2.8 / 2.5 / 2.35 / 2.1x. 150 s/m: the rim's
# error at most 0.7 % above the unfiltered pose's on both recordings, jitter still 2.5x less;
# 46 Hz and 3.5 ms of lag at 0.3 m/s once the speed is known.
MIN_CUTOFF_HZ = 1.0
BETA_S_PER_M = 150.0
D_CUTOFF_HZ = 1.0  # the speed estimate's own low-pass: Casiez et al.'s recommended 1 Hz

# A gap longer than this restarts the filter from the new pose. A quarter second is a few
# dropped frames more than normal at 30 fps; over a longer gap the finite-difference speed says
# little about the motion now, and blending in a pose that old would add a visible lag.
MAX_GAP_S = 0.25

_RIGID_TOL = 1e-6  # |RᵀR − I| allowed in an input pose; float64 poses from PnP are ~1e-15


def _alpha(dt, cutoff_hz):
    """Smoothing factor of a first-order low-pass at ``cutoff_hz`` sampled every ``dt`` s."""
    tau = 1.0 / (2.0 * math.pi * cutoff_hz)
    return 1.0 / (1.0 + tau / dt)


def _check_param(name, value, minimum, strict):
    return check_number(value, name, minimum, lo_open=strict)


def check_rigid(name, T):
    """``T`` as a (4, 4) float64 rigid transform; ShapeError / InputError when it is not one."""
    T = np.asarray(check_array(name, T, (4, 4), finite=True), dtype=np.float64)
    R = T[:3, :3]
    if (np.abs(R.T @ R - np.eye(3)).max() > _RIGID_TOL or np.linalg.det(R) <= 0
            or np.any(T[3] != (0.0, 0.0, 0.0, 1.0))):
        raise InputError(name, "is not a rigid transform (rotation part not orthonormal with "
                               "determinant +1, or last row not 0 0 0 1)")
    return T


class OneEuroPose:
    """One-Euro filter of a stream of rigid poses.

    Parameters
    ----------
    min_cutoff : float
        Cutoff frequency at rest, Hz (> 0). Lower: less jitter, more lag at slow motion.
    beta : float
        Cutoff increase per unit speed, s/m (≥ 0): cutoff = min_cutoff + beta · speed, speed in
        m/s at the board (see the module docstring). Higher: less lag under motion.
    d_cutoff : float
        Cutoff of the speed estimate's low-pass, Hz (> 0).

    Notes
    -----
    Timestamps must increase; a step longer than :data:`MAX_GAP_S` restarts the filter.
    """

    def __init__(self, min_cutoff=MIN_CUTOFF_HZ, beta=BETA_S_PER_M, d_cutoff=D_CUTOFF_HZ):
        self.min_cutoff = _check_param("min_cutoff", min_cutoff, 0.0, strict=True)
        self.beta = _check_param("beta", beta, 0.0, strict=False)
        self.d_cutoff = _check_param("d_cutoff", d_cutoff, 0.0, strict=True)
        self.reset()

    def reset(self):
        """Forget the past: the next pose passes through unchanged."""
        self._t_s = None
        self._t_hat = None   # filtered translation (3,), m
        self._R_hat = None   # filtered rotation (3, 3)
        self._t_raw = None   # previous measured translation, for the speed estimate
        self._R_raw = None
        self._v_hat = np.zeros(3)  # filtered translation velocity, m/s
        self._w_hat = np.zeros(3)  # filtered angular velocity (world side), rad/s
        self.last_cutoff_hz = None  # the cutoff used for the last output, for diagnostics

    def _restart(self, timestamp_s, t, R):
        self.reset()
        self._t_s = timestamp_s
        self._t_hat, self._R_hat = t.copy(), R.copy()
        self._t_raw, self._R_raw = t.copy(), R.copy()

    def _output(self):
        T = np.eye(4)
        T[:3, :3] = self._R_hat
        T[:3, 3] = self._t_hat
        return T

    def filter(self, timestamp_s, T_cam_world):
        """Filter one pose.

        Parameters
        ----------
        timestamp_s : float
            Capture time, seconds; must be greater than the previous call's.
        T_cam_world : (4, 4) array_like
            The measured rigid pose (world points into the camera frame, metres).

        Returns
        -------
        (4, 4) float64
            The filtered pose (a new array).

        Raises
        ------
        InputError
            When the timestamp does not increase (naming both values) or is not finite, or
            the pose is not rigid.
        """
        ts = timestamp_s
        if not isinstance(ts, (int, float, np.floating, np.integer)) or not math.isfinite(ts):
            raise InputError("timestamp_s", f"expected a finite number of seconds, got {ts!r}")
        ts = float(ts)
        T = check_rigid("T_cam_world", T_cam_world)
        t, R = T[:3, 3].copy(), T[:3, :3].copy()
        if self._t_s is None:
            self._restart(ts, t, R)
            return self._output()
        dt = ts - self._t_s
        if dt <= 0:
            raise InputError("timestamp_s", f"{ts!r} is not after the previous timestamp "
                                            f"{self._t_s!r}")
        if dt > MAX_GAP_S:
            self._restart(ts, t, R)
            return self._output()

        # Speed from consecutive measurements (as in Casiez et al.'s reference code), low-passed
        # as vectors so that noise in opposite directions cancels before the norm is taken.
        v = (t - self._t_raw) / dt
        w = Rotation.from_matrix(self._R_raw.T @ R).as_rotvec() / dt
        a_d = _alpha(dt, self.d_cutoff)
        self._v_hat = a_d * v + (1.0 - a_d) * self._v_hat
        self._w_hat = a_d * w + (1.0 - a_d) * self._w_hat
        lever_m = float(np.linalg.norm(self._t_hat))
        speed = max(float(np.linalg.norm(self._v_hat)),
                    float(np.linalg.norm(self._w_hat)) * lever_m)
        cutoff = self.min_cutoff + self.beta * speed
        a = _alpha(dt, cutoff)

        self._t_hat = a * t + (1.0 - a) * self._t_hat
        step = Rotation.from_matrix(self._R_hat.T @ R).as_rotvec()
        # from_matrix re-orthonormalises, so rounding cannot accumulate over a long stream
        self._R_hat = (Rotation.from_matrix(self._R_hat)
                       * Rotation.from_rotvec(a * step)).as_matrix()
        self._t_raw, self._R_raw, self._t_s = t, R, ts
        self.last_cutoff_hz = cutoff
        return self._output()
