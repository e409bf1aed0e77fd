"""Demo objects the project owns: procedural meshes with real self-occlusion."""

from ar_relight.objects.procedural import (
    DEMO_OBJECTS,
    DemoMesh,
    cup,
    demo_object,
    sphere_cluster,
    torus_knot,
)

__all__ = ["DEMO_OBJECTS", "DemoMesh", "cup", "demo_object", "sphere_cluster", "torus_knot"]
