"""What replay and live share: the object's setup and the per-frame track → render → composite.

Convention
----------
The object's mesh is in its own frame, metres, Z up, z = 0 its resting plane; it is placed
with its origin at ``placement`` on the board (world frame, default the board's centre),
translated only, so its normals (and transfer) hold in the world frame unchanged. The
placement must lie within one board diagonal of the board's rectangle (x in [0, W], y in
[-H, 0]): the board is what the camera tracks, and an object farther from it is drawn where
a camera looking at the board does not look (:func:`check_placement`).
"""

import contextlib
import logging
import math
import os
import threading
import time
from dataclasses import dataclass, field

import cv2
import numpy as np

from ar_relight.capture.probe import MAP_HEIGHT
from ar_relight.core.errors import InputError, ParameterError
from ar_relight.core.frame import CHARTS
from ar_relight.core.hemisphere import RES
from ar_relight.core.validate import check_int, check_number
from ar_relight.envmap.parallax import ROOM_RADIUS, check_position, parallax_for
from ar_relight.lighting.grid import check_grid_memory, check_keep
from ar_relight.prt.bounce import BOUNCE_RAYS, bounce_maps
from ar_relight.prt.mesh import load_mesh
from ar_relight.prt.plane import plane_grid, rests_on_table, support_plane
from ar_relight.prt.precompute import precompute
from ar_relight.relight.bounce import BOUNCES, Interreflection, check_table_albedo
from ar_relight.relight.methods import budget_prt, live_method, make_relighter
from ar_relight.relight.shadow import ShadowRatio
from ar_relight.render.renderer import SAMPLES
from ar_relight.tracking.tracker import HOLD_S

log = logging.getLogger(__name__)

# A mesh more than this many board diagonals across is almost surely not in metres.
MAX_MESH_BOARD_RATIO = 10.0
# How far from the board (in board diagonals) an object may stand and still be seen with it.
MAX_PLACEMENT_BOARD_DIAGONALS = 1.0


def check_video_size(calibration, width, height, where):
    """The calibration must belong to the video's frames of ``width`` x ``height`` pixels
    (the intrinsics are in pixels): the rule of
    :meth:`~ar_relight.core.calibration.CameraCalibration.check_image_size`, naming the
    calibration's file (``where`` for one read from no file). A calibration without an image
    size is assumed to be the video's, and a warning says so."""
    name = calibration.source or where
    if calibration.width is None:
        log.warning("%s: calibration has no image size; assuming it is the video's %dx%d",
                    name, width, height)
    calibration.check_image_size(width, height, "the video's frames", name)


def check_placement(placement, board):
    """``placement`` (x, y) metres, world frame, or None (the board's centre): refused with
    ``ParameterError("placement")`` when it lies more than ``MAX_PLACEMENT_BOARD_DIAGONALS``
    board diagonals from the board's rectangle. Returns it as a tuple of floats (or None)."""
    if placement is None:
        return None
    x, y = (check_number(v, "placement") for v in placement)
    bw, bh = board.size_m
    # Distance from the point to the rectangle x in [0, W], y in [-H, 0] (0 inside it).
    dist = math.hypot(max(-x, 0.0, x - bw), max(-bh - y, 0.0, y))
    diag = math.hypot(bw, bh)
    if dist > MAX_PLACEMENT_BOARD_DIAGONALS * diag:
        raise ParameterError("placement", f"({x:g}, {y:g}) m is {dist:.3g} m from the "
                                          f"{bw:g} x {bh:g} m board (x 0..{bw:g}, y "
                                          f"-{bh:g}..0); the object must stand within "
                                          f"{MAX_PLACEMENT_BOARD_DIAGONALS:g} board diagonal "
                                          f"({MAX_PLACEMENT_BOARD_DIAGONALS * diag:.3g} m) of "
                                          f"it to be seen with the board that places it")
    return x, y


def place_mesh(mesh, board, placement=None):
    """The mesh's vertices in the world frame (V, 3) float32, origin at ``placement``
    (checked by :func:`check_placement`)."""
    bw, bh = board.size_m
    placement = check_placement(placement, board)
    xy = (bw / 2, -bh / 2) if placement is None else placement
    extent = float(np.max(np.ptp(mesh.vertices, axis=0)))
    diag = math.hypot(bw, bh)
    if extent > MAX_MESH_BOARD_RATIO * diag:
        raise ParameterError("mesh", f"{mesh.name} is {extent:.3g} m across, {extent / diag:.0f}x "
                                   f"the board's {diag:.3g} m diagonal; meshes are read in "
                                   f"metres")
    offset = np.array([xy[0], xy[1], 0.0], np.float32)
    return np.asarray(mesh.vertices, np.float32) + offset


def behind_camera(vertices, T_cam_world):
    """True when every vertex (V, 3) world frame lies behind the camera (z_cam <= 0): nothing
    of the object can be drawn at this pose (checked on the bounding box's corners)."""
    lo, hi = vertices.min(axis=0), vertices.max(axis=0)
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])
                        for z in (lo[2], hi[2])])
    z = corners @ T_cam_world[2, :3] + T_cam_world[2, 3]
    return bool(np.all(z <= 0.0))


@dataclass
class SceneOptions:
    """Object, lighting and rendering settings shared by replay and live.

    ``method`` is a relighting method of :data:`ar_relight.relight.methods.METHODS` that can
    follow a changing light (``exact`` is refused, saying why); ``method_settings`` its
    settings by their declared names, checked by the method's declaration and completed with
    its defaults (``grid`` and ``sources`` are the paper's two most used, also fields of their
    own: None, not given). Every other default is its owner's declaration (the tracker's
    ``HOLD_S``, the renderer's ``SAMPLES``, the capture's ``MAP_HEIGHT``), and every value is
    checked here, once, before any set-up: a grid that cannot fit in memory too
    (``check_grid_memory``, at the default transfer resolution the object's precompute uses).
    The placement is checked against the board once it is known (:func:`check_placement`).
    """

    grid: int | None = None  # the paper's lighting grid (its method_settings["grid"])
    sources: int | None = None  # the paper's split-off sources
    env_height: int = MAP_HEIGHT  # rows of the captured map (not the lighting's integration)
    shadow: bool = True
    hold_s: float = HOLD_S.default
    filter: bool = True
    samples: int = SAMPLES.default
    placement: tuple | None = None  # (x, y) metres, world frame; None: the board's centre
    method: str = "paper"
    method_settings: dict = field(default_factory=dict)
    bounces: int = BOUNCES.default  # interreflected light (relight.bounce); 0: direct only
    # The table's albedo for the bounce: None, estimated from the AR frames; or (3,) in (0, 1]
    table_albedo: object = None
    # Where the probe stands, (x, y, z) metres, world frame: its map is moved from there to
    # the object (envmap.parallax). None: the recording's, else the map is taken as seen
    # from the object.
    probe_at: tuple | None = None
    room_radius: float = ROOM_RADIUS.default

    def __post_init__(self):
        self._check_method()
        self.bounces = BOUNCES.check(self.bounces)
        self.table_albedo = check_table_albedo(self.table_albedo)
        if self.probe_at is not None:
            self.probe_at = tuple(check_position(self.probe_at, "probe_at").tolist())
        self.room_radius = ROOM_RADIUS.check(self.room_radius)
        self.hold_s, self.samples = HOLD_S.check(self.hold_s), SAMPLES.check(self.samples)
        self.env_height = check_int(self.env_height, "env_height", 8)
        if self.placement is not None:
            x, y = (check_number(v, "placement") for v in self.placement)
            self.placement = (x, y)

    def _check_method(self):
        m = live_method(self.method)
        given = dict(self.method_settings)
        for name in ("grid", "sources"):
            value = getattr(self, name)
            if value is not None:
                if given.get(name) not in (None, value):
                    raise ParameterError(name, f"given twice: {value!r} and "
                                               f"{given[name]!r} in the method's settings")
                given[name] = value
        s = self.method_settings = m.settings(**given)
        self.grid, self.sources = s.get("grid"), s.get("sources")
        if "grid" in s:  # a grid that cannot fit is refused now, not after the precompute
            check_keep(s["keep"], RES.default)
            check_grid_memory(s["grid"], RES.default, s["env_height"], s["subsamples"])


class VirtualObject:
    """A mesh placed on the board with its relighter (and the precompute it needs) and, if it
    rests on the table, the shadow plane.

    Parameters
    ----------
    mesh : str or path, a bundled object's name or a mesh file (metres).
    board : core.board.BoardSpec, where the object is placed.
    method : a name of :data:`ar_relight.relight.methods.METHODS`; settings : its settings
        (checked by :func:`~ar_relight.relight.methods.make_relighter`). The paper's method
        needs the mesh's Haar transfer (``prt.precompute``, cached on disk); sh and ng2003
        their cube-map precompute instead (computed here, at every budget they declare:
        nothing caches it).
    shadow : bool, build the shadow plane when the object rests on the table; its ratio is
        the same for every method (the plane's own Haar transfer, ``relight.shadow``).
    placement : (x, y) metres, world frame, or None: the board's centre.
    bounces : interreflected light, :data:`ar_relight.relight.bounce.BOUNCES` (0: none, no
        maps built; else :attr:`interreflection`, applied after any method's shading).
    table_albedo : the table's albedo for the bounce ((3,) in (0, 1]), or None: estimated
        from the AR frames (:class:`FrameCompositor`). bounce_rays : rays per vertex of the
        bounce maps (``prt.bounce.BOUNCE_RAYS``).
    probe_at : (x, y, z) metres, world frame, where the probe stands, or None (its maps are
        taken as seen from the object); room_radius : metres (``envmap.parallax``).
        :attr:`parallax` moves a probe's map to the centre of the object's bounding box, or
        is None (logged) when there is nothing to move.
    """

    def __init__(self, mesh, board, method="paper", settings=None, shadow=True,
                 placement=None, bounces=BOUNCES.default, table_albedo=None,
                 bounce_rays=BOUNCE_RAYS.default, probe_at=None,
                 room_radius=ROOM_RADIUS.default):
        bounces = BOUNCES.check(bounces)
        self.table_albedo = check_table_albedo(table_albedo)
        self.mesh = load_mesh(mesh)
        self.vertices = place_mesh(self.mesh, board, placement)
        self.centre_m = (self.vertices.min(axis=0) + self.vertices.max(axis=0)) / 2.0
        self.parallax = parallax_for(probe_at, self.centre_m, room_radius,
                                     what=f"the object's centre {np.round(self.centre_m, 3)}")
        self.method = live_method(method)
        transfer = precompute(self.mesh).transfer if self.method.needs_transfer else None
        self.relighter = make_relighter(method, self.mesh, transfer,
                                        budget_prt(method, self.mesh), **(settings or {}))
        res, charts = (transfer.res, transfer.charts) if transfer is not None else \
            (RES.default, CHARTS)
        self.plane = None
        resting = rests_on_table(self.vertices)
        if not shadow:
            log.info("shadow pass skipped: turned off")
        elif not resting:
            log.info("shadow pass skipped: the object does not rest on the table (lowest "
                     "point %.3f m above it): no support plane", float(self.vertices[:, 2].min()))
        else:
            self.plane = support_plane(self.vertices, self.mesh.faces, res=res, charts=charts)
        self.shadow = ShadowRatio(self.plane) if self.plane is not None else None
        self.interreflection = None
        if bounces:
            # The table bounces light onto a resting object with or without a drawn shadow.
            grid = self.plane.vertices if self.plane is not None else (
                plane_grid(self.vertices)[0] if resting else None)
            maps = bounce_maps(self.vertices, self.mesh.faces, self.mesh.normals, grid,
                               bounce_rays, name=self.mesh.name)
            self.interreflection = Interreflection(maps, self.mesh.albedo, bounces, grid,
                                                   self.table_albedo)

    @property
    def bounces(self):
        return 0 if self.interreflection is None else self.interreflection.bounces

    def light(self, env_or_prepared, table_albedo=None, bounces=None):
        """(radiance (V, 3) float32, shadow ratio (M,) float32 or None) of the object under
        a map (H, 2H, 3) or the relighter's prepared map, at the method's last fidelity, with
        the bounce (``table_albedo`` overriding the object's; see
        :func:`ar_relight.relight.bounce.check_table_albedo`; ``bounces`` overriding the
        object's, up to it: 0 gives the direct light alone). The map is used as given: a
        probe's is moved to the object first by the caller (:attr:`parallax`). Not for a
        thread that shares the object with a running lighting worker."""
        r = self.relighter
        prepared = env_or_prepared
        if isinstance(env_or_prepared, np.ndarray):
            prepared = r.prepare(env_or_prepared)
        direct = r.shade(r.lighting(prepared, fidelity=r.fidelities[-1]))
        ratio = self.shadow.ratio(prepared) if self.shadow is not None else None
        ir = self.interreflection
        if ir is None or bounces == 0:
            # a copy: a relighter may shade into one buffer it reuses at the next call
            return direct.copy(), ratio
        saved = ir.bounces
        ir.bounces = saved if bounces is None else BOUNCES.check(bounces)
        try:
            return ir.apply(direct, prepared, ratio, table_albedo)
        finally:
            ir.bounces = saved

    def renderer(self, size, calibration, samples):
        """A :class:`ar_relight.render.Renderer` for frames of ``size`` (w, h) with this
        object and its shadow plane loaded (GL is imported here, not at import time)."""
        from ar_relight.render.renderer import Renderer

        w, h = size
        r = Renderer(w, h, calibration.camera_matrix, calibration.dist_coeffs, samples=samples)
        r.set_mesh(self.vertices, self.mesh.faces,
                   closed=bool(self.mesh.report.get("watertight", False)))
        if self.plane is not None:
            r.set_shadow_plane(self.plane.vertices, self.plane.faces,
                               np.ones(len(self.plane.vertices), np.float32))
        return r


@dataclass
class FrameResult:
    """One composited frame: ``out`` (H, W, 3) uint8 RGB (the input itself when nothing was
    drawn), the tracker's state, what was shown and per-stage milliseconds."""

    out: np.ndarray
    status: str  # tracked / held / lost / behind_camera / no_lighting
    track: object
    version: int  # lighting version shown on the object, 0 if none
    bbox: tuple | None  # pixels the composite changed (object and shadow), ends exclusive
    composited_px: int
    timings_ms: dict
    object_bbox: tuple | None = None  # the object's own pixels
    fidelity: str | None = None  # of the lighting version shown, None if none


# The table's albedo is estimated from this many tracked frames, at least this far apart
# (seconds), so the samples see the table from a few places; a level this close to 0 or 255
# says too little about the radiance to use (quantisation, clipping).
TABLE_FRAMES = 4
TABLE_SPACING_S = 0.2
TABLE_LEVELS = (3, 250)
TABLE_ALBEDO_RANGE = (0.02, 1.0)


class TableAlbedoEstimate:
    """The table's albedo under the support plane's vertices, from the AR frames.

    On a tracked frame each plane vertex (world frame) is projected into it (calibration and
    pose), the frame's linear radiance read there (3 x 3 pixels, the compositor's radiometry
    divided by the exposure) and ``rho = pi L / E_up`` taken with ``E_up`` (3,) the unshadowed
    irradiance of the lighting shown. After the first frame, and again after ``TABLE_FRAMES``
    frames: the median per vertex; vertices never seen (out of view, a level clipped or near
    black) take the median of the others; clipped to ``TABLE_ALBEDO_RANGE``. :meth:`add`
    returns it, (M, 3) float32, at those two frames.
    """

    def __init__(self, plane_vertices, calibration, radiometry):
        self.points = np.asarray(plane_vertices, np.float64)
        self.calibration, self.radiometry = calibration, radiometry
        self.samples, self.last_s, self.done = [], None, False

    def add(self, rgb, exposure_s, timestamp_s, T_cam_world, e_up):
        if self.done or (self.last_s is not None and
                         timestamp_s - self.last_s < TABLE_SPACING_S):
            return None
        e_up = np.asarray(e_up, np.float64)
        if not np.all(e_up > 0):
            return None
        self.last_s = timestamp_s
        self.samples.append(self._sample(rgb, exposure_s, T_cam_world) * np.pi / e_up)
        # A first estimate from the first frame (until then the table is missing from the
        # bounce: the object is ~4 % too dark), the final one from TABLE_FRAMES.
        if len(self.samples) not in (1, TABLE_FRAMES):
            return None
        self.done = len(self.samples) >= TABLE_FRAMES
        rho = _nanmedian(np.stack(self.samples), axis=0)
        seen = np.all(np.isfinite(rho), axis=1)
        if not seen.any():
            log.warning("table albedo: the table was not seen in %d frames; the map's lower "
                        "hemisphere stands in for it", len(self.samples))
            return None
        rho[~seen] = np.median(rho[seen], axis=0)
        rho = np.clip(rho, *TABLE_ALBEDO_RANGE).astype(np.float32)
        log.info("table albedo from %d frames: median %s (%d of %d plane vertices seen)",
                 len(self.samples), ", ".join(f"{v:.3f}" for v in np.median(rho, axis=0)),
                 int(seen.sum()), len(rho))
        return rho

    def _sample(self, rgb, exposure_s, T):
        """(M, 3) float64 radiance at the plane vertices, NaN where not read."""
        cal = self.calibration
        h, w = rgb.shape[:2]
        z = self.points @ T[2, :3] + T[2, 3]
        px, _ = cv2.projectPoints(self.points, cv2.Rodrigues(T[:3, :3])[0], T[:3, 3],
                                  cal.camera_matrix, cal.dist_coeffs)
        px = np.rint(px.reshape(-1, 2)).astype(np.int64)
        ok = (z > 0) & (px[:, 0] >= 1) & (px[:, 0] < w - 1) & (px[:, 1] >= 1) & \
            (px[:, 1] < h - 1)
        out = np.full((len(self.points), 3), np.nan)
        if not ok.any():
            return out
        d = np.arange(-1, 2)
        ys = px[ok, 1, None, None] + d[None, :, None]
        xs = px[ok, 0, None, None] + d[None, None, :]
        levels = rgb[ys, xs]  # (K, 3, 3, 3)
        good = np.all((levels >= TABLE_LEVELS[0]) & (levels <= TABLE_LEVELS[1]),
                      axis=(1, 2, 3))
        rad = self.radiometry.to_radiance(levels, exposure_s).mean(axis=(1, 2))
        idx = np.flatnonzero(ok)[good]
        out[idx] = rad[good]
        return out


def _nanmedian(a, axis):
    """np.nanmedian without its all-NaN warning (NaN there)."""
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return np.nanmedian(a, axis=axis)


class FrameCompositor:
    """Track → render → composite for one camera, in one thread (the GL context's).

    Parameters
    ----------
    obj : VirtualObject. renderer : its renderer. tracker : tracking.Tracker.
    compositor : render.composite.Compositor of the camera's radiometry.

    With a bounce whose table albedo is to be estimated (``obj.table_albedo`` None), the
    first tracked frames under a lighting that says its table irradiance estimate it
    (:class:`TableAlbedoEstimate`) and hand it to ``obj.interreflection.set_table_albedo``
    (whose listener, the lighting worker, shades the object again with it).
    """

    def __init__(self, obj, renderer, tracker, compositor):
        self.obj, self.renderer, self.tracker, self.compositor = obj, renderer, tracker, \
            compositor
        self.shadows = obj.plane is not None
        self._version = 0
        self._shadow_ratio = None
        ir = getattr(obj, "interreflection", None)
        self.table = None
        self.table_estimates = 0  # table albedos found so far (handed to the bounce)
        if ir is not None and ir.n_plane and obj.table_albedo is None:
            self.table = TableAlbedoEstimate(ir.plane_vertices, tracker.calibration,
                                             compositor.radiometry)

    def set_shadows(self, on):
        """Draw the shadow plane or not (only where the object has one)."""
        on = bool(on) and self.obj.plane is not None
        if on == self.shadows:
            return
        if on:
            self.renderer.set_shadow_plane(self.obj.plane.vertices, self.obj.plane.faces,
                                           self._shadow_ratio if self._shadow_ratio is not None
                                           else np.ones(len(self.obj.plane.vertices),
                                                        np.float32))
        else:
            self.renderer.clear_shadow_plane()
        self.shadows = on

    def process(self, rgb, exposure_s, timestamp_s, light, track=None):
        """Composite the object lit by ``light`` (a LightingState or None) over ``rgb``
        (H, W, 3) uint8, the camera's frame taken at ``timestamp_s`` with ``exposure_s``.
        With ``track`` (this frame's earlier TrackState), the frame is not tracked again:
        the same frame shown anew, e.g. under a newer lighting."""
        tm = {}
        st = self.tracker.update(rgb, timestamp_s) if track is None else track
        tm["detect"], tm["pose"] = (st.detect_ms, st.pose_ms) if track is None else (0.0, 0.0)
        a = time.perf_counter()
        if light is not None and light.version != self._version:
            self.renderer.set_radiance(light.radiance)
            if light.shadow is not None:
                self._shadow_ratio = light.shadow
                if self.shadows:
                    self.renderer.update_shadow_ratio(light.shadow)
            self._version = light.version
        tm["upload"] = (time.perf_counter() - a) * 1e3
        if self.table is not None and st.status == "tracked" and light is not None and \
                getattr(light, "table_irradiance", None) is not None:
            rho = self.table.add(rgb, exposure_s, timestamp_s, st.T_cam_world,
                                 light.table_irradiance)
            if rho is not None:
                self.obj.interreflection.set_table_albedo(rho)
                self.table_estimates += 1
            if self.table.done:
                self.table = None
        status, out, changed, bbox, version, obox, fid = st.status, rgb, 0, None, 0, None, None
        if light is None:
            status = "no_lighting"
        elif st.T_cam_world is not None:
            if behind_camera(self.obj.vertices, st.T_cam_world):
                status = "behind_camera"
            else:
                r = self.renderer.render(st.T_cam_world)
                tm.update(r.timings_ms)
                a = time.perf_counter()
                if r.bbox is not None:
                    out, changed = self.compositor.composite(
                        rgb, exposure_s, r.radiance, r.alpha,
                        r.shadow if self.shadows else None, r.bbox)
                    bbox, obox = r.bbox, r.object_bbox
                tm["composite"] = (time.perf_counter() - a) * 1e3
                version, fid = light.version, light.fidelity
        return FrameResult(out, status, st, version, bbox, changed, tm, obox, fid)


def pose_fields(T_cam_world):
    """rvec (Rodrigues) and tvec (metres) of a pose as frames.csv columns."""
    rvec, _ = cv2.Rodrigues(T_cam_world[:3, :3])
    row = dict(zip(("rvec_x", "rvec_y", "rvec_z"), rvec.ravel().tolist(), strict=True))
    row.update(zip(("tvec_x_m", "tvec_y_m", "tvec_z_m"), T_cam_world[:3, 3].tolist(),
                   strict=True))
    return row


# Scheduling priority of the video loop relative to the lighting worker (replay and live).
VIDEO_NICE = 5


def video_size(path):
    """(width, height) and frames per second of a video file OpenCV can open."""
    cap = cv2.VideoCapture(str(path))
    try:
        if not cap.isOpened():
            raise InputError(path, "OpenCV cannot open this video")
        size = (int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT)))
        return size, cap.get(cv2.CAP_PROP_FPS) or 30.0
    finally:
        cap.release()


def one_blas_thread():
    """A context in which OpenBLAS (NumPy's and OpenCV's) runs on the calling thread only.

    The pipeline's threads already fill the cores; BLAS's own helper threads, which spin while
    waiting for work, then only take CPU from the video loop and the lighting worker.
    Measured by ``bench live`` on 2 cores: frame p95 71.6 → 60.5 ms, lighting change median
    301 → 231 ms.
    """
    from threadpoolctl import threadpool_limits

    return threadpool_limits(1, user_api="blas")


def lower_priority(nice=VIDEO_NICE):
    """Lower the calling thread's scheduling priority (Linux: per thread), where allowed."""
    with contextlib.suppress(OSError, AttributeError):  # not everywhere
        os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), nice)
