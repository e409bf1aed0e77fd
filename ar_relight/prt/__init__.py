"""Precomputed radiance transfer: octahedral hemisphere map, local frames, 2D Haar, Embree
visibility, sparse coefficients and their cache."""

from ar_relight.prt.frame import frame
from ar_relight.prt.haar import haar2d, ihaar2d
from ar_relight.prt.hemisphere import texel_directions, texel_solid_angles
from ar_relight.prt.mesh import PreparedMesh, load_mesh
from ar_relight.prt.precompute import PrecomputeResult, precompute
from ar_relight.prt.sparse import SparseTransfer

__all__ = ["PrecomputeResult", "PreparedMesh", "SparseTransfer", "frame", "haar2d", "ihaar2d",
           "load_mesh", "precompute", "texel_directions", "texel_solid_angles"]
