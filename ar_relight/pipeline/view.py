"""``ar-relight view``: a mesh relit by a map and drawn inside it, turned in a browser.

The paper's own demonstration: the object, shaded as the composite shades it (the same
relighter, renderer and specular term), inside its map drawn as a skybox
(:class:`ar_relight.render.skybox.Skybox`), seen by an orbiting pinhole camera the page turns
(the ``orbit`` control: a drag, the wheel, the keys), and lit again whenever the map changes
(:mod:`ar_relight.pipeline.view_maps`).

Threads: the main thread owns the GL context and does all the work — a new map's lighting,
then a frame whenever the view, the light or the exposure changed — and waits in between;
the viewer's controls run on its executor threads and only change the orbit, the exposure or
the chosen light under a lock and wake the main thread. There is no table: the object is
shaded with no shadow plane and no bounce (its lower hemisphere is the probe's view of the
room, the table included), both logged as skipped.
"""

import logging
import math
import threading
import time
from dataclasses import dataclass, field
from types import SimpleNamespace

import numpy as np

from ar_relight.core.board import DEFAULT_BOARD
from ar_relight.core.camera import camera_centre, orbit_pose
from ar_relight.core.errors import ParameterError
from ar_relight.core.gloss import SPECULAR
from ar_relight.core.mesh_frame import MeshImport
from ar_relight.core.normal_map import NORMAL_MAP
from ar_relight.envmap.parallax import ROOM_RADIUS
from ar_relight.pipeline.virtual_object import VirtualObject
from ar_relight.prt.texture import TEXTURE
from ar_relight.relight.methods import DEFAULT_METHOD
from ar_relight.render.renderer import SAMPLES
from ar_relight.render.skybox import Skybox, exposure_scale
from ar_relight.sinks.controls import Control, check_orbit
from ar_relight.sinks.web import JPEG_QUALITY

log = logging.getLogger(__name__)

FOV_DEG = 40.0  # the view's vertical field
PITCH_LIMIT_DEG = 85.0  # the orbit stops short of the poles, where "up" turns over
DISTANCE_LIMITS = (1.05, 50.0)  # × the object's bounding radius: never inside it
# The start: looking at the object from 60° clockwise of +X and 20° above, its bounding
# sphere filling 1/1.6 of the view's height.
START = {"yaw_deg": -60.0, "pitch_deg": 20.0, "margin": 1.6}
EXPOSURES_EV = (-3, -2, -1, 0, 1, 2, 3)
POLL_S = 0.25  # how often a map file is checked when nothing else wakes the loop


@dataclass
class ViewOptions:
    """``view``'s settings, each its owner's declaration (checked by it): the relighting
    method and its settings, the renderer's MSAA, the import, the texture, specular and
    normal-map modes, the frame's size (w, h) and the stream's JPEG quality."""

    method: str = DEFAULT_METHOD
    method_settings: dict = field(default_factory=dict)
    samples: int = SAMPLES.default
    mesh_import: MeshImport = field(default_factory=MeshImport)
    texture: str = TEXTURE.default
    specular: str = SPECULAR.default
    normal_map: str = NORMAL_MAP.default
    size: tuple = (640, 480)
    jpeg_quality: int = JPEG_QUALITY.default
    room_radius: float = ROOM_RADIUS.default

    def __post_init__(self):
        self.samples = SAMPLES.check(self.samples)
        self.texture = TEXTURE.check(self.texture)
        self.specular = SPECULAR.check(self.specular)
        self.normal_map = NORMAL_MAP.check(self.normal_map)
        self.jpeg_quality = JPEG_QUALITY.check(self.jpeg_quality)


def view_intrinsics(width, height, fov_deg=FOV_DEG):
    """The view's pinhole K (3, 3) float64: square pixels, ``fov_deg`` vertically, the
    principal point at the frame's centre (OpenCV pixel centres at integers)."""
    f = 0.5 * height / math.tan(math.radians(fov_deg) / 2)
    return np.array([[f, 0.0, (width - 1) / 2], [0.0, f, (height - 1) / 2], [0.0, 0.0, 1.0]])


class Orbit:
    """The camera's place about the object (thread-safe): yaw and pitch in degrees, distance
    in metres, kept within :data:`PITCH_LIMIT_DEG` and :data:`DISTANCE_LIMITS`."""

    def __init__(self, target, radius):
        self.target, self.radius = np.asarray(target, np.float64), float(radius)
        self._lock = threading.Lock()
        self.reset()

    def reset(self):
        with self._lock:
            self.yaw, self.pitch = START["yaw_deg"], START["pitch_deg"]
            # The distance at which the bounding sphere just fills the view's height.
            fit = self.radius / math.sin(math.radians(FOV_DEG) / 2)
            self.distance = fit * START["margin"]

    def turn(self, yaw, pitch, zoom):
        lo, hi = (k * self.radius for k in DISTANCE_LIMITS)
        with self._lock:
            self.yaw = (self.yaw + yaw + 180.0) % 360.0 - 180.0
            self.pitch = min(max(self.pitch + pitch, -PITCH_LIMIT_DEG), PITCH_LIMIT_DEG)
            self.distance = min(max(self.distance * zoom, lo), hi)

    def pose(self):
        """(T_cam_world (4, 4) float64, the fields the stats show)."""
        with self._lock:
            yaw, pitch, d = self.yaw, self.pitch, self.distance
        return orbit_pose(self.target, d, yaw, pitch), {"yaw_deg": yaw, "pitch_deg": pitch,
                                                        "distance_m": d}


class ViewSession:
    """The object ``mesh`` (a mesh file or a demo object) lit by ``source`` (a
    :mod:`~ar_relight.pipeline.view_maps` source) and drawn for ``viewer`` (a
    :class:`~ar_relight.sinks.WebViewer` serving ``view.html``, or None: frames are made and
    kept in :attr:`last_frame` only, for tests and benchmarks)."""

    def __init__(self, mesh, source, viewer=None, options=None):
        o = self.options = options or ViewOptions()
        self.source, self.viewer = source, viewer
        t0 = time.perf_counter()
        self.object = VirtualObject(mesh, DEFAULT_BOARD, o.method, o.method_settings,
                                    shadow=False, bounces=0, importing=o.mesh_import,
                                    texture=o.texture, specular=o.specular,
                                    normal_map=o.normal_map,
                                    probe_at=getattr(source, "probe_position_m", None),
                                    room_radius=o.room_radius)
        log.info("view: no table drawn: the shadow and the bounce are skipped")
        if hasattr(source, "parallax"):
            source.parallax = self.object.parallax
        w, h = self.size = tuple(int(v) for v in o.size)
        self.K = view_intrinsics(w, h)
        calibration = SimpleNamespace(camera_matrix=self.K, dist_coeffs=np.zeros(5))
        self.renderer = self.object.renderer(self.size, calibration, o.samples)
        self.sky = Skybox(self.K, w, h)
        v = self.object.vertices
        lo, hi = v.min(axis=0), v.max(axis=0)
        self.orbit = Orbit((lo + hi) / 2, max(float(np.linalg.norm(hi - lo)) / 2, 1e-6))
        self.ev = 0
        self.map, self._scale = None, (None, 1.0)  # ((map version, EV), display scale)
        self.version = 0
        self.frames = 0
        self.last_frame = None
        self.lighting, self.timings, self.view = {}, {}, {}
        self._wake = threading.Event()
        self._dirty = True
        self._stop = threading.Event()
        self.table = self.controls()
        self.setup_s = time.perf_counter() - t0

    # -- controls -------------------------------------------------------------------------

    def controls(self):
        """The page's control table: the orbit, a reset, the exposure and the light."""
        def orbit(value):
            self.orbit.turn(*check_orbit(value, "orbit"))
            self._changed()

        def reset(_):
            self.orbit.reset()
            self._changed()

        def exposure(value):
            self.ev = value
            self._changed()

        def light(value):
            self.source.choose(value)
            self._wake.set()

        table = [Control("orbit", "orbit", "view", apply=orbit),
                 Control("reset", "button", "reset view", apply=reset),
                 Control("exposure", "select", "exposure", apply=exposure,
                         check=self._check_ev, current=lambda: self.ev,
                         choices=tuple((e, f"{e:+d} EV") for e in EXPOSURES_EV))]
        choices = tuple(self.source.choices)
        table.append(Control("light", "select", "light", apply=light,
                             current=lambda: self.source.current, choices=choices,
                             enabled=len(choices) > 1,
                             note="" if len(choices) > 1 else
                             f"one light: {self.source.describe()}"))
        return table

    @staticmethod
    def _check_ev(value):
        if isinstance(value, bool) or value not in EXPOSURES_EV:
            raise ParameterError("exposure", f"one of {', '.join(map(str, EXPOSURES_EV))} "
                                             f"EV, got {value!r}")
        return int(value)

    def _changed(self):
        self._dirty = True
        self._wake.set()

    def stop(self):
        """End :meth:`run` (thread-safe)."""
        self._stop.set()
        self._wake.set()

    # -- the work -------------------------------------------------------------------------

    def relight(self, m):
        """Light the object with the :class:`~ar_relight.pipeline.view_maps.ViewMap` ``m``."""
        t0 = time.perf_counter()
        radiance, _ = self.object.light(m.env)
        self.renderer.set_radiance(self.object.render_radiance(radiance))
        reflect_ms = self.object.set_reflections(self.renderer, m.env)
        self.map, self.version = m, self.version + 1
        self.lighting = {"version": self.version, "map": m.name, "reason": m.reason,
                         "read_ms": m.read_ms, "ms": (time.perf_counter() - t0) * 1e3,
                         "reflections_ms": reflect_ms}
        log.info("lighting v%d: %s (%s), read %.0f ms, lit %.0f ms", self.version, m.name,
                 m.reason, m.read_ms, self.lighting["ms"])
        self._dirty = True

    def draw(self):
        """Render, put the object in its map and encode the frame; publish it."""
        import cv2

        t0 = time.perf_counter()
        T, where = self.orbit.pose()
        self.object.set_view(self.renderer, T)
        out = self.renderer.render(T)
        t1 = time.perf_counter()
        key = (self.version, self.ev)
        if self._scale[0] != key:  # once a map and exposure, not every frame
            self._scale = key, exposure_scale(self.map.env, self.ev)
        scale = self._scale[1]
        frame = self.sky.frame(self.map.sky, T, out.radiance, out.alpha, scale,
                               out=self.last_frame)
        t2 = time.perf_counter()
        _, jpeg = cv2.imencode(".jpg", cv2.cvtColor(frame, cv2.COLOR_RGB2BGR),
                               [cv2.IMWRITE_JPEG_QUALITY, self.options.jpeg_quality])
        t3 = time.perf_counter()
        self.last_frame, self.frames = frame, self.frames + 1
        self.timings = {"render_ms": (t1 - t0) * 1e3, "sky_ms": (t2 - t1) * 1e3,
                        "encode_ms": (t3 - t2) * 1e3}
        self.view = {**where, "eye_m": camera_centre(T).tolist(), **self.timings}
        if self.viewer is not None:
            self.viewer.publish_frame(jpeg.tobytes(), {"index": self.frames,
                                                       "t_capture": t0,
                                                       "lighting_version": self.version})
            self.viewer.publish_stats(self.stats())

    def stats(self):
        from ar_relight.sinks.controls import control_values

        o = self.object
        return {"frames": self.frames, "size": list(self.size), "lighting": self.lighting,
                "view": self.view, "ev": self.ev,
                "object": f"{o.mesh.name}: {len(o.vertices):,} vertices, "
                          f"{o.method.name}, specular {'on' if o.gloss is not None else 'off'}"
                          f"{', normal map' if o.normal_map is not None else ''}",
                "controls": control_values(self.table)}

    def step(self):
        """One turn of the loop: a new map lit, a frame drawn if anything changed; whether a
        frame was drawn."""
        m = self.source.poll()
        if m is not None:
            self.relight(m)
        if self.viewer is not None:
            self.viewer.set_status("light", self.source.error)
        if self.map is None or not self._dirty:
            return False
        self._dirty = False
        self.draw()
        return True

    def run(self, duration_s=None, on_started=None):
        """Serve until :meth:`stop`, Ctrl-C or ``duration_s`` seconds; the summary."""
        if self.viewer is not None:
            self.viewer.set_controls(self.table)
        self.step()  # the first light and frame before the page is served
        if self.viewer is not None:
            self.viewer.start()
        if on_started is not None:
            on_started()
        end = None if duration_s is None else time.monotonic() + duration_s
        try:
            while not self._stop.is_set() and (end is None or time.monotonic() < end):
                self._wake.wait(POLL_S if end is None else min(POLL_S, max(
                    end - time.monotonic(), 0.0)))
                self._wake.clear()
                self.step()
        except KeyboardInterrupt:
            log.info("stopping")
        finally:
            if self.viewer is not None:
                self.viewer.stop(0.3)
            self.renderer.release()
        return {"frames": self.frames, "lighting_versions": self.version}
