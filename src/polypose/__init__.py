"""polypose: the 3D poses of every person in a scene, from cameras."""

from importlib.metadata import PackageNotFoundError, version

from .camera import Camera, Rig, WeakPerspectiveCamera, look_at
from .errors import CalibrationError, FileFormatError, MissingInputError, PolyposeError
from .geometry import (
    TriangulationOptions,
    TriangulationResult,
    TriangulationStatus,
    triangulate,
    triangulate_rig,
)
from .reconstruction import JointStatus, Reconstruction
from .skeleton import SKELETONS, Skeleton, convert_joints, get_skeleton

try:
    __version__ = version("polypose")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0+unknown"

__all__ = [
    "SKELETONS",
    "CalibrationError",
    "Camera",
    "FileFormatError",
    "JointStatus",
    "MissingInputError",
    "PolyposeError",
    "Reconstruction",
    "Rig",
    "Skeleton",
    "TriangulationOptions",
    "TriangulationResult",
    "TriangulationStatus",
    "WeakPerspectiveCamera",
    "__version__",
    "convert_joints",
    "get_skeleton",
    "look_at",
    "triangulate",
    "triangulate_rig",
]
