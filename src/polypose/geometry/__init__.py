"""Multi-view geometry: triangulation (and, later, relative pose, similarity alignment, bundle adjustment)."""

from .triangulation import (
    TriangulationOptions,
    TriangulationResult,
    TriangulationStatus,
    triangulate,
    triangulate_rig,
)

__all__ = ["TriangulationOptions", "TriangulationResult", "TriangulationStatus", "triangulate", "triangulate_rig"]
