"""Rigs for simulated scenes: the real dome, Shelf, Campus and Pose2Sim rigs, synthetic domes and rings, a drone loop.

A ``SimRig`` is a ``Rig`` plus where people may stand in it: the floor height and the region of the floor the
cameras share. For the real rigs the region comes from their ground truth (Shelf's actors stay in
x ∈ [-0.3, 1.5], y ∈ [-0.8, 0.35] m; Panoptic band1's within 1.3 m of the dome centre); for the others it is the
point nearest to every optical axis.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..camera import Camera, Rig, look_at
from ..conventions import FloatArray
from ..errors import MissingInputError


@dataclass(frozen=True, eq=False)
class SimRig:
    """A rig and the floor region people may stand in.

    Attributes
    ----------
    name : str
    rig : Rig
    centre_xy_m : (2,) m
        Centre of the region.
    half_extent_m : (2,) m
        Half sides of the rectangular region, along world x and y.
    floor_z_m : float
        Floor height (world z up).
    """

    name: str
    rig: Rig
    centre_xy_m: FloatArray
    half_extent_m: FloatArray
    floor_z_m: float = 0.0


def axes_meeting_point(rig: Rig) -> FloatArray:
    """(3,) m: the point with the least squared distance to every camera's optical axis."""
    A, b = np.zeros((3, 3)), np.zeros(3)
    for cam in rig:
        d = cam.optical_axis_world
        M = np.eye(3) - np.outer(d, d)
        A += M
        b += M @ cam.center_world
    return np.asarray(np.linalg.solve(A, b), dtype=np.float64)


def _region_from_axes(name: str, rig: Rig, half_extent_m: float, floor_z_m: float = 0.0) -> SimRig:
    c = axes_meeting_point(rig)
    return SimRig(name, rig, c[:2], np.full(2, half_extent_m), floor_z_m)


def panoptic_dome(calibration: str | Path, camera_type: str = "hd") -> SimRig:
    """The CMU Panoptic dome from ``calibration_160906.json`` (31 HD, 479 VGA, or "all" of both)."""
    from ..io.calibration import read_panoptic_calibration

    if camera_type == "all":
        rig = Rig(read_panoptic_calibration(calibration, "hd").cameras
                  + read_panoptic_calibration(calibration, "vga").cameras)
    else:
        rig = read_panoptic_calibration(calibration, camera_type)
    return SimRig(f"panoptic-{camera_type}", rig, np.zeros(2), np.full(2, 1.3), 0.0)


def shelf(calibration: str | Path) -> SimRig:
    """The Shelf rig (5 cameras) and its actors' floor region; its ground truth's ankles put the floor at -0.1 m."""
    from ..io.calibration import read_calibration

    return SimRig("shelf", read_calibration(calibration), np.array([0.6, -0.23]), np.array([0.9, 0.6]), -0.1)


def campus(calibration: str | Path) -> SimRig:
    """The Campus rig (3 cameras, 360x288) with the region its optical axes meet in."""
    from ..io.calibration import read_calibration

    return _region_from_axes("campus", read_calibration(calibration), 2.0)


def pose2sim_demo(demo: str = "Demo_MultiPerson") -> SimRig:
    """The Pose2Sim demo's 4 Qualisys-calibrated cameras (fetched from the pose2sim wheel)."""
    from ..datasets.pose2sim_demo import demo_calibration
    from ..io.calibration import read_calibration

    return _region_from_axes("pose2sim", read_calibration(demo_calibration(demo)), 1.0)


def synthetic_dome(n_cameras: int = 31, radius_m: float = 4.5, image_size: tuple[int, int] = (1920, 1080),
                   focal_px: float = 1400.0) -> Rig:
    """A Panoptic-like dome: cameras spread over a hemisphere band (elevation 5-50°) looking at (0, 0, 1)."""
    golden = np.pi * (3.0 - np.sqrt(5.0))
    elev = np.deg2rad(5.0 + 45.0 * (np.arange(n_cameras) + 0.5) / n_cameras)
    azim = np.arange(n_cameras) * golden
    centers = radius_m * np.stack([np.cos(elev) * np.cos(azim), np.cos(elev) * np.sin(azim), np.sin(elev)], -1)
    centers[:, 2] += 1.0
    names = [f"{i // 31:02d}_{i % 31:02d}" for i in range(n_cameras)]
    return _looking_at(names, centers, np.array([0.0, 0.0, 1.0]), image_size, focal_px)


def ring(n_cameras: int = 8, radius_m: float = 4.0, height_m: float = 2.0,
         image_size: tuple[int, int] = (1920, 1080), focal_px: float = 1400.0) -> Rig:
    """Cameras evenly on a horizontal circle, looking at (0, 0, 1)."""
    a = 2 * np.pi * np.arange(n_cameras) / n_cameras
    centers = np.stack([radius_m * np.cos(a), radius_m * np.sin(a), np.full(n_cameras, height_m)], -1)
    return _looking_at([f"ring{i:02d}" for i in range(n_cameras)], centers, np.array([0.0, 0.0, 1.0]),
                       image_size, focal_px)


def drone_path(n_viewpoints: int = 72, radius_m: float = 5.0, height_m: float = 3.0,
               centre_m: tuple[float, float, float] = (0.0, 0.0, 1.0), image_size: tuple[int, int] = (1280, 720),
               hfov_deg: float = 70.0, laps: float = 1.0) -> Rig:
    """Viewpoints of one camera flying a loop around the people, always looking at ``centre_m``.

    Parameters
    ----------
    n_viewpoints : int
        Samples along the loop (viewpoint k is the camera at fraction k / n of the loop).
    radius_m, height_m : float
        Loop radius around the centre and flying height above the floor.
    centre_m : (3,) m
        The point the camera looks at.
    image_size : (w, h) px
    hfov_deg : float
        Horizontal field of view (focal = w / 2 / tan(hfov / 2)).
    laps : float
        Turns of the loop the samples cover.
    """
    a = 2 * np.pi * laps * np.arange(n_viewpoints) / n_viewpoints
    c = np.asarray(centre_m, float)
    centers = np.stack([c[0] + radius_m * np.cos(a), c[1] + radius_m * np.sin(a), np.full(n_viewpoints, height_m)],
                       -1)
    focal = image_size[0] / 2.0 / np.tan(np.deg2rad(hfov_deg) / 2.0)
    return _looking_at([f"drone{i:03d}" for i in range(n_viewpoints)], centers, c, image_size, focal)


def _looking_at(names: list[str], centers: FloatArray, target: FloatArray, image_size: tuple[int, int],
                focal_px: float) -> Rig:
    w, h = image_size
    K = np.array([[focal_px, 0, w / 2 - 0.5], [0, focal_px, h / 2 - 0.5], [0, 0, 1]])
    cams = []
    for name, center in zip(names, centers, strict=True):
        R = look_at(center, target)
        cams.append(Camera(name, K, np.zeros(5), R, -R @ center, image_size))
    return Rig(tuple(cams))


def named_rig(name: str, data_dir: Path | None = None) -> SimRig:
    """A rig by name: panoptic, panoptic-vga, panoptic-all, shelf, campus, pose2sim, dome<N>, ring<N>, drone<N>."""
    def data(rel: str) -> Path:
        from ..datasets import find_data_dir

        root = data_dir if data_dir is not None else find_data_dir(required=True)
        if root is None:
            raise MissingInputError("no data folder", None, "set POLYPOSE_DATA to a folder holding panoptic/, shelf/")
        return root / rel

    if name.startswith("panoptic"):
        kind = name.split("-")[1] if "-" in name else "hd"
        return panoptic_dome(data("panoptic/calibration_160906.json"), kind)
    if name == "shelf":
        return shelf(data("shelf/calibration_metres.json"))
    if name == "campus":
        return campus(data("campus/calibration_voxelpose.json"))
    if name == "pose2sim":
        return pose2sim_demo()
    for prefix, make, extent in (("dome", synthetic_dome, 1.5), ("ring", ring, 1.5), ("drone", drone_path, 1.5)):
        if name.startswith(prefix) and name[len(prefix):].isdigit():
            rig = make(int(name[len(prefix):]))
            return SimRig(name, rig, np.zeros(2), np.full(2, extent), 0.0)
    raise ValueError(f"unknown rig {name!r}; use panoptic, panoptic-vga, panoptic-all, shelf, campus, pose2sim, "
                     "dome<N>, ring<N> or drone<N>")
