"""Standalone (headless EGL) OpenGL contexts of a required version, and why one cannot be had.

A context comes from moderngl through EGL, without a display, as the renderer's does
(:mod:`ar_relight.render.renderer`); moderngl and its EGL loader are imported only here, when a
context is asked for. EGL is asked for the required version itself, so a driver that offers
less refuses the context (Mesa's llvmpipe, for one, offers 4.5 and refuses 4.6).

Threads
-------
A context is current on at most one thread at a time. :func:`create_context` returns one
current on no thread: use it inside ``with ctx:``, which makes it current on the calling
thread and releases it on leaving, so it can move between threads (one at a time; the block
is not reentrant: glcontext saves a single previous context).
"""

import numpy as np

from ar_relight.core.errors import one_line
from ar_relight.core.validate import check_int

# Compute shaders and shader storage buffers are core from OpenGL 4.3.
COMPUTE_VERSION = 430

# The smallest compute shader that proves dispatch, storage buffers and read-back work.
_PROBE_CS = """
#version 430
layout(local_size_x = 64) in;
// binding 0: float[64], out: element i = i
layout(std430, binding = 0) writeonly buffer Out { float x[]; };
void main() { x[gl_GlobalInvocationID.x] = float(gl_GlobalInvocationID.x); }
"""


class GLUnavailable(Exception):
    """No usable OpenGL context: ``reason`` is one line saying why, for the one log line of a
    fallback to the CPU. Not a user error: the caller is expected to fall back."""

    def __init__(self, reason):
        super().__init__(reason)
        self.reason = reason


def _version_text(code):
    return f"{code // 100}.{code % 100 // 10}"


def _check_require(require, compute):
    lo = COMPUTE_VERSION if compute else 330
    return check_int(require, "require", lo, 460)


def _probe_compute(ctx):
    """Run :data:`_PROBE_CS` on ``ctx`` (current) and check what it wrote; raise on any fault."""
    prog = ctx.compute_shader(_PROBE_CS)
    buf = ctx.buffer(reserve=64 * 4)
    try:
        buf.bind_to_storage_buffer(0)
        prog.run(1)
        ctx.memory_barrier()
        got = np.frombuffer(buf.read(), np.float32)
        err = ctx.error
        if err != "GL_NO_ERROR":
            raise RuntimeError(f"{err} after a compute dispatch")
        if not np.array_equal(got, np.arange(64, dtype=np.float32)):
            raise RuntimeError("a compute dispatch wrote wrong values")
    finally:
        buf.release()
        prog.release()


def create_context(require=COMPUTE_VERSION, compute=True):
    """A standalone EGL ``moderngl.Context`` of OpenGL >= ``require`` (a version code: 430 is
    4.3), current on no thread (see the module's Threads).

    ``compute``: also compile and run a small compute shader on it, so a context returned can
    run them (``require`` must then be >= 430).

    Raises
    ------
    ParameterError
        ``require`` outside 330..460 (430..460 with ``compute``).
    GLUnavailable
        No such context: moderngl missing, no EGL, the driver refusing the version, or
        compute shaders failing; ``reason`` quotes the driver's own words.
    """
    require = _check_require(require, compute)
    want = f"OpenGL {_version_text(require)}"
    try:
        import moderngl
    except ImportError as e:
        raise GLUnavailable(f"no {want} context: moderngl cannot be imported "
                            f"({one_line(e, limit=200)})") from None
    try:
        ctx = moderngl.create_context(standalone=True, backend="egl", require=require)
    except Exception as e:  # glcontext and moderngl raise bare Exceptions; their text helps
        raise GLUnavailable(f"no offscreen EGL {want} context: {one_line(e, limit=200)}") from None
    renderer = "?"
    try:
        with ctx:  # current here for the checks; released on leaving (module's Threads)
            renderer = describe(ctx)
            if compute:
                _probe_compute(ctx)
    except Exception as e:
        ctx.release()
        raise GLUnavailable(f"the EGL {want} context ({renderer}) cannot run compute "
                            f"shaders: {one_line(e, limit=200)}") from None
    return ctx


def describe(ctx):
    """``'RENDERER, OpenGL VERSION'`` of a context; call it with the context current."""
    return f"{ctx.info['GL_RENDERER']}, OpenGL {ctx.info['GL_VERSION']}"


def gl_compute_available(require=COMPUTE_VERSION):
    """(True, the renderer and version) when an offscreen context of OpenGL >= ``require``
    running compute shaders can be had here, else (False, one line saying why). Makes and
    releases a context (tens of milliseconds). A ``require`` outside 430..460 is a
    :class:`~ar_relight.core.errors.ParameterError`, not a reason."""
    try:
        ctx = create_context(require, compute=True)
    except GLUnavailable as e:
        return False, e.reason
    try:
        with ctx:
            return True, describe(ctx)
    finally:
        ctx.release()
