"""Readers and writers: calibrations, detections, reconstructions, videos and sessions, the detection cache.

The only package (with cli, viz and app) that touches files.
"""

from .calibration import (
    FORMATS,
    detect_calibration_format,
    read_calibration,
    read_panoptic_calibration,
    read_qualisys_calibration,
    read_shelf_calibration,
    read_toml_calibration,
    read_voxelpose_calibration,
    write_toml_calibration,
)
from .detections import (
    JointCandidates,
    read_openpose_cameras,
    read_openpose_folder,
    read_shelf_candidates,
    write_openpose_folder,
)
from .reconstruction import read_reconstruction, write_reconstruction
from .video import FrameRange, Session, open_session, open_source

__all__ = [
    "FORMATS",
    "FrameRange",
    "JointCandidates",
    "Session",
    "detect_calibration_format",
    "open_session",
    "open_source",
    "read_calibration",
    "read_openpose_cameras",
    "read_openpose_folder",
    "read_panoptic_calibration",
    "read_qualisys_calibration",
    "read_reconstruction",
    "read_shelf_calibration",
    "read_shelf_candidates",
    "read_toml_calibration",
    "read_voxelpose_calibration",
    "write_openpose_folder",
    "write_reconstruction",
    "write_toml_calibration",
]
