"""The specular term's mathematics in NumPy: GGX, the split-sum table, the prefiltered map's
exact integral and a pixel's shading — the references of the renderer's GLSL
(:mod:`~ar_relight.render.specular`, ``shaders.MESH_GLOSS_FS``), and the table it uploads.

Convention
----------
glTF 2.0's metallic-roughness BRDF (its specification's appendix B): GGX distribution with
``alpha = roughness ** 2``, the height-correlated Smith visibility, Schlick's Fresnel with
``F0 = mix(0.04, base colour, metallic)``; the diffuse lobe is the base colour times
``1 - metallic``, times ``1 - E`` where ``E = F0 A + B`` is the specular lobe's directional
albedo, so that what is reflected specularly is not reflected diffusely as well.

Image-based lighting by the split sum (Karis 2013): the specular radiance at a pixel is the
map prefiltered along the mirror direction r, ``P(r) = ∫ L(l) D(h) (r·l)+ dl / ∫ D(h) (r·l)+
dl`` with ``h = (r + l) / |r + l|`` (the lobe taken with n = v = r), times ``F0 A + B``, the
table (:func:`brdf_table`) of the lobe's integral over the hemisphere for (n·v, roughness).

Directions are world-frame unit vectors; maps follow :mod:`ar_relight.core.equirect`.
"""

import functools

import numpy as np

from ar_relight.core.equirect import pixel_directions, pixel_solid_angles, sample_bilinear

DIELECTRIC_F0 = 0.04  # glTF's dielectric reflectance at normal incidence (IOR 1.5)
TABLE_SIZE = 32  # the split-sum table's texels along n·v and along roughness
TABLE_SAMPLES = 1024  # GGX samples per texel of the table


def ggx_d(cos_h, alpha):
    """The GGX normal distribution D (1/sr) at ``cos_h`` = n·h, width ``alpha`` > 0."""
    a2 = np.asarray(alpha, np.float64) ** 2
    c = np.clip(cos_h, 0.0, 1.0)
    return np.where(np.asarray(cos_h) > 0, a2 / (np.pi * (c * c * (a2 - 1.0) + 1.0) ** 2), 0.0)


def smith_visibility(n_l, n_v, alpha):
    """The height-correlated Smith visibility ``G / (4 n·l n·v)`` (glTF's V_GGX)."""
    a2 = np.asarray(alpha, np.float64) ** 2
    gv = n_l * np.sqrt(n_v * n_v * (1.0 - a2) + a2)
    gl = n_v * np.sqrt(n_l * n_l * (1.0 - a2) + a2)
    s = gv + gl
    return np.where(s > 0, 0.5 / np.where(s > 0, s, 1.0), 0.0)


def hammersley(n):
    """(n, 2) float64 low-discrepancy points in [0, 1)²: (i / n, the base-2 radical inverse
    of i)."""
    i = np.arange(n, dtype=np.uint32)
    b = i.copy()
    b = ((b << 16) | (b >> 16)) & 0xFFFFFFFF
    b = ((b & 0x55555555) << 1) | ((b & 0xAAAAAAAA) >> 1)
    b = ((b & 0x33333333) << 2) | ((b & 0xCCCCCCCC) >> 2)
    b = ((b & 0x0F0F0F0F) << 4) | ((b & 0xF0F0F0F0) >> 4)
    b = ((b & 0x00FF00FF) << 8) | ((b & 0xFF00FF00) >> 8)
    return np.column_stack([i / n, b.astype(np.float64) / 2.0 ** 32])


def ggx_half_vectors(xi, alpha):
    """(cos θ_h, φ_h) of half vectors drawn with density D(h) (n·h) from points ``xi`` (N, 2)."""
    a2 = float(alpha) ** 2
    cos_h = np.sqrt((1.0 - xi[:, 0]) / (1.0 + (a2 - 1.0) * xi[:, 0]))
    return cos_h, 2.0 * np.pi * xi[:, 1]


@functools.lru_cache(maxsize=4)
def brdf_table(size=TABLE_SIZE, samples=TABLE_SAMPLES):
    """The split-sum table (size, size, 2) float32: ``[j, i] = (A, B)`` at n·v = (i + 0.5) /
    size and roughness = (j + 0.5) / size, so that the lobe's directional albedo is ``F0 A +
    B`` (glTF's lobe, unshadowed, over the hemisphere). Row j is texture row j (t = roughness).

    >>> t = brdf_table(8, 256)
    >>> bool(np.all(t.sum(axis=-1) <= 1.001))  # a lobe reflects at most what comes in
    True
    """
    xi = hammersley(samples)
    out = np.zeros((size, size, 2), np.float32)
    for j in range(size):
        rough = (j + 0.5) / size
        alpha = rough * rough
        cos_h, phi = ggx_half_vectors(xi, alpha)
        sin_h = np.sqrt(np.maximum(0.0, 1.0 - cos_h * cos_h))
        for i in range(size):
            n_v = (i + 0.5) / size
            v = np.array([np.sqrt(1.0 - n_v * n_v), 0.0, n_v])
            h = np.column_stack([sin_h * np.cos(phi), sin_h * np.sin(phi), cos_h])
            v_h = h @ v
            n_l = 2.0 * v_h * cos_h - n_v  # l = 2 (v·h) h − v, its z
            ok = n_l > 0
            g = smith_visibility(np.where(ok, n_l, 0.0), n_v, alpha) * 4.0 * n_l * v_h / cos_h
            g = np.where(ok, g, 0.0)
            fc = (1.0 - v_h) ** 5
            out[j, i] = ((1.0 - fc) * g).mean(), (fc * g).mean()
    return out


def table_lookup(table, n_v, roughness):
    """(A, B) (N, 2) of the table at (n·v, roughness) (N,), bilinear with clamped edges, as
    the renderer samples it."""
    size = table.shape[0]
    x = np.clip(np.asarray(n_v, np.float64) * size - 0.5, 0, size - 1)
    y = np.clip(np.asarray(roughness, np.float64) * size - 0.5, 0, size - 1)
    x0, y0 = np.minimum(np.floor(x).astype(int), size - 2), np.minimum(
        np.floor(y).astype(int), size - 2)
    fx, fy = (x - x0)[:, None], (y - y0)[:, None]
    t = table.astype(np.float64)
    top = t[y0, x0] * (1 - fx) + t[y0, x0 + 1] * fx
    bottom = t[y0 + 1, x0] * (1 - fx) + t[y0 + 1, x0 + 1] * fx
    return top * (1 - fy) + bottom * fy


def prefilter_reference(env, roughness, height):
    """The map prefiltered at ``roughness`` (the module's ``P``), exactly: every pixel of
    ``env`` (H, 2H, 3) weighted, at each pixel centre of a (height, 2 height) map; roughness
    0 is the map itself, sampled bilinearly. (height, 2 height, 3) float64. For small maps
    (the cost is their pixel counts' product)."""
    out_dirs = pixel_directions(height).reshape(-1, 3).astype(np.float64)
    env = np.asarray(env, np.float64)
    if roughness <= 0:
        return sample_bilinear(env, out_dirs).reshape(height, 2 * height, 3)
    alpha = float(roughness) ** 2
    h_in = env.shape[0]
    dirs = pixel_directions(h_in).reshape(-1, 3).astype(np.float64)
    omega = pixel_solid_angles(h_in).reshape(-1)
    rad = env.reshape(-1, 3)
    out = np.zeros((len(out_dirs), 3))
    for a in range(0, len(out_dirs), 256):
        r = out_dirs[a:a + 256]
        cos_l = r @ dirs.T
        half = r[:, None, :] + dirs[None]
        norm = np.linalg.norm(half, axis=-1)
        cos_h = np.einsum("rk,rnk->rn", r, half) / np.maximum(norm, 1e-12)
        w = ggx_d(cos_h, alpha) * np.maximum(cos_l, 0.0) * omega
        out[a:a + 256] = (w @ rad) / w.sum(axis=1, keepdims=True)
    return out.reshape(height, 2 * height, 3)


def source_reflection(normal, view, f0, alpha, sources, visibility=None):
    """(N, 3) float64: what the split-off sources give by glTF's BRDF, each its GGX width²
    widened by its own (``render.specular.source_widths``), times ``visibility`` (N, k) where
    given. ``sources``: (directions (k, 3), power (k, 3) radiance × sr, width² (k,)); normal,
    view (N, 3) unit; f0 (N, 3); alpha (N,)."""
    dirs, power, width2 = (np.asarray(a, np.float64) for a in sources)
    n, v = np.asarray(normal, np.float64), np.asarray(view, np.float64)
    n_v = np.clip(np.einsum("nk,nk->n", n, v), 1e-4, 1.0)[:, None]
    n_l = n @ dirs.T
    h = dirs[None] + v[:, None]
    h /= np.linalg.norm(h, axis=-1, keepdims=True)
    n_h = np.maximum(np.einsum("nk,nsk->ns", n, h), 0.0)
    v_h = np.maximum(np.einsum("nk,nsk->ns", v, h), 0.0)
    a2 = np.asarray(alpha, np.float64)[:, None] ** 2 + width2[None]
    d = a2 / (np.pi * (n_h * n_h * (a2 - 1.0) + 1.0) ** 2)
    ok = n_l > 0
    nl = np.where(ok, n_l, 0.0)
    vis = 0.5 / (nl * np.sqrt(n_v * n_v * (1.0 - a2) + a2) + n_v * np.sqrt(nl * nl * (1.0 - a2)
                                                                          + a2))
    f = np.asarray(f0)[:, None, :] + (1.0 - np.asarray(f0))[:, None, :] * (
        (1.0 - v_h) ** 5)[..., None]
    w = np.where(ok, d * vis * nl, 0.0)
    if visibility is not None:
        w = w * np.asarray(visibility, np.float64)
    return np.einsum("nsc,sc->nc", w[..., None] * f, power)


def shade_reference(light, base, normal, view, metallic, roughness, so, prefiltered, table,
                    sources=None, visibility=None):
    """Outgoing radiance (N, 3) float64 of glossy pixels: the NumPy reference of
    ``shaders.MESH_GLOSS_FS``.

    light : (N, 3), the diffuse light over π a pixel receives (the per-vertex shadowed
        irradiance / π, the bounce included).
    base : (N, 3) linear base colour. normal, view : (N, 3) unit, world frame (view towards
        the eye). metallic, roughness : (N,). so : (N,), the share of the rest's
        reflection seen past the object (``relight.kernels.lobe_kernel``). prefiltered : a
        function of (directions (N, 3), roughness (N,)) giving P (N, 3) of the map's rest.
        table : :func:`brdf_table`.
    sources : the split-off sources (see :func:`source_reflection`) or None; visibility :
        (N, k) each pixel's visibility of each, or None (all seen).
    """
    n = np.asarray(normal, np.float64)
    v = np.asarray(view, np.float64)
    n_v = np.clip(np.einsum("nk,nk->n", n, v), 1e-4, 1.0)
    r = 2.0 * n_v[:, None] * n - v
    metallic, roughness = np.asarray(metallic, np.float64), np.asarray(roughness, np.float64)
    f0 = DIELECTRIC_F0 * (1.0 - metallic[:, None]) + np.asarray(base) * metallic[:, None]
    ab = table_lookup(table, n_v, roughness)
    e = f0 * ab[:, :1] + ab[:, 1:]
    so = np.clip(np.asarray(so, np.float64), 0.0, 1.0)
    diffuse = np.asarray(light) * np.asarray(base) * (1.0 - metallic[:, None]) * (1.0 - e)
    out = diffuse + prefiltered(r, roughness) * e * so[:, None]
    if sources is not None and len(sources[0]):
        out = out + source_reflection(n, v, f0, roughness ** 2, sources, visibility)
    return out
