"""What the world places and what its probe sees: the object (a demo object or a mesh file)
and the probe's own view of the room and the table, written as truth."""

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ar_relight.core.base_colour import BaseColour
from ar_relight.core.equirect import to_file
from ar_relight.core.errors import InputError
from ar_relight.core.gloss import Gloss
from ar_relight.core.imageio import write_exr
from ar_relight.core.mesh_frame import apply, format_of
from ar_relight.core.normal_map import NormalMap
from ar_relight.objects import DemoMesh, demo_object


def world_object(config):
    """The object the world places: its demo object, or ``object_mesh`` brought into the
    table's frame as the pipeline brings it (``config.mesh_import``, ``core.mesh_frame``:
    its origin is where it is placed), with ``object_albedo`` when given."""
    if config.object_mesh is None:
        mesh = demo_object(config.object_name)
    else:
        import trimesh

        try:
            tm = trimesh.load(config.object_mesh, force="mesh", process=False)
        except Exception as e:  # trimesh raises many kinds on a broken file
            raise InputError(config.object_mesh, f"not a mesh trimesh can read: {e}") from None
        if len(tm.faces) == 0:
            raise InputError(config.object_mesh, "has no faces")
        v = np.asarray(tm.vertices, np.float64)
        v = apply(config.mesh_import.matrix(v, format_of(config.object_mesh)), v)
        visual = getattr(tm, "visual", None)
        uv = getattr(visual, "uv", None)
        texture = None  # the base colour texture, as the pipeline reads it
        if config.object_albedo is None and getattr(visual, "kind", None) == "texture" and \
                uv is not None:
            texture = BaseColour.from_material(getattr(visual, "material", None))
        gloss = Gloss.from_material(getattr(visual, "material", None))
        normal_map = None if texture is None else NormalMap.from_material(
            getattr(visual, "material", None))
        mesh = WorldMesh(Path(config.object_mesh).stem, v, tm.faces, (0.7, 0.7, 0.7),
                         None if texture is None else np.asarray(uv, np.float64), texture,
                         gloss, normal_map)
    if config.object_albedo is not None:
        mesh = DemoMesh(mesh.name, mesh.vertices, mesh.faces, tuple(config.object_albedo))
    return mesh


@dataclass(frozen=True)
class WorldMesh(DemoMesh):
    """A mesh file as the world places it: a :class:`DemoMesh` with, for a textured file, its
    UVs (V, 2) (``core.base_colour``'s convention) and :class:`BaseColour` (None: the
    constant ``albedo``), its metallic-roughness material (:class:`Gloss`, None: diffuse)
    and its normal texture (:class:`NormalMap`, None: none; read through the same UVs)."""

    uv: np.ndarray | None = None
    texture: BaseColour | None = None
    gloss: Gloss | None = None
    normal_map: NormalMap | None = None


def write_probe_views(config, w, truth_dir):
    """``env_STATE_probe_view.exr``: the map the probe sees from where it stands, the room
    and, below it, the table and board (``TableTop.view_map``), in true radiance: what its
    captures are measured against (in its own units, times its gain and white balance).
    Returns the file names by state, or {} where the probe stands on the table (z = 0: it
    sees no table)."""
    if config.probe_at is None or config.probe_at[2] <= 0:
        return {}
    names = {}
    for s, env, table in zip(w["states"], w["probe_envs"], w["tables"], strict=True):
        names[s.name] = f"env_{s.name}_probe_view.exr"
        write_exr(Path(truth_dir) / names[s.name], to_file(table.view_map(env, config.probe_at)),
                  half=True)
    return names
