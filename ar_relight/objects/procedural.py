"""Procedural demo meshes, sized like the paper's table (~500, ~16,000, ~20,000 vertices).

Convention
----------
Metres, world frame (Z up). Each object rests on the plane z = 0 (its lowest vertex is at
z = 0) and is centred on the Z axis in x and y, so placing it on the board is a translation.
Faces are counter-clockwise seen from outside (outward normals).
"""

from dataclasses import dataclass

import numpy as np

from ar_relight.core.errors import InputError


@dataclass(frozen=True)
class DemoMesh:
    """vertices (N, 3) float32 metres; faces (M, 3) int32; albedo: RGB diffuse reflectance."""

    name: str
    vertices: np.ndarray
    faces: np.ndarray
    albedo: tuple = (0.6, 0.6, 0.6)

    def __post_init__(self):
        object.__setattr__(self, "vertices", np.ascontiguousarray(self.vertices, np.float32))
        object.__setattr__(self, "faces", np.ascontiguousarray(self.faces, np.int32))

    def to_trimesh(self):
        import trimesh

        return trimesh.Trimesh(self.vertices, self.faces, process=False)


def _grid_faces(n_u, n_v, wrap_u, wrap_v):
    """Quad-grid triangles over an (n_u, n_v) vertex grid, index = i * n_v + j."""
    iu = np.arange(n_u if wrap_u else n_u - 1)
    iv = np.arange(n_v if wrap_v else n_v - 1)
    i, j = np.meshgrid(iu, iv, indexing="ij")
    i1, j1 = (i + 1) % n_u, (j + 1) % n_v
    a, b, c, d = i * n_v + j, i1 * n_v + j, i1 * n_v + j1, i * n_v + j1
    return np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3),
                           np.stack([a, c, d], -1).reshape(-1, 3)]).astype(np.int32)


def _signed_volume(v, f):
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    return float(np.einsum("ij,ij->", a, np.cross(b, c))) / 6.0


def _outward(v, f):
    """Faces reordered, if needed, so that the part's normals point outwards."""
    return f if _signed_volume(v, f) > 0 else np.ascontiguousarray(f[:, ::-1])


def _rest_on_plane(v):
    v = v - np.array([v[:, 0].mean(), v[:, 1].mean(), v[:, 2].min()])
    return v.astype(np.float32)


def _tube(curve, radius, n_radial):
    """Closed tube around a closed curve (n, 3), with a rotation-minimising frame."""
    n = len(curve)
    t = np.roll(curve, -1, 0) - np.roll(curve, 1, 0)
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    normal = np.cross(t[0], [0.0, 0.0, 1.0] if abs(t[0, 2]) < 0.9 else [1.0, 0.0, 0.0])
    normals = np.empty_like(curve)
    normals[0] = normal / np.linalg.norm(normal)
    for k in range(1, n):  # double-reflection transport (Wang et al. 2008)
        v1 = curve[k] - curve[k - 1]
        c1 = v1 @ v1
        r_l = normals[k - 1] - (2 / c1) * (v1 @ normals[k - 1]) * v1
        t_l = t[k - 1] - (2 / c1) * (v1 @ t[k - 1]) * v1
        v2 = t[k] - t_l
        c2 = v2 @ v2
        r = r_l - (2 / c2) * (v2 @ r_l) * v2 if c2 > 1e-20 else r_l
        normals[k] = r / np.linalg.norm(r)
    binormals = np.cross(t, normals)
    # Spread the closing twist evenly so the seam matches up.
    twist = np.arctan2(binormals[-1] @ normals[0], normals[-1] @ normals[0])
    ang = -twist * np.arange(n) / n
    n_rot = np.cos(ang)[:, None] * normals + np.sin(ang)[:, None] * binormals
    b_rot = np.cross(t, n_rot)
    phi = 2 * np.pi * np.arange(n_radial) / n_radial
    ring = np.cos(phi)[None, :, None] * n_rot[:, None] + np.sin(phi)[None, :, None] * b_rot[:, None]
    verts = (curve[:, None, :] + radius * ring).reshape(-1, 3)
    return verts, _grid_faces(n, n_radial, True, True)


def torus_knot(n_tubular=625, n_radial=32, p=2, q=3, size_m=0.12, tube_ratio=0.14):
    """A (p, q) torus knot tube: n_tubular * n_radial vertices (20,000 by default)."""
    s = np.arange(n_tubular) / n_tubular * 2 * np.pi
    r = 2 + np.cos(q * s)
    curve = np.stack([r * np.cos(p * s), r * np.sin(p * s), np.sin(q * s)], -1)
    curve *= size_m / 6.0
    verts, faces = _tube(curve, tube_ratio * size_m / 2, n_radial)
    return DemoMesh("torus_knot", _rest_on_plane(verts), _outward(verts, faces),
                    (0.7, 0.55, 0.35))


def cup(n_theta=160, n_profile=81, n_handle=100, n_handle_radial=32, height_m=0.09,
        radius_m=0.04, wall_m=0.005):
    """A cup with a handle: a revolved, thick-walled profile plus a half-torus handle."""
    # Profile from the outer bottom centre, out and up the outer wall, over the rim, down the
    # inner wall to the inner bottom centre: (radius, z) pairs.
    k = n_profile
    n_bottom, n_rim = k // 8, k // 8
    n_wall = (k - 2 * n_bottom - n_rim) // 2
    n_in_bottom = k - 2 * n_wall - n_bottom - n_rim
    r_out, r_in = radius_m, radius_m - wall_m
    seg = [
        np.stack([np.linspace(0.0, r_out * 0.95, n_bottom, endpoint=False),
                  np.zeros(n_bottom)], -1),
        np.stack([r_out * (0.95 + 0.05 * np.sin(np.linspace(0, np.pi / 2, n_wall,
                                                            endpoint=False))),
                  np.linspace(0.0, height_m, n_wall, endpoint=False)], -1),
        np.stack([(r_out + r_in) / 2 + wall_m / 2 * np.cos(np.linspace(0, np.pi, n_rim,
                                                                       endpoint=False)),
                  height_m + wall_m / 2 * np.sin(np.linspace(0, np.pi, n_rim, endpoint=False))],
                 -1),
        np.stack([np.full(n_wall, r_in), np.linspace(height_m, wall_m, n_wall,
                                                     endpoint=False)], -1),
        np.stack([np.linspace(r_in, 0.0, n_in_bottom), np.full(n_in_bottom, wall_m)], -1),
    ]
    # The profile's ends stop short of the axis; a fan to one pole vertex closes each end.
    prof = np.concatenate(seg)[1:-1]
    th = 2 * np.pi * np.arange(n_theta) / n_theta
    body = np.stack([prof[None, :, 0] * np.cos(th)[:, None], prof[None, :, 0] * np.sin(th)[:, None],
                     np.broadcast_to(prof[None, :, 1], (n_theta, len(prof)))], -1).reshape(-1, 3)
    n_p = len(prof)
    ring = np.arange(n_theta)
    poles = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, wall_m]])
    fans = [np.stack([np.full(n_theta, n_theta * n_p), ((ring + 1) % n_theta) * n_p,
                      ring * n_p], -1),
            np.stack([np.full(n_theta, n_theta * n_p + 1), ring * n_p + n_p - 1,
                      ((ring + 1) % n_theta) * n_p + n_p - 1], -1)]
    body = np.concatenate([body, poles])
    body_faces = np.concatenate([_grid_faces(n_theta, n_p, True, False), *fans])
    body_faces = _outward(body, body_faces)
    # Handle: half a torus in the x-z plane on the +x side, ends buried in the wall.
    a = np.linspace(-np.pi / 2 - 0.25, np.pi / 2 + 0.25, n_handle)
    rc, rt = 0.028, 0.006
    centre = np.stack([r_out - 0.004 + rc * np.cos(a), np.zeros_like(a),
                       height_m * 0.5 + rc * np.sin(a)], -1)
    tang = np.stack([-np.sin(a), np.zeros_like(a), np.cos(a)], -1)
    nrm = np.stack([np.cos(a), np.zeros_like(a), np.sin(a)], -1)
    bin_ = np.cross(tang, nrm)
    phi = 2 * np.pi * np.arange(n_handle_radial) / n_handle_radial
    ring = np.cos(phi)[None, :, None] * nrm[:, None] + np.sin(phi)[None, :, None] * bin_[:, None]
    handle = (centre[:, None] + rt * ring).reshape(-1, 3)
    handle_faces = _grid_faces(n_handle, n_handle_radial, False, True)
    # Open tube: orient it by a closed copy (ends capped at their centres).
    capped = np.concatenate([handle, centre[[0, -1]]])
    r = np.arange(n_handle_radial)
    k = n_handle_radial
    caps = np.concatenate([np.stack([np.full(k, len(handle)), (r + 1) % k, r], -1),
                           np.stack([np.full(k, len(handle) + 1), (n_handle - 1) * k + r,
                                     (n_handle - 1) * k + (r + 1) % k], -1)])
    if _signed_volume(capped, np.concatenate([handle_faces, caps])) < 0:
        handle_faces = np.ascontiguousarray(handle_faces[:, ::-1])
    handle_faces = handle_faces + len(body)
    verts = np.concatenate([body, handle])
    return DemoMesh("cup", _rest_on_plane(verts), np.concatenate([body_faces, handle_faces]),
                    (0.8, 0.8, 0.78))


def sphere_cluster():
    """Three touching icospheres and a small one in their crevice: 528 vertices."""
    import trimesh

    parts = [((0.0, 0.0, 0.035), 0.035, 2), ((0.055, 0.02, 0.025), 0.025, 2),
             ((-0.02, 0.05, 0.022), 0.022, 2), ((0.025, 0.038, 0.058), 0.014, 1)]
    verts, faces, offset = [], [], 0
    for centre, radius, sub in parts:
        s = trimesh.creation.icosphere(subdivisions=sub, radius=radius)
        verts.append(np.asarray(s.vertices) + centre)
        faces.append(np.asarray(s.faces) + offset)
        offset += len(s.vertices)
    return DemoMesh("sphere_cluster", _rest_on_plane(np.concatenate(verts)),
                    np.concatenate(faces).astype(np.int32), (0.55, 0.6, 0.7))


DEMO_OBJECTS = {"sphere_cluster": sphere_cluster, "cup": cup, "torus_knot": torus_knot}


def demo_object(name):
    """The demo object called ``name``; the error lists the valid names."""
    try:
        return DEMO_OBJECTS[name]()
    except KeyError:
        raise InputError("object", f"unknown demo object {name!r}; valid names: "
                                   f"{', '.join(DEMO_OBJECTS)}") from None
