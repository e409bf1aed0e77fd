"""The stages put together: a recorded session replayed (:mod:`.replay`) and the live demo
(:mod:`.live`). With :mod:`ar_relight.cli`, the only modules that see every stage."""

from ar_relight.pipeline.common import (
    MAX_MESH_BOARD_RATIO,
    FrameCompositor,
    FrameResult,
    VirtualObject,
    behind_camera,
    check_video_size,
    place_mesh,
)
from ar_relight.pipeline.lighting import LightingState, LightingWorker
from ar_relight.pipeline.replay import (
    STAGES,
    VIDEO_NICE,
    Replay,
    ReplayOptions,
    ReplayResult,
    write_outputs,
)

__all__ = [
    "MAX_MESH_BOARD_RATIO",
    "STAGES",
    "VIDEO_NICE",
    "FrameCompositor",
    "FrameResult",
    "LightingState",
    "LightingWorker",
    "Replay",
    "ReplayOptions",
    "ReplayResult",
    "VirtualObject",
    "behind_camera",
    "check_video_size",
    "place_mesh",
    "write_outputs",
]
