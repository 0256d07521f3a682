"""2D person detection: the embedded multi-person BlazePose (LiteRT) and its model cache."""

from .blazepose import BlazePoseOptions, BlazePoseTracker
from .run import CameraDetections, SessionDetections, detect_camera, detect_session

__all__ = ["BlazePoseOptions", "BlazePoseTracker", "CameraDetections", "SessionDetections", "detect_camera",
           "detect_session"]
