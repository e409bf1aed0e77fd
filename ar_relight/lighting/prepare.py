"""A map checked, scaled, split and resampled once per change of light (``prepare``).

Every step of a rebuild — the grid's lighting (each of its fidelities), the shadow ratio —
starts from the same work on the input map: check its shape, dtype and range, scale an extreme
one for float32 headroom (:mod:`ar_relight.lighting.power`), take its brightest pixels off as
point sources (:mod:`ar_relight.lighting.sources`) and resample the rest to the integration's
resolution. :func:`prepare_map` does it once and the steps share the result.

Convention
----------
``prepare_map(env, env_height, sources)`` → :class:`PreparedMap`: ``env`` is the checked map
times ``scale`` (before any split: an exact-per-vertex method integrates it whole), ``small``
the rest (sources removed) resampled to ``env_height`` rows by exact solid-angle weights and
flattened, ``source_dirs``/``source_power`` the split-off sources (world frame; radiance x sr,
times ``scale``). Everything is the lighting of ``env / scale``; shading divides by ``scale``.
The split is exact (map = rest + sources, pixel by pixel), so ``small`` and the sources
together hold all of the map's power.
"""

import time
from dataclasses import dataclass
from functools import cache

import numpy as np

from ar_relight.core.equirect import check_envmap
from ar_relight.lighting.grid import ENV_HEIGHT, resample_env
from ar_relight.lighting.power import scaled_map
from ar_relight.lighting.sources import MIN_SHARE, SOURCES, split_checked


@dataclass(frozen=True)
class PreparedMap:
    """One change of light, checked and resampled (see the module's convention)."""

    env: np.ndarray  # (H, 2H, 3) float32 the checked map times `scale` (before any split)
    small: np.ndarray  # (h * 2h, 3) float32 resampled to env_height h, sources removed
    env_height: int
    scale: float  # power of two the map was multiplied by (lighting.power)
    source_dirs: np.ndarray  # (S, 3) float32 world frame
    source_power: np.ndarray  # (S, 3) float32, radiance x sr (times scale)


def prepare_map(env, env_height=ENV_HEIGHT.default, sources=0, timings=None):
    """The :class:`PreparedMap` of ``env`` (H, 2H, 3) float, any finite values.

    ``sources``: how many of the brightest pixels become point sources (0: none; the paper's
    relighter uses its own ``sources`` setting). ``timings``: a dict that receives the time
    of each step in ms (``check``, ``sources``, ``resample``), or None.
    """
    env_height = ENV_HEIGHT.check(env_height)
    sources = SOURCES.check(sources)
    t0 = time.perf_counter()
    env, scale = scaled_map(check_envmap(env))  # before the split: its sums too
    return prepare_scaled(env, scale, env_height, sources, timings, t0)


@cache
def _blas():
    # Found once (0.7 ms in a process with OpenCV and SciPy loaded; a limit then costs
    # ~0.1 ms): NumPy's BLAS, loaded before this module, is among them, and NumPy's products
    # are the only ones a preparation runs.
    from threadpoolctl import ThreadpoolController

    return ThreadpoolController()


def blas_on_caller():
    """A context in which NumPy's BLAS runs on the calling thread only (see
    :func:`prepare_scaled`); the caller's setting is restored after."""
    return _blas().limit(limits=1, user_api="blas")


def prepare_scaled(env, scale, env_height, sources, timings=None, t0=None):
    """:func:`prepare_map` of a map already checked and scaled by ``scale`` (a relighter that
    re-prepares a :class:`PreparedMap` at its own settings): nothing is checked again.

    The split's and the resampling's products run with BLAS on the calling thread: OpenBLAS's
    helpers spin for a while after each call and took the cores from the lighting kernels that
    follow (measured, torus knot, 2 cores, no limit set by the caller: a full relight 58 -> 25 ms
    median, its coarse version 24 -> 7 ms).
    """
    t = {} if timings is None else timings
    t0 = time.perf_counter() if t0 is None else t0
    t1 = time.perf_counter()
    t["check"] = (t1 - t0) * 1e3
    with blas_on_caller():
        rest, dirs, power = split_checked(env, sources, MIN_SHARE)
        t2 = time.perf_counter()
        t["sources"] = (t2 - t1) * 1e3
        small = resample_env(rest, env_height, checked=True)
    t["resample"] = (time.perf_counter() - t2) * 1e3
    return PreparedMap(env, small, env_height, float(scale), np.asarray(dirs, np.float32),
                       np.asarray(power, np.float32))


def as_prepared(x, env_height, sources, keep_sources=True, timings=None):
    """``x`` (a raw map or a :class:`PreparedMap`) as a PreparedMap at ``env_height``.

    A raw map is prepared with ``sources``. A PreparedMap at this height is used as it is,
    its own split included, unless it holds sources and ``keep_sources`` is False (a caller
    that cannot shade point sources); otherwise it is prepared again from its ``env`` (already
    checked and scaled: nothing is checked twice). ``timings`` as in :func:`prepare_map`.
    """
    if isinstance(x, PreparedMap):
        if x.env_height == env_height and (keep_sources or not len(x.source_dirs)):
            return x
        return prepare_scaled(x.env, x.scale, env_height, sources, timings)
    return prepare_map(x, env_height, sources, timings)
