"""A camera sensor: exposure, shot and read noise, a non-linear response, 8-bit quantisation.

Convention
----------
Radiance is in the world's relative units. The sensor's linear signal is
``X_c = gain * white_balance_c * radiance_c * exposure_s`` with X = 1 at full well
(saturation): ``gain`` is the camera's sensitivity (aperture, pixel size, analogue gain) and
``white_balance`` its per-channel gains, so two cameras at one exposure time differ by
``gain * white_balance`` as real ones do. The ideal inverse, ``f^-1(Z) / t``, returns
radiance times ``gain * white_balance``: that camera's own units
(:meth:`Sensor.signal_per_radiance`).
"""

from dataclasses import dataclass

import numpy as np

from ar_relight.core.errors import ParameterError


@dataclass(frozen=True)
class ResponseCurve:
    """A camera response: a gamma with a linear toe, then a soft shoulder, per channel.

    ``p(x) = ((x + b)^(1/g) - b^(1/g)) / ((1 + b)^(1/g) - b^(1/g))`` (finite slope at black,
    as a real camera's black level gives), then ``f = (1 + a) p / (p + a)``. Monotonic,
    f(0) = 0, f(1) = 1.

    Attributes
    ----------
    gamma : (3,) per-channel g > 0.
    knee : (3,) per-channel a > 0 (smaller: stronger shoulder).
    toe : b > 0, the toe's extent in linear exposure.
    """

    gamma: tuple
    knee: tuple
    toe: float = 0.01

    def _parts(self):
        g, a, b = np.asarray(self.gamma), np.asarray(self.knee), self.toe
        b0 = b ** (1.0 / g)
        return g, a, b, b0, (1.0 + b) ** (1.0 / g) - b0

    def __call__(self, x):
        """Linear exposure (..., 3) in [0, 1] → normalised output in [0, 1]."""
        g, a, b, b0, norm = self._parts()
        p = ((np.clip(x, 0.0, 1.0) + b) ** (1.0 / g) - b0) / norm
        return (1 + a) * p / (p + a)

    def inverse(self, y):
        """Normalised output (..., 3) in [0, 1] → linear exposure in [0, 1]."""
        g, a, b, b0, norm = self._parts()
        y = np.clip(y, 0.0, 1.0)
        p = a * y / (1 + a - y)
        return np.clip((p * norm + b0) ** g - b, 0.0, 1.0)

    def inverse_table(self):
        """(256, 3) float64: linear exposure of each 8-bit level, f^-1(z / 255)."""
        z = np.arange(256, dtype=np.float64)[:, None] / 255.0
        return self.inverse(np.repeat(z, 3, axis=1))

    def to_dict(self):
        return {"model": "p = ((x+b)^(1/g) - b^(1/g)) / ((1+b)^(1/g) - b^(1/g)); "
                         "f = (1+a) p / (p+a)",
                "gamma": list(self.gamma), "knee": list(self.knee), "toe": self.toe}


@dataclass(frozen=True)
class Sensor:
    """Noise and quantisation of one camera.

    Attributes
    ----------
    response : ResponseCurve
    full_well_e : electrons at saturation (shot noise is Poisson in electrons).
    read_noise_e : standard deviation of the read noise, electrons.
    gain : > 0, the sensitivity: linear signal per unit radiance per second.
    white_balance : (3,) > 0, per-channel gains on top of ``gain``.
    """

    response: ResponseCurve
    full_well_e: float = 9000.0
    read_noise_e: float = 3.0
    gain: float = 1.0
    white_balance: tuple = (1.0, 1.0, 1.0)

    def __post_init__(self):
        g, wb = np.asarray(self.gain, float), np.asarray(self.white_balance, float)
        if g.shape != () or not np.isfinite(g) or g <= 0:
            raise ParameterError("gain", f"must be a positive number, got {self.gain!r}")
        if wb.shape != (3,) or not np.all(np.isfinite(wb)) or np.any(wb <= 0):
            raise ParameterError("white_balance", f"must be 3 positive numbers, got "
                                                  f"{self.white_balance!r}")

    def signal_per_radiance(self, exposure_s):
        """(3,) float64: the linear signal X one unit of radiance gives at ``exposure_s``."""
        return self.gain * np.asarray(self.white_balance, np.float64) * float(exposure_s)

    def expose(self, radiance, exposure_s, rng):
        """Radiance (H, W, 3) float, relative units → 8-bit frame (H, W, 3) uint8.

        Non-finite radiance is treated as saturated; the result is always a valid frame.
        """
        x = np.nan_to_num(np.asarray(radiance, np.float64) * self.signal_per_radiance(
            exposure_s), nan=2.0, posinf=2.0)
        electrons = rng.poisson(np.clip(x, 0.0, 2.0) * self.full_well_e).astype(np.float64)
        electrons += rng.normal(0.0, self.read_noise_e, size=electrons.shape)
        y = self.response(np.clip(electrons / self.full_well_e, 0.0, 1.0))
        return np.clip(np.rint(y * 255.0), 0, 255).astype(np.uint8)

    def to_dict(self):
        return {"response": self.response.to_dict(), "full_well_e": self.full_well_e,
                "read_noise_e": self.read_noise_e, "bits": 8, "gain": self.gain,
                "white_balance": list(self.white_balance),
                "linear_signal": "X = gain * white_balance * radiance * exposure_s, X = 1 at "
                                 "full well"}
