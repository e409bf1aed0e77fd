"""The scene a replay and a live session both run: set up once, in one order.

A :class:`Session` is built from the scene's options, an AR camera source and a probe source,
and holds everything that does not change while frames come: the AR camera's calibration,
frame size, frame rate and response (so the compositor's radiometry), the board, the probe's
capture (or a probe camera's or an environment map's stand-in), the placed
:class:`~ar_relight.pipeline.virtual_object.VirtualObject`, and what makes the lighting
worker and the per-frame compositor from them. Replay and live keep only their loops.

The order says bad input before anything slow: the AR camera (its calibration and frame size
checked), the placement against its board, the probe (an environment map read, a probe
camera opened and its files read), then the object (its precompute, seconds).

Convention
----------
A camera without a recording has the response of
:func:`ar_relight.capture.response.calibrated_response` (read from beside its calibration, else
the sRGB curve, said in the log); a recording's AR camera has
:func:`~ar_relight.capture.response.ar_camera_response`, its probe camera
:func:`~ar_relight.capture.response.probe_camera_response`.
"""

import logging
from dataclasses import dataclass
from pathlib import Path

import cv2

from ar_relight.capture import ProbeCapture
from ar_relight.capture.device import DeviceError
from ar_relight.capture.response import (
    ar_camera_response,
    calibrated_response,
    probe_camera_response,
)
from ar_relight.core.board import DEFAULT_BOARD, BoardSpec
from ar_relight.core.calibration import read_calibration
from ar_relight.core.cpus import one_core_note
from ar_relight.core.devices import device_index
from ar_relight.core.errors import InputError, ParameterError
from ar_relight.core.recording import Recording
from ar_relight.pipeline.camera_scale import CameraScale
from ar_relight.pipeline.frame import FrameCompositor
from ar_relight.pipeline.lighting import LightingWorker
from ar_relight.pipeline.options import check_placement
from ar_relight.pipeline.probe_device import DeviceProbe, DeviceProbeOptions, open_probe_device
from ar_relight.pipeline.sources import (
    camera_kind,
    open_recording,
    probe_kind,
    read_env_probe,
)
from ar_relight.pipeline.virtual_object import VirtualObject
from ar_relight.render.composite import Compositor
from ar_relight.render.radiometry import CameraRadiometry
from ar_relight.tracking.probe_pose import locate_in_sequence
from ar_relight.tracking.tracker import Tracker

log = logging.getLogger(__name__)

# A located probe whose views are turned more than this (degrees) from the rig's angles is
# said: the maps are placed by the rig's angles, and a degree is what the located pose is
# meant to be good to.
ROTATION_WARN_DEG = 1.0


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


@dataclass
class CameraSource:
    """The AR camera: ``spec`` a loaded :class:`~ar_relight.core.recording.Recording`, or a
    camera index, a video file or a recording folder (``sources.camera_kind``).
    ``calibration``: its calibration file (needed without a recording; with one, it replaces
    the recording's); ``board``: the board it sees without a recording (None:
    ``DEFAULT_BOARD``; a recording names its own, and another is refused)."""

    spec: object
    calibration: str | None = None
    board: BoardSpec | None = None


@dataclass
class ProbeSource:
    """The probe: ``spec`` a loaded Recording (its probe sequences as they are), or a recording
    folder (it must have probe sequences), an environment map (.exr, .hdr) or a probe camera
    ``camera:N`` (``sources.probe_kind``). ``fallback``: what to use instead of a probe camera
    that cannot bracket (None: refused). ``device``: the probe camera's DeviceProbeOptions
    (None: their defaults); ``open_device``: probe camera N -> a capture (None: OpenCV's);
    ``on_image``: its bracket pictures' callable (``DeviceProbe``'s ``on_image``)."""

    spec: object
    fallback: str | None = None
    device: object = None
    open_device: object = None
    on_image: object = None


class Session:
    """The scene set up from ``options`` (SceneOptions), a :class:`CameraSource`, a
    :class:`ProbeSource` and ``mesh`` (a bundled object's name or a mesh file in metres).

    Attributes
    ----------
    camera_kind : 'recording', 'video' or 'device'; rec : the AR camera's Recording or None;
    camera_spec : the Recording, the video's Path or the device's index.
    board, calibration, size ((w, h) pixels), fps, compositor : the AR camera's.
    probe_kind : 'recording', 'env' or 'device'; probe_source : the Recording of probe
        sequences, the map's Path, or the DeviceProbe (its worker set by the caller);
        probe_map : an environment map probe's map, read at set-up ((h, 2h, 3) float32);
        probe_capture : the recording's probe capture (None for the others, whose maps come
        whole).
    probe_position : where the probe stands ((x, y, z) metres, world frame) or None (its maps
        are taken as seen from the object); probe_position_from : what said so ('--probe-at',
        'manifest', 'located' from the board in its first sequence) or None;
        probe_location : the :class:`~ar_relight.tracking.probe_pose.ProbeLocation` when
        located, else None.
    object : the VirtualObject; method : its relighting method's declaration.

    ``note``: callable(level, text) or None, told what a viewer's events should say of the
    set-up (a probe fallback), when it happens.
    """

    def __init__(self, options, camera, probe, mesh, note=None):
        self.options = o = options
        self._note = note
        self._say_cores()
        self._setup_camera(camera)
        check_placement(o.placement, self.board)  # the board is known: before the probe
        self._setup_probe(probe)  # before the object: bad input is said in a moment
        self.object = VirtualObject(
            mesh, self.board, o.method, o.method_settings, o.shadow, o.placement,
            bounces=o.bounces, table_albedo=o.table_albedo,
            probe_at=self.probe_position, room_radius=o.room_radius,
            importing=o.mesh_import, texture=o.texture, specular=o.specular,
            normal_map=o.normal_map)
        self.method = self.object.method

    def _say_cores(self):
        """A machine with one usable core still runs, slower: said once, in the log and to a
        viewer."""
        text = one_core_note()
        if text is not None:
            log.warning("%s", text)
            if self._note is not None:
                self._note("warning", text)

    # -- the AR camera ----------------------------------------------------------------------

    def _setup_camera(self, src):
        spec = src.spec
        if isinstance(spec, Recording):
            self.camera_kind, self.rec = "recording", spec
        else:
            self.camera_kind = camera_kind(spec)
            self.rec = open_recording(spec, "camera") if self.camera_kind == "recording" \
                else None
        if self.rec is not None:
            rec = self.camera_spec = self.rec
            self.board = rec.board
            if src.board is not None and src.board != self.board:
                raise ParameterError("board", f"recording {spec} names its own board "
                                              f"({self.board.spec}); a board is given only for "
                                              f"a device or a video file, got {src.board.spec}")
            self.calibration = read_calibration(src.calibration or rec.ar_calibration)
            self.size, self.fps = video_size(rec.ar_video)
            check_video_size(self.calibration, *self.size, rec.ar_calibration)
            response, where = ar_camera_response(rec)
        else:
            if src.calibration is None:
                raise ParameterError("calibration", f"camera {spec!r} has no manifest: give "
                                                    f"its calibration (ar-relight calibrate)")
            self.board = DEFAULT_BOARD if src.board is None else src.board
            self.calibration = read_calibration(src.calibration)
            device = self.camera_kind == "device"
            self.camera_spec = device_index(spec, "camera") if device else Path(spec)
            if not device:
                self.size, self.fps = video_size(self.camera_spec)
                check_video_size(self.calibration, *self.size, src.calibration)
            else:
                if self.calibration.width is None:
                    raise InputError(src.calibration, "has no image size; a camera device "
                                                      "needs it to know its frame size")
                self.size, self.fps = (self.calibration.width, self.calibration.height), 30.0
            response, where = calibrated_response(src.calibration, "AR camera",
                                                  "the object's brightness is approximate")
        log.info("AR camera response: %s", where)
        self.compositor = Compositor(CameraRadiometry(response.table))

    # -- the probe --------------------------------------------------------------------------

    def _setup_probe(self, src):
        o = self.options
        self.probe_capture = self.probe_map = self.probe_location = None
        self.probe_position, self.probe_position_from = o.probe_at, (
            None if o.probe_at is None else "--probe-at")
        probe = src.spec
        kind = "recording" if isinstance(probe, Recording) else probe_kind(probe)
        if kind == "device":
            index = device_index(str(probe)[7:], "probe", shown=str(probe))
            if src.fallback is not None:  # checked before the camera is tried
                probe_kind(src.fallback, "probe_fallback", device=False)
            made, why = self._device_probe(index, src)
            if made is not None:
                self.probe_kind, self.probe_source = "device", made
                return
            if src.fallback is None:
                raise ParameterError("probe_fallback", f"needed: {why}; give a recording or "
                                                       f"an environment map to use instead")
            log.warning("%s: using %s instead", why, src.fallback)
            if self._note is not None:
                self._note("warning", f"{why}; using {src.fallback}")
            probe, kind = src.fallback, probe_kind(src.fallback, "probe_fallback", device=False)
        self.probe_kind = kind
        if kind == "recording":
            prec = probe if isinstance(probe, Recording) else self._probe_recording(probe)
            self.probe_source = prec
            calibration = read_calibration(prec.probe_calibration)
            self._place_probe(prec, calibration)
            self.probe_capture = ProbeCapture(calibration, probe_camera_response(prec)[0],
                                              o.env_height)
        else:
            # Read (and so checked) now, before the object's set-up: a map that cannot be
            # read is refused in a moment, not after the transfer; kept for the first lighting.
            self.probe_source = Path(probe)
            self.probe_map = read_env_probe(probe, o.env_height, o.repair_maps)

    def _place_probe(self, prec, calibration):
        """Where a recording's probe stood, when ``--probe-at`` does not say: the manifest's
        position, else located from the board in its first sequence's views
        (``tracking.probe_pose``; those frames exist when its first map does, and nothing
        uses the position before). A probe that sees no board is said, its maps taken as
        seen."""
        if self.probe_position is not None:
            return
        if prec.probe_position_m is not None:
            self.probe_position, self.probe_position_from = prec.probe_position_m, "manifest"
            return
        first = min(prec.probe_sequences, key=lambda q: q.complete_s)
        loc, why = locate_in_sequence(first, prec.board, calibration)
        if loc is None:
            text = (f"probe position: not in the manifest, and {why} of {first.id}: its maps "
                    f"are used as seen from the object (--probe-at X,Y,Z places it)")
            log.warning("%s", text)
            if self._note is not None:
                self._note("warning", text)
            return
        self.probe_location = loc
        self.probe_position = tuple(float(v) for v in loc.position_m)
        self.probe_position_from = "located"
        log.info("probe located: %s", loc.describe())
        if loc.rotation_offset_deg > ROTATION_WARN_DEG:
            log.warning("the probe's rig is turned %.1f° from the board's frame: its maps are "
                        "placed by the rig's angles", loc.rotation_offset_deg)

    def describe_probe_position(self):
        """One line: where the probe stands and what said so."""
        p = self.probe_position
        if p is None:
            return "probe position unknown: its maps are used as seen from the object"
        if self.probe_location is not None:
            return f"probe located at {self.probe_location.describe()}"
        return f"probe at ({p[0]:.4f}, {p[1]:.4f}, {p[2]:.4f}) m, from {self.probe_position_from}"

    def probe_fields(self):
        """Where the probe stands as a frame row's fields (``frames.csv``): ``probe_x_m``,
        ``probe_y_m``, ``probe_z_m`` (None when unknown), ``probe_sigma_m`` (the located
        position's largest one-sigma, None otherwise) and ``probe_position_from``."""
        p = self.probe_position
        loc = self.probe_location
        return {"probe_x_m": None if p is None else p[0],
                "probe_y_m": None if p is None else p[1],
                "probe_z_m": None if p is None else p[2],
                "probe_sigma_m": None if loc is None else float(loc.sigma_m.max()),
                "probe_position_from": self.probe_position_from or "none"}

    def _probe_recording(self, spec):
        """The recording of probe sequences at ``spec`` (the AR camera's own, if it is that
        folder); one without any is refused."""
        prec = self.rec if self.rec is not None and Path(spec).resolve() == \
            self.rec.root.resolve() else open_recording(spec, "probe")
        if not prec.probe_sequences:
            raise ParameterError("probe", f"{prec.root} has no probe sequences")
        return prec

    def _device_probe(self, index, src):
        """Probe camera ``index`` opened and its bracketing set up (its files read now: bad
        ones are said before the object's set-up): (DeviceProbe, None), or (None, why it
        cannot bracket)."""
        cap, why = open_probe_device(index, src.open_device)
        if cap is None:
            return None, why
        try:
            return DeviceProbe(cap, index, None, src.device or DeviceProbeOptions(),
                               self.options.env_height, src.open_device,
                               on_image=src.on_image), None
        except DeviceError as e:
            cap.release()
            return None, str(e)
        except BaseException:
            cap.release()
            raise

    # -- what the loops make from it --------------------------------------------------------

    def lighting_worker(self, keep_going=False, on_publish=None):
        """A started :class:`~ar_relight.pipeline.lighting.LightingWorker` of this scene's
        probe capture and object: its relighter, shadow, interreflection and parallax."""
        obj = self.object
        return LightingWorker(self.probe_capture, obj.relighter, obj.shadow,
                              keep_going=keep_going, on_publish=on_publish,
                              interreflection=obj.interreflection, parallax=obj.parallax)

    def tracker(self, **settings):
        """A new Tracker of this scene's board and AR camera (``settings``: the tracker's)."""
        return Tracker(self.board, self.calibration, **settings)

    def frame_compositor(self):
        """A :class:`~ar_relight.pipeline.frame.FrameCompositor` with a new renderer and
        tracker (call on the thread that renders)."""
        o = self.options
        # The plane's triangles darkening by less than the camera can show are not drawn.
        eps = self.compositor.radiometry.unchanged_darkening
        return FrameCompositor(self.object,
                               self.object.renderer(self.size, self.calibration, o.samples,
                                                    eps),
                               self.tracker(hold_s=o.hold_s, filter=o.filter),
                               self.compositor, self.camera_scale())

    def camera_scale(self):
        """A new :class:`~ar_relight.pipeline.camera_scale.CameraScale` of the options' mode
        for this AR camera, board and probe position (one per frame compositor)."""
        o = self.options
        return CameraScale(o.camera_scale, self.board, self.calibration,
                           self.compositor.radiometry, self.probe_position)
