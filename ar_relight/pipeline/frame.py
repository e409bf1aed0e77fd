"""One AR frame: track → render → composite, and what frames.csv says of it."""

import time
from dataclasses import dataclass

import cv2
import numpy as np

from ar_relight.pipeline.table_albedo import TableAlbedoEstimate

# The stages :meth:`FrameCompositor.process` times, in its order (replay and live time theirs
# around them).
FRAME_STAGES = ("detect", "pose", "upload", "scale", "render", "read", "distort",
                "composite")


def behind_camera(vertices, T_cam_world):
    """True when every vertex (V, 3) world frame lies behind the camera (z_cam <= 0): nothing
    of the object can be drawn at this pose (checked on the bounding box's corners)."""
    lo, hi = vertices.min(axis=0), vertices.max(axis=0)
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])
                        for z in (lo[2], hi[2])])
    z = corners @ T_cam_world[2, :3] + T_cam_world[2, 3]
    return bool(np.all(z <= 0.0))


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
    scale: object = None  # the camera scale composited with (camera_scale.ScaleEstimate)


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

    def __init__(self, obj, renderer, tracker, compositor, camera_scale=None):
        self.obj, self.renderer, self.tracker, self.compositor = obj, renderer, tracker, \
            compositor
        self.camera_scale = camera_scale  # pipeline.camera_scale.CameraScale or None (1)
        self.shadows = obj.plane is not None
        self._version = 0
        self._specular_env = None  # the map the glossy object's reflections were made of
        self.prefilter_ms = []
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
            self.renderer.set_radiance(self.obj.render_radiance(light.radiance))
            if light.env is not None and light.env is not self._specular_env and \
                    getattr(self.obj, "draws_the_map", False):
                # part of the upload; each also kept in prefilter_ms
                self.prefilter_ms.append(self.obj.set_reflections(self.renderer, light.env))
                self._specular_env = light.env
            if light.shadow is not None:
                self._shadow_ratio = light.shadow
                if self.shadows:
                    self.renderer.update_shadow_ratio(light.shadow)
            self._version = light.version
        tm["upload"] = (time.perf_counter() - a) * 1e3
        a = time.perf_counter()
        scale = self._scale(rgb, exposure_s, st, light)
        tm["scale"] = (time.perf_counter() - a) * 1e3
        gain = None if scale is None else scale.scale
        if self.table is not None and st.status == "tracked" and light is not None and \
                getattr(light, "table_irradiance", None) is not None:
            rho = self.table.add(rgb, exposure_s, timestamp_s, st.T_cam_world,
                                 light.table_irradiance, gain)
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
                view_ms = self.obj.set_view(self.renderer, st.T_cam_world)
                if view_ms is not None:  # a glossy object's occlusion for this view
                    tm["upload"] += view_ms
                r = self.renderer.render(st.T_cam_world)
                tm.update(r.timings_ms)
                a = time.perf_counter()
                if r.bbox is not None:
                    out, changed = self.compositor.composite(
                        rgb, exposure_s, r.radiance, r.alpha,
                        r.shadow if self.shadows else None, r.bbox, gain=gain)
                    bbox, obox = r.bbox, r.object_bbox
                tm["composite"] = (time.perf_counter() - a) * 1e3
                version, fid = light.version, light.fidelity
        return FrameResult(out, status, st, version, bbox, changed, tm, obox, fid, scale)

    def _scale(self, rgb, exposure_s, st, light):
        """This frame's camera scale (a ScaleEstimate), or None without one: the probe's map
        of the lighting shown (a new sequence starts its window again) and, on a tracked
        frame, the table around the board in this frame."""
        cs = self.camera_scale
        if cs is None:
            return None
        if light is not None and light.probe_env is not None:
            cs.set_map(light.probe_env, light.sequence)
        return cs.update(rgb, exposure_s, st.T_cam_world if st.status == "tracked" else None)


def scale_fields(scale):
    """The camera scale's frames.csv columns (``sinks.metrics``) of a ScaleEstimate or None."""
    if scale is None:
        return {}
    row = {f"camera_scale_{c}": float(v) for c, v in zip("rgb", scale.scale, strict=True)}
    row.update({f"camera_scale_sigma_{c}": float(v)
                for c, v in zip("rgb", scale.sigma, strict=True)})
    row.update(camera_scale_points=scale.points, camera_scale_status=scale.status)
    return row


def pose_fields(T_cam_world):
    """rvec (Rodrigues) and tvec (metres) of a pose as frames.csv columns."""
    rvec, _ = cv2.Rodrigues(T_cam_world[:3, :3])
    row = dict(zip(("rvec_x", "rvec_y", "rvec_z"), rvec.ravel().tolist(), strict=True))
    row.update(zip(("tvec_x_m", "tvec_y_m", "tvec_z_m"), T_cam_world[:3, 3].tolist(),
                   strict=True))
    return row
