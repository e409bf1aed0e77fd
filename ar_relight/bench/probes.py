"""``bench probes``: a probe photographed → environment map, per geometry and file format.

Each case renders a scene of known light through one probe geometry with the stand-in world's
physical renderers (``world.probe_photos``: a chrome ball photographed from 1.5 m, a 360
camera's equirect file, a dual fisheye, an upward fisheye), writes it as a bracket of photos
with EXIF (``world.photos``: 9 exposures 2 stops apart, 1/8192 s to 8 s, the stand-in probe
camera's sensor: its response, shot and read noise), then times what ``ar-relight capture
PHOTOS --geometry G`` does: read the exposures and decode (and align) the photos, merge them
(the response recovered from the photos for 8-bit; linear for 16-bit), and turn the merged
radiance into the map (``capture.geometry``). Format ``radiance`` skips the photos: the
geometry alone.

Error against the scene's own map (the truth): luminance of irradiance at 256 Fibonacci
normals (median and max of |E / E_true - 1|; the upward fisheye's truth has the table it
sees below the horizon, which its map models) and the brightest source's power (luminance
times solid angle within 10 degrees of the truth's brightest pixel); where the geometry
filled pixels no photo pixel saw (a ball's blind spot, the table under a fisheye), the
median per-pixel luminance error is over the pixels seen. ``mirror-ball pair``: two ball
photos 90 degrees apart, each filling the other's blind spot. Truth noise: none (the
truth is the rendered scene itself); the photos' own noise and quantisation are part of what
is measured.
"""

import logging
import tempfile
import time
from pathlib import Path

import numpy as np

from ar_relight.bench.timing import machine, summary, write_report
from ar_relight.capture.geometry import GEOMETRIES, DualFisheye, Equirect, FisheyeUp, MirrorBall
from ar_relight.capture.photos import load_photos, merge_photos, read_photo_exposures
from ar_relight.core.equirect import REC709_LUMINANCE, pixel_directions, pixel_solid_angles
from ar_relight.core.errors import InputError
from ar_relight.envmap import read_envmap
from ar_relight.envmap.monitor import fibonacci_normals, irradiance

log = logging.getLogger(__name__)

MAP_HEIGHT = 64
TIMES_S = tuple(2.0 ** (-13 + 2 * k) for k in range(9))
SOURCE_RADIUS_DEG = 10.0
FORMATS = ("radiance", "png", "jpg", "tiff16")
PAIR = f"{MirrorBall.name} pair"
#: The cases, in the registry's order: every geometry that maps one photo, and the ball pair
#: after the ball.
CASES = tuple(c for name, g in GEOMETRIES.items() if g.one_photo
              for c in ((name, PAIR) if isinstance(g, MirrorBall) else (name,)))


def _render(geometry, env, size):
    """The scene photographed through ``geometry``, ``size`` pixels wide: ProbePhotos."""
    from ar_relight.world import probe_photos as pp

    if geometry == PAIR:
        return [pp.render_mirror_ball(env, size, int(0.4 * size), yaw_deg=yaw)
                for yaw in (0.0, 90.0)]
    return [_render_one(geometry, env, size)]


def _render_one(geometry, env, size):
    from ar_relight.world import probe_photos as pp

    if geometry == Equirect.name:
        return pp.render_360_equirect(env, size // 2)
    if geometry == DualFisheye.name:
        return pp.render_dual_fisheye(env, size // 2)
    if geometry == FisheyeUp.name:
        return pp.render_fisheye_up(env, size)
    return pp.render_mirror_ball(env, size, int(0.4 * size))


def _lum(a):
    return np.asarray(a, np.float64) @ REC709_LUMINANCE


def errors(env, truth, normals, filled=None):
    """Irradiance errors at ``normals``, the brightest source's power ratio, and the median
    per-pixel luminance error over the pixels the photos saw (``filled``: those they did
    not — a ball's blind spot and the camera's reflection, the table under a fisheye)."""
    from ar_relight.envmap import downsample_area

    if truth.shape[0] > env.shape[0]:
        truth = downsample_area(truth, env.shape[0])
    e = np.abs(_lum(irradiance(env, normals)) / _lum(irradiance(truth, normals)) - 1)
    d = pixel_directions(env.shape[0])
    yt = _lum(truth)
    peak = d[np.unravel_index(np.argmax(yt), yt.shape)]
    cap = d @ peak > np.cos(np.radians(SOURCE_RADIUS_DEG))
    omega = pixel_solid_angles(env.shape[0])
    ratio = (_lum(env) * omega)[cap].sum() / (yt * omega)[cap].sum()
    seen = np.ones(yt.shape, bool) if filled is None else ~filled
    pixel = np.abs(_lum(env)[seen] / np.maximum(yt[seen], 1e-12) - 1)
    return {"irr_median": float(np.median(e)), "irr_max": float(e.max()),
            "source_power_error": float(ratio - 1), "pixel_median": float(np.median(pixel)),
            "seen_share": float(omega[seen].sum() / (4 * np.pi))}


def _scenes(shared_data, quick):
    from ar_relight.world.room import default_states, render_room

    scenes = {"room (stand-in)": render_room(default_states()[0], 128)}
    if shared_data is not None and not quick:
        p = Path(shared_data) / "envmaps" / "ict_grace_256x128.hdr"
        if p.is_file():
            scenes["ict_grace (real)"] = read_envmap(p)
    return scenes


def _merged(photo, fmt, folder, name):
    """A callable that decodes and merges ``photo`` written as ``fmt`` photos: (radiance,
    lower, decode s, merge s); ``radiance`` skips the photos."""
    from ar_relight.world.photos import write_bracket

    if fmt == "radiance":
        return lambda: (photo.radiance, None, 0.0, 0.0)
    files = write_bracket(photo.radiance, folder, TIMES_S, fmt=fmt, name=name).files

    def run():
        t0 = time.perf_counter()
        bracket = load_photos(files, read_photo_exposures(files))
        t1 = time.perf_counter()
        merged = merge_photos(bracket)
        return merged.radiance, merged.lower, t1 - t0, time.perf_counter() - t1

    return run


def _case(geometry, fmt, photos, repeats, folder):
    """Time the capture of rendered probe photos (one, or a ball pair) in one format: (row
    timings, GeometryResult)."""
    geom = GEOMETRIES[MirrorBall.name if geometry == PAIR else geometry]
    settings = geom.settings({})  # defaults: the circles found, as a user would leave them
    stages = []
    merges = [_merged(p, fmt, folder, f"photo{k}") for k, p in enumerate(photos)]
    for _ in range(repeats + 1):  # the first is the warm-up
        t0 = time.perf_counter()
        parts = [m() for m in merges]
        t1 = t0 + sum(p[2] for p in parts)
        t2 = t1 + sum(p[3] for p in parts)
        t2_wall = time.perf_counter()
        if geometry == PAIR:
            (ra, la, _, _), (rb, lb, _, _) = parts
            res = geom.to_envmap_pair(ra, la, rb, lb, MAP_HEIGHT, turn_deg=90.0, **settings)
        else:
            res = geom.to_envmap(parts[0][0], parts[0][1], MAP_HEIGHT, **settings)
        t3 = t2 + time.perf_counter() - t2_wall
        stages.append((t1 - t0, t2 - t1, t3 - t2, t3 - t0))
    s = np.asarray(stages[1:])
    return {"decode_ms": 1e3 * float(np.median(s[:, 0])),
            "merge_ms": 1e3 * float(np.median(s[:, 1])),
            "geometry_ms": 1e3 * float(np.median(s[:, 2])),
            "median_ms": 1e3 * summary(s[:, 3])["median_s"],
            "p95_ms": 1e3 * summary(s[:, 3])["p95_s"]}, res


def run(out_dir, repeats=3, quick=False, shared_data=None):
    normals = fibonacci_normals(256)
    geometries = CASES[:1] if quick else CASES
    formats = ("png",) if quick else FORMATS
    sizes = {Equirect.name: 512, DualFisheye.name: 512, MirrorBall.name: 384, PAIR: 384,
             FisheyeUp.name: 384}
    rows = []
    for scene, env in _scenes(shared_data, quick).items():
        for g in geometries:
            photos = _render(g, env, 256 if quick else sizes[g])
            for fmt in formats:
                h, w = photos[0].radiance.shape[:2]
                row = {"scene": scene, "geometry": g, "format": fmt, "photo": f"{w}x{h}"}
                try:
                    with tempfile.TemporaryDirectory() as tmp:
                        timing, res = _case(g, fmt, photos, 1 if quick else repeats, tmp)
                except InputError as e:  # a refusal is a result: the row says it
                    rows.append({**row, "refused": str(e)})
                    log.warning("%s %s %s refused: %s", scene, g, fmt, e)
                    continue
                err = errors(res.env, photos[0].truth, normals,
                             res.filled if res.filled.any() else None)
                rows.append({**row, **timing, **err})
                log.info("%s", rows[-1])
    columns = [("scene", "scene", "{}"), ("geometry", "geometry", "{}"),
               ("format", "format", "{}"), ("photo px", "photo", "{}"),
               ("decode+align ms", "decode_ms", "{:.0f}"), ("merge ms", "merge_ms", "{:.0f}"),
               ("geometry ms", "geometry_ms", "{:.0f}"),
               ("total median ms", "median_ms", "{:.0f}"), ("total p95 ms", "p95_ms", "{:.0f}"),
               ("irradiance median err", "irr_median", "{:.2%}"),
               ("irradiance max err", "irr_max", "{:.2%}"),
               ("pixel median err (seen)", "pixel_median", "{:.2%}"),
               ("sphere seen", "seen_share", "{:.0%}"),
               ("brightest source power err", "source_power_error", "{:+.1%}"),
               ("refused", "refused", "{}")]
    notes = [f"Map {2 * MAP_HEIGHT}x{MAP_HEIGHT}; 9 exposures {TIMES_S[0]:.2g} to "
             f"{TIMES_S[-1]:.2g} s, 2 stops apart; targets: irradiance 2 % median, 5 % max, "
             "brightest source 10 %; a mirror ball's pixels 5 % median away from its blind spot. "
             "Mirror ball: one photo, outline found, blind spot filled; pair: two photos 90 deg "
             "apart."]
    meta = {"machine": machine(), "repeats": repeats, "map_height": MAP_HEIGHT,
            "times_s": list(TIMES_S)}
    return write_report(Path(out_dir), "probes", rows, columns, meta, notes)
