"""Object, lighting and rendering settings shared by replay and live, and where an object may
stand.

Convention
----------
An object is placed with its origin at ``placement`` (x, y) metres on the board (world frame,
default the board's centre). The placement must lie within one board diagonal of the board's
rectangle (x in [0, W], y in [-H, 0]): the board is what the camera tracks, and an object
farther from it is drawn where a camera looking at the board does not look
(:func:`check_placement`).
"""

import math
from dataclasses import dataclass, field

from ar_relight.capture.probe import MAP_HEIGHT
from ar_relight.core.errors import ParameterError
from ar_relight.core.gloss import SPECULAR
from ar_relight.core.hemisphere import RES
from ar_relight.core.mesh_frame import MeshImport
from ar_relight.core.normal_map import NORMAL_MAP
from ar_relight.core.validate import check_int, check_number
from ar_relight.envmap.parallax import ROOM_RADIUS, check_position
from ar_relight.pipeline.camera_scale import DEFAULT_MODE, parse_mode
from ar_relight.prt.texture import TEXTURE
from ar_relight.relight.bounce import BOUNCES, check_table_albedo
from ar_relight.relight.methods import DEFAULT_METHOD, live_method
from ar_relight.relight.settings import check_fit
from ar_relight.render.renderer import SAMPLES
from ar_relight.tracking.tracker import HOLD_S

# How far from the board (in board diagonals) an object may stand and still be seen with it.
MAX_PLACEMENT_BOARD_DIAGONALS = 1.0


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


@dataclass
class SceneOptions:
    """Object, lighting and rendering settings shared by replay and live.

    ``method`` is a relighting method of :data:`ar_relight.relight.methods.METHODS` that can
    follow a changing light (one that declares it cannot, ``Method.not_live``, is refused,
    saying why); ``method_settings`` its settings by their declared names, checked by the
    method's declaration and completed with its defaults (``grid`` and ``sources`` are the
    paper's two most used, also fields of their own: None, not given). Every other default is
    its owner's declaration (the tracker's ``HOLD_S``, the renderer's ``SAMPLES``, the
    capture's ``MAP_HEIGHT``), and every value is checked here, once, before any set-up: a
    grid that cannot fit in memory too (``check_grid_memory``, at the default transfer
    resolution the object's precompute uses). The placement is checked against the board
    once it is known (:func:`check_placement`).
    """

    grid: int | None = None  # the paper's lighting grid (its method_settings["grid"])
    sources: int | None = None  # the paper's split-off sources
    env_height: int = MAP_HEIGHT  # rows of the captured map (not the lighting's integration)
    repair_maps: bool = False  # a map file's NaN/Inf/negative pixels replaced, not refused
    shadow: bool = True
    hold_s: float = HOLD_S.default
    filter: bool = True
    samples: int = SAMPLES.default
    placement: tuple | None = None  # (x, y) metres, world frame; None: the board's centre
    method: str = DEFAULT_METHOD
    method_settings: dict = field(default_factory=dict)
    bounces: int = BOUNCES.default  # interreflected light (relight.bounce); 0: direct only
    mesh_import: MeshImport = field(default_factory=MeshImport)  # how a mesh file is read
    texture: str = TEXTURE.default  # how a textured mesh's base colour is drawn
    specular: str = SPECULAR.default  # a glossy material's specular term drawn or not
    normal_map: str = NORMAL_MAP.default  # a material's normal texture drawn or not
    # The table's albedo for the bounce: None, estimated from the AR frames; or (3,) in (0, 1]
    table_albedo: object = None
    # Where the probe stands, (x, y, z) metres, world frame: its map is moved from there to
    # the object (envmap.parallax). None: the recording's, else the map is taken as seen
    # from the object.
    probe_at: tuple | None = None
    room_radius: float = ROOM_RADIUS.default
    # The probe → AR camera radiance scale (pipeline.camera_scale): table, grey:R, none or
    # R,G,B (text or a parsed ScaleMode)
    camera_scale: object = DEFAULT_MODE

    def __post_init__(self):
        self._check_method()
        self.bounces = BOUNCES.check(self.bounces)
        self.table_albedo = check_table_albedo(self.table_albedo)
        if self.probe_at is not None:
            self.probe_at = tuple(check_position(self.probe_at, "probe_at").tolist())
        self.room_radius = ROOM_RADIUS.check(self.room_radius)
        self.camera_scale = parse_mode(self.camera_scale, "camera_scale")
        self.hold_s, self.samples = HOLD_S.check(self.hold_s), SAMPLES.check(self.samples)
        self.env_height = check_int(self.env_height, "env_height", 8)
        if self.placement is not None:
            x, y = (check_number(v, "placement") for v in self.placement)
            self.placement = (x, y)
        self.texture = TEXTURE.check(self.texture)
        self.specular = SPECULAR.check(self.specular)
        self.normal_map = NORMAL_MAP.check(self.normal_map)
        if not isinstance(self.mesh_import, MeshImport):
            raise ParameterError("mesh_import", f"must be a MeshImport, got "
                                                f"{self.mesh_import!r}")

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
        check_fit(s, RES.default)  # a grid that cannot fit is refused now, not after the precompute

