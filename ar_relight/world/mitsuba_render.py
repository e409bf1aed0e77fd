"""Frames of the table, board, occluder and object, rendered by Mitsuba 3 (``scalar_rgb``).

This is the independent renderer behind the stand-in camera frames: nothing here is shared
with the project's own renderer. Mitsuba renders an ideal pinhole image with square pixels at
``render_scale`` times the output resolution, wide enough to cover the lens; the true lens
distortion and the pixel area integral are applied afterwards by resampling.

Convention
----------
Mitsuba's environment map maps local direction (x, y, z) to u = atan2(x, -z) / 2pi,
v = acos(y) / pi. ``ENV_TO_WORLD`` turns that into this project's equirect convention
(u from atan2(y, x), v from +Z); a test pins it.
"""

import tempfile
from pathlib import Path

import cv2
import numpy as np

from ar_relight.core.errors import ArRelightError
from ar_relight.world.geometry import pixel_rays
from ar_relight.world.tabletop import TABLE_EXTENT_M

ENV_TO_WORLD = [[0, 0, -1, 0], [1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 0, 1]]
SKIN = (0.55, 0.38, 0.3)


def import_mitsuba():
    """Mitsuba 3 with the ``scalar_rgb`` variant, or a clear error saying how to install it."""
    try:
        import mitsuba as mi
    except ImportError:
        raise ArRelightError("rendering the stand-in world needs Mitsuba 3: "
                             "pip install 'ar-relight[truth]'") from None
    mi.set_variant("scalar_rgb")
    return mi


def _write_ply(path, vertices, faces, uv=None):
    """Binary little-endian PLY with optional per-vertex (u, v)."""
    v = np.asarray(vertices, np.float32)
    cols = [v] if uv is None else [v, np.asarray(uv, np.float32)]
    vert = np.ascontiguousarray(np.concatenate(cols, axis=1))
    props = "property float x\nproperty float y\nproperty float z\n"
    if uv is not None:
        props += "property float u\nproperty float v\n"
    header = (f"ply\nformat binary_little_endian 1.0\nelement vertex {len(v)}\n{props}"
              f"element face {len(faces)}\nproperty list uchar int vertex_indices\nend_header\n")
    f = np.asarray(faces, np.int32)
    face = np.empty(len(f), dtype=[("n", "u1"), ("i", "<i4", (3,))])
    face["n"], face["i"] = 3, f
    Path(path).write_bytes(header.encode() + vert.tobytes() + face.tobytes())


class TabletopRenderer:
    """Renders views of the tabletop under one environment map.

    Parameters
    ----------
    env : (H, 2H, 3) float32, scene-linear, world frame.
    board : BoardSpec, lying on the table with its world frame as the world frame.
    config : WorldConfig (albedos, samples, render scale, depth).
    """

    def __init__(self, env, board, config):
        self.mi = import_mitsuba()
        self.config = config
        self._tmp = tempfile.TemporaryDirectory(prefix="ar-relight-world-")
        tmp = Path(self._tmp.name)
        img = board.image(config.board_px_per_m).astype(np.float32) / 255.0
        albedo = config.board_black + (config.board_white - config.board_black) * img
        self._board_bitmap = self.mi.Bitmap(np.repeat(albedo[..., None], 3, axis=2))
        bw, bh = board.size_m
        # Board point (x_b, y_b) is texel (row y_b, col x_b) and world point (x_b, -y_b, 0).
        corners_b = np.array([[0, 0], [bw, 0], [bw, bh], [0, bh]], float)
        verts = np.c_[corners_b[:, 0], -corners_b[:, 1], np.zeros(4)]
        uv = corners_b / [bw, bh]
        self._board_ply = tmp / "board.ply"
        _write_ply(self._board_ply, verts, [[0, 2, 1], [0, 3, 2]], uv)
        self._env_bitmap = self.mi.Bitmap(np.ascontiguousarray(env, np.float32))
        self._object_ply = self._object_bitmap = self._object_gloss = self._object_lobe = None
        self._object_normals = None

    def set_object(self, mesh, translation, lobe=None):
        """Place a mesh (its own frame) at ``translation`` (3,) metres, world frame: a demo
        mesh of one albedo, or one with ``uv`` and a ``texture`` (``core.base_colour``: v up
        the image; Mitsuba's bitmap reads v down it, so v is turned over here), and a
        ``gloss`` (``core.gloss``) where it has one. ``lobe`` ('diffuse' or 'specular') draws
        a glossy material's one lobe alone (its specular 0, or its base colour black), for
        checks of each."""
        self._object_ply = Path(self._tmp.name) / f"{mesh.name}.ply"
        texture = getattr(mesh, "texture", None)
        uv = None if texture is None else np.c_[mesh.uv[:, 0], 1.0 - mesh.uv[:, 1]]
        _write_ply(self._object_ply, np.asarray(mesh.vertices, float) + translation, mesh.faces,
                   uv)
        self._object_albedo = mesh.albedo
        self._object_bitmap = None if texture is None else self.mi.Bitmap(
            np.ascontiguousarray(texture.image, np.float32))
        self._object_gloss = getattr(mesh, "gloss", None)
        nm = getattr(mesh, "normal_map", None) if texture is not None else None
        # Mitsuba's normalmap reads (n + 1) / 2 in its shading frame (s along ∂P/∂u, t =
        # n × s): core.normal_map's frame for UVs laid out u right, v up, seen from outside.
        self._object_normals = None if nm is None else self.mi.Bitmap(np.ascontiguousarray(
            (nm.texture * [nm.scale, nm.scale, 1.0] + 1.0) / 2.0, np.float32))
        self._object_lobe = lobe

    def _scene(self, with_object, occluder, table=True, emitter=True, max_depth=None):
        mi, c = self.mi, self.config
        T = mi.ScalarTransform4f
        depth = c.max_depth if max_depth is None else max_depth
        d = {"type": "scene",
             "integrator": {"type": "path", "max_depth": int(depth), "hide_emitters": False}}
        if emitter:
            d["env"] = {"type": "envmap", "bitmap": self._env_bitmap,
                        "to_world": T(ENV_TO_WORLD)}
        if table:
            (x0, x1), (y0, y1) = TABLE_EXTENT_M
            d["table"] = {"type": "rectangle",
                          "to_world": T().translate([(x0 + x1) / 2, (y0 + y1) / 2, -3e-4])
                          @ T().scale([(x1 - x0) / 2, (y1 - y0) / 2, 1.0]),
                          "bsdf": {"type": "diffuse",
                                   "reflectance": {"type": "rgb", "value": list(c.table_albedo)}}}
            d["board"] = {"type": "ply", "filename": str(self._board_ply),
                          "bsdf": {"type": "diffuse",
                                   "reflectance": {"type": "bitmap", "bitmap": self._board_bitmap,
                                                   "raw": True, "filter_type": "bilinear"}}}
        if occluder is not None:
            centre, half = occluder
            d["occluder"] = {"type": "cube",
                             "to_world": T().translate(list(map(float, centre)))
                             @ T().scale(list(map(float, half))),
                             "bsdf": {"type": "diffuse",
                                      "reflectance": {"type": "rgb", "value": list(SKIN)}}}
        if with_object:
            reflectance = ({"type": "rgb", "value": list(self._object_albedo)}
                           if self._object_bitmap is None else
                           {"type": "bitmap", "bitmap": self._object_bitmap, "raw": True,
                            "filter_type": "bilinear", "wrap_mode": "repeat"})
            d["object"] = {"type": "ply", "filename": str(self._object_ply),
                           "bsdf": self._object_bsdf(reflectance)}
        return mi.load_dict(d)

    def _object_bsdf(self, reflectance):
        """Diffuse, or for a metallic-roughness material Mitsuba's principled BSDF (its
        specular 0.5: F0 0.04, glTF's dielectric) with the material's factors times its
        texture (the texture's UVs turned over as the base colour's); inside Mitsuba's
        ``normalmap`` where the mesh has a normal texture."""
        d = self._material_bsdf(reflectance)
        if self._object_normals is None:
            return d
        return {"type": "normalmap", "bsdf": d, "normalmap": {
            "type": "bitmap", "raw": True, "filter_type": "bilinear", "wrap_mode": "repeat",
            "bitmap": self._object_normals}}

    def _material_bsdf(self, reflectance):
        g = self._object_gloss
        if g is None:
            return {"type": "diffuse", "reflectance": reflectance}

        def channel(k, factor):
            if g.texture is None:
                return float(factor)
            return {"type": "bitmap", "raw": True, "filter_type": "bilinear",
                    "wrap_mode": "repeat", "bitmap": self.mi.Bitmap(np.ascontiguousarray(
                        g.texture[..., k:k + 1] * factor, np.float32))}

        d = {"type": "principled", "base_color": reflectance,
             "roughness": channel(0, g.roughness), "metallic": channel(1, g.metallic)}
        if self._object_lobe == "diffuse":
            d["specular"] = 0.0
        elif self._object_lobe == "specular":
            d["base_color"] = {"type": "rgb", "value": [0.0, 0.0, 0.0]}
        return d

    def render(self, T_cam_world, camera, seed, with_object=False, occluder=None,
               coverage_only=False, crop=None, spp=None, max_depth=None, table=True):
        """Radiance (H, W, 3) float32 of one view through ``camera``'s true lens.

        With ``coverage_only``, renders only the object, returning its pixel coverage in
        [0, 1] as (H, W) float32 (for ground-truth masks). ``crop`` (x, y, w, h) output
        pixels renders only the part of the pinhole image those pixels resample (the result
        is (h, w, ...)); ``spp`` and ``max_depth`` override the config's (2: direct light
        only); ``table=False`` leaves out the table and the board.
        """
        mi, c = self.mi, self.config
        s = c.render_scale
        rays = pixel_rays(camera.K, camera.dist, camera.width, camera.height, s)
        xn, yn = rays[..., 0] / rays[..., 2], rays[..., 1] / rays[..., 2]
        f = max(camera.fx, camera.fy) * s
        half_w = int(np.ceil(f * np.abs(xn).max())) + 2
        half_h = int(np.ceil(f * np.abs(yn).max())) + 2
        # Pinhole render pixel (col, row) has its centre at OpenCV coordinate col (integers).
        map_x = (f * xn + half_w - 0.5).astype(np.float32)
        map_y = (f * yn + half_h - 0.5).astype(np.float32)
        out_w, out_h = camera.width, camera.height
        film = {"type": "hdrfilm", "width": 2 * half_w, "height": 2 * half_h,
                "rfilter": {"type": "box"},
                "pixel_format": "rgba" if coverage_only else "rgb"}
        if crop is not None:
            x0, y0, out_w, out_h = (int(v) for v in crop)
            map_x = map_x[y0 * s:(y0 + out_h) * s, x0 * s:(x0 + out_w) * s]
            map_y = map_y[y0 * s:(y0 + out_h) * s, x0 * s:(x0 + out_w) * s]
            # The film pixels bilinear resampling reads, plus one for safety on each side.
            fx0 = max(int(np.floor(map_x.min())) - 1, 0)
            fy0 = max(int(np.floor(map_y.min())) - 1, 0)
            fx1 = min(int(np.ceil(map_x.max())) + 2, 2 * half_w)
            fy1 = min(int(np.ceil(map_y.max())) + 2, 2 * half_h)
            film.update(crop_offset_x=fx0, crop_offset_y=fy0, crop_width=fx1 - fx0,
                        crop_height=fy1 - fy0)
            map_x, map_y = map_x - fx0, map_y - fy0
        R = T_cam_world[:3, :3]
        eye = -R.T @ T_cam_world[:3, 3]
        sensor = mi.load_dict({
            "type": "perspective", "fov_axis": "x",
            "fov": float(np.degrees(2 * np.arctan(half_w / f))),
            "near_clip": 0.01, "far_clip": 100.0,
            "to_world": mi.ScalarTransform4f().look_at(origin=list(eye),
                                                       target=list(eye + R[2]), up=list(-R[1])),
            "film": film,
            "sampler": {"type": c.sampler, "sample_count": int(spp or c.spp)}})
        if coverage_only:
            scene = self._scene(True, None, table=False, emitter=False)
        else:
            scene = self._scene(with_object, occluder, table=table, max_depth=max_depth)
        img = np.array(mi.render(scene, sensor=sensor, seed=int(seed)), dtype=np.float32)
        if coverage_only:
            img = img[..., 3:4]
        warped = cv2.remap(img, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        warped = warped.reshape(out_h, s, out_w, s, -1).mean(axis=(1, 3))
        return warped[..., 0] if coverage_only else warped

    def close(self):
        self._tmp.cleanup()
