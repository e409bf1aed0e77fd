"""The render stage: the relit object and its shadow plane drawn with OpenGL (moderngl,
offscreen EGL) into a pinhole canvas and warped into the real camera's lens.

Only this stage knows OpenGL's conventions (:mod:`ar_relight.render.projection` says how they
meet the project's). Importing it does not import moderngl: :class:`Renderer` does, when
constructed.
"""

from ar_relight.render.composite import Compositor
from ar_relight.render.distortion import OverlayDistorter
from ar_relight.render.projection import gl_projection, gl_view, ndc_to_pixels, pixels_from_clip
from ar_relight.render.radiometry import CameraRadiometry
from ar_relight.render.renderer import Renderer, RenderOutput

__all__ = [
    "CameraRadiometry",
    "Compositor",
    "OverlayDistorter",
    "RenderOutput",
    "Renderer",
    "gl_projection",
    "gl_view",
    "ndc_to_pixels",
    "pixels_from_clip",
]
