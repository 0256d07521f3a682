"""Readers and writers: calibrations, detections. The only package (with cli and app) that touches files."""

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
    Detections2D,
    JointCandidates,
    candidates_to_detections,
    group_people,
    read_openpose_cameras,
    read_openpose_folder,
    read_shelf_candidates,
    write_openpose_folder,
)

__all__ = [
    "FORMATS",
    "Detections2D",
    "JointCandidates",
    "candidates_to_detections",
    "detect_calibration_format",
    "group_people",
    "read_calibration",
    "read_openpose_cameras",
    "read_openpose_folder",
    "read_panoptic_calibration",
    "read_qualisys_calibration",
    "read_shelf_calibration",
    "read_shelf_candidates",
    "read_toml_calibration",
    "read_voxelpose_calibration",
    "write_openpose_folder",
    "write_toml_calibration",
]
