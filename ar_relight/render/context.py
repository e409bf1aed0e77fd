"""The renderer's OpenGL 3.3 context, offscreen (EGL, ``core.gl``) or on a visible GLFW
window (``Renderer(window=True)``), and the drawing of an image over a framebuffer that
:meth:`~ar_relight.render.renderer.Renderer.show` puts in that window."""

import os

import numpy as np

from ar_relight.core.errors import InputError
from ar_relight.render import shaders


def open_context(window, width, height, mgl):
    """(moderngl context, window): offscreen with window None, or on a visible (width,
    height) window (:func:`open_window`) when ``window`` is true; ``mgl`` is the moderngl
    module. A context that cannot be had is an ``InputError``."""
    if window:
        return open_window(width, height, mgl)
    from ar_relight.core.gl import GLUnavailable, create_context

    try:
        return create_context(330, compute=False), None
    except GLUnavailable as e:  # the driver's own words are the useful part
        raise InputError("renderer", f"cannot create an offscreen EGL OpenGL 3.3 "
                                     f"context: {e.reason}") from None


def open_window(width, height, mgl):
    """A visible (width, height) window: (moderngl context, (glfw, window)); ``mgl`` is the
    moderngl module. No display, no glfw or no usable context is an ``InputError``
    (``window``)."""
    if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        raise InputError("window", "no display (DISPLAY and WAYLAND_DISPLAY are unset); "
                                   "render offscreen with window=False")
    try:
        import glfw
    except ImportError:
        raise InputError("window", "no display support: a visible window needs the glfw "
                                   "package; render offscreen with window=False") from None
    if not glfw.init():
        raise InputError("window", "no display: GLFW could not be initialised")
    glfw.window_hint(glfw.CONTEXT_VERSION_MAJOR, 3)
    glfw.window_hint(glfw.CONTEXT_VERSION_MINOR, 3)
    glfw.window_hint(glfw.OPENGL_PROFILE, glfw.OPENGL_CORE_PROFILE)
    glfw.window_hint(glfw.OPENGL_FORWARD_COMPAT, True)
    win = glfw.create_window(width, height, "ar-relight", None, None)
    if not win:
        glfw.terminate()
        raise InputError("window", "no display: GLFW could not create an OpenGL 3.3 window")
    glfw.make_context_current(win)
    try:
        ctx = mgl.create_context(require=330)
    except Exception as e:
        glfw.destroy_window(win)
        glfw.terminate()
        raise InputError("window", f"no display: the window's OpenGL context cannot be "
                                   f"used: {e}") from None
    return ctx, (glfw, win)


def close_window(window):
    """Destroy the (glfw, window) of :func:`open_window`."""
    glfw, win = window
    glfw.destroy_window(win)
    glfw.terminate()


class ImageDrawer:
    """Draws an image over a whole framebuffer, upright, with one texture kept for the last
    size and format (its GL objects are made on first use, in ``ctx``)."""

    def __init__(self, ctx, mgl):
        self.ctx, self.mgl, self._tex = ctx, mgl, None

    def draw(self, fbo, image):
        """Draw ``image`` (H, W, 3|4) uint8 or float32, row 0 at the top, over ``fbo`` (call
        with the context current)."""
        image = np.asarray(image)
        if image.ndim != 3 or image.shape[2] not in (3, 4) or image.dtype not in (
                np.uint8, np.float32):
            raise InputError("image", f"expected (H, W, 3|4) uint8 or float32, got "
                                      f"{tuple(image.shape)} {image.dtype}")
        h, w, c = image.shape
        dtype = "f1" if image.dtype == np.uint8 else "f4"
        key = (w, h, c, dtype)
        if self._tex is None or self._tex[0] != key:
            if self._tex is not None:
                for o in self._tex[1:]:
                    o.release()
            prog = self.ctx.program(vertex_shader=shaders.IMAGE_VS,
                                    fragment_shader=shaders.IMAGE_FS)
            tex = self.ctx.texture((w, h), c, dtype=dtype)
            tex.filter = (self.mgl.LINEAR, self.mgl.LINEAR)
            self._tex = (key, tex, self.ctx.vertex_array(prog, []), prog)
        _, tex, vao, prog = self._tex
        tex.write(np.ascontiguousarray(image).tobytes())
        fbo.use()
        fbo.viewport = (0, 0, *fbo.size)
        prog["u_size"].value = tuple(float(s) for s in fbo.size)
        tex.use(location=0)
        self.ctx.enable_only(self.mgl.NOTHING)
        vao.render(self.mgl.TRIANGLES, vertices=3)

    def release(self):
        """Free the texture, vertex array and program (call with the context current)."""
        if self._tex is not None:
            for o in self._tex[1:]:
                o.release()
        self._tex = None
