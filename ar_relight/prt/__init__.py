"""Precomputed radiance transfer: mesh loading and repair, Embree visibility, sparse Haar
coefficients and their cache (the hemisphere map, frame(n) and Haar live in ``core``, shared
with the lighting stage)."""

from ar_relight.prt.mesh import PreparedMesh, load_mesh
from ar_relight.prt.precompute import PrecomputeResult, precompute
from ar_relight.prt.sparse import SparseTransfer

__all__ = ["PrecomputeResult", "PreparedMesh", "SparseTransfer", "load_mesh", "precompute"]
