"""The lighting stage: per-normal hemisphere lighting (64 x 64 octahedral, cosine- and
solid-angle-weighted, energy-conserving), 2D Haar, on a G x G grid of normals."""

from ar_relight.lighting.grid import (
    DEFAULT_ENV_HEIGHT,
    DEFAULT_GRID,
    DEFAULT_RES,
    DEFAULT_SUBSAMPLES,
    ENV_HEIGHT,
    GRID,
    KEEP,
    SUBSAMPLES,
    Lighting,
    LightingGrid,
    build_footprints,
    check_grid_memory,
)
from ar_relight.lighting.prepare import PreparedMap, prepare_map
from ar_relight.lighting.sources import DEFAULT_SOURCES, SOURCES

__all__ = ["DEFAULT_ENV_HEIGHT", "DEFAULT_GRID", "DEFAULT_RES", "DEFAULT_SOURCES",
           "DEFAULT_SUBSAMPLES", "ENV_HEIGHT", "GRID", "KEEP", "SOURCES", "SUBSAMPLES",
           "Lighting", "LightingGrid", "PreparedMap", "build_footprints", "check_grid_memory",
           "prepare_map"]
