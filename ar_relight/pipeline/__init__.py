"""The stages put together: a recorded session replayed (:mod:`.replay`) and the live demo
(:mod:`.live`), both on one scene set-up (:mod:`.session`). With :mod:`ar_relight.cli`, the
only modules that see every stage."""

from ar_relight.pipeline.frame import FrameCompositor, FrameResult, behind_camera
from ar_relight.pipeline.lighting import LightingState, LightingWorker
from ar_relight.pipeline.live import Live, LiveOptions
from ar_relight.pipeline.options import SceneOptions, check_placement
from ar_relight.pipeline.replay import (
    STAGES,
    Replay,
    ReplayOptions,
    ReplayResult,
    write_outputs,
)
from ar_relight.pipeline.session import Session, check_video_size
from ar_relight.pipeline.threads import VIDEO_NICE
from ar_relight.pipeline.virtual_object import MAX_MESH_BOARD_RATIO, VirtualObject, place_mesh

__all__ = [
    "MAX_MESH_BOARD_RATIO",
    "STAGES",
    "VIDEO_NICE",
    "FrameCompositor",
    "FrameResult",
    "LightingState",
    "LightingWorker",
    "Live",
    "LiveOptions",
    "Replay",
    "ReplayOptions",
    "ReplayResult",
    "SceneOptions",
    "Session",
    "VirtualObject",
    "behind_camera",
    "check_placement",
    "check_video_size",
    "place_mesh",
    "write_outputs",
]
