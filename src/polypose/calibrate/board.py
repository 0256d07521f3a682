"""A camera's lens (focal lengths, principal point, distortion) calibrated from views of a board.

A checkerboard (its inner corners) or a ChArUco board (its chessboard corners, identified by the ArUco markers, so a
partly seen board still counts) is found in each image (:func:`find_board`); from a video, the views are picked
for the coverage of the image plane (:func:`select_views`: a lens is only known where the board has been); then
Zhang's method (OpenCV ``calibrateCamera``) with k3 fixed at 0 (Pose2Sim's TOML lists k1 k2 p1 p2), the
views that reproject worst left out and the rest calibrated again (:func:`calibrate_lens`).

Conventions: board points ``(N, 3)`` m in the board's plane (z = 0), image points ``(N, 2)`` px, ``x = K d(R X + t)``.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..camera import Camera
from ..conventions import FloatArray

__all__ = ["Board", "BoardView", "LensCalibration", "LensOptions", "calibrate_lens", "find_board", "select_views"]

COVERAGE_GRID = 10
"""The image plane is cut into this many cells a side to measure (and choose views for) its coverage."""


@dataclass(frozen=True)
class Board:
    """A calibration board.

    Attributes
    ----------
    kind : "checkerboard" or "charuco"
    columns, rows : int
        Checkerboard: inner corners across and down (Pose2Sim's ``intrinsics_corners_nb``); ChArUco: squares.
    square_m : float
        Side of a square, metres.
    marker_m : float
        ChArUco only: side of an ArUco marker, metres.
    dictionary : str
        ChArUco only: OpenCV's ArUco dictionary, e.g. ``DICT_4X4_50``.
    """

    kind: Literal["checkerboard", "charuco"]
    columns: int
    rows: int
    square_m: float
    marker_m: float = 0.0
    dictionary: str = "DICT_4X4_50"

    def __post_init__(self) -> None:
        if self.kind not in ("checkerboard", "charuco"):
            raise ValueError(f"board kind {self.kind!r}: expected 'checkerboard' or 'charuco'")
        least = 2 if self.kind == "checkerboard" else 3
        if self.columns < least or self.rows < least or not self.square_m > 0:
            raise ValueError(f"{self.kind}: need at least {least}x{least} and a positive square size, got "
                             f"{self.columns}x{self.rows}, {self.square_m} m")
        if self.kind == "charuco":
            import cv2

            if not 0 < self.marker_m < self.square_m:
                raise ValueError(f"charuco: the marker ({self.marker_m} m) must be smaller than the square "
                                 f"({self.square_m} m)")
            if not hasattr(cv2.aruco, self.dictionary):
                raise ValueError(f"charuco: unknown ArUco dictionary {self.dictionary!r} (e.g. DICT_4X4_50)")

    @classmethod
    def parse(cls, spec: str) -> Board:
        """A board from its spec, lengths in mm, cm or m.

        ``checkerboard:4x7:60mm`` (inner corners, square) or ``charuco:5x7:40mm:30mm[:DICT_4X4_50]`` (squares,
        square, marker).
        """
        parts = spec.strip().split(":")
        usage = "expected checkerboard:COLSxROWS:SQUARE (e.g. checkerboard:4x7:60mm) or " \
                "charuco:COLSxROWS:SQUARE:MARKER[:DICTIONARY] (e.g. charuco:5x7:40mm:30mm)"
        size = re.fullmatch(r"(\d+)x(\d+)", parts[1]) if len(parts) > 1 else None
        if parts[0] not in ("checkerboard", "charuco") or size is None:
            raise ValueError(f"board {spec!r}: {usage}")
        lengths = [_length_m(p, spec, usage) for p in parts[2:4]]
        if parts[0] == "checkerboard" and len(parts) == 3:
            return cls("checkerboard", int(size[1]), int(size[2]), lengths[0])
        if parts[0] == "charuco" and len(parts) in (4, 5):
            return cls("charuco", int(size[1]), int(size[2]), lengths[0], lengths[1],
                       parts[4] if len(parts) == 5 else "DICT_4X4_50")
        raise ValueError(f"board {spec!r}: {usage}")

    @property
    def corners_m(self) -> FloatArray:
        """(N, 3) every corner the board can show, in the order :func:`find_board` numbers them."""
        if self.kind == "checkerboard":
            ix, iy = np.meshgrid(np.arange(self.columns), np.arange(self.rows))
            return np.stack([ix.ravel(), iy.ravel(), np.zeros(ix.size)], 1).astype(np.float64) * self.square_m
        return np.asarray(self._charuco().getChessboardCorners(), np.float64).reshape(-1, 3)

    def _charuco(self) -> Any:
        import cv2

        dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
        return cv2.aruco.CharucoBoard((self.columns, self.rows), self.square_m, self.marker_m, dictionary)

    def image(self, px_per_square: int = 80) -> NDArray[np.uint8]:
        """The board as a printable grey image (white margin of one square), for tests and printing."""
        import cv2

        if self.kind == "charuco":
            w, h = (self.columns + 2) * px_per_square, (self.rows + 2) * px_per_square
            return np.asarray(self._charuco().generateImage((w, h), marginSize=px_per_square), np.uint8)
        squares_x, squares_y = self.columns + 1, self.rows + 1
        cells = (np.add.outer(np.arange(squares_y), np.arange(squares_x)) % 2 == 0)
        small = np.where(cells, 0, 255).astype(np.uint8)
        img = cv2.resize(small, (squares_x * px_per_square, squares_y * px_per_square),
                         interpolation=cv2.INTER_NEAREST)
        return np.pad(np.asarray(img, np.uint8), px_per_square, constant_values=255)


def _length_m(text: str, spec: str, usage: str) -> float:
    m = re.fullmatch(r"([0-9]*\.?[0-9]+)(mm|cm|m)", text)
    if m is None:
        raise ValueError(f"board {spec!r}: {text!r} is not a length like 60mm; {usage}")
    return float(m[1]) * {"mm": 1e-3, "cm": 1e-2, "m": 1.0}[m[2]]


@dataclass(frozen=True)
class BoardView:
    """The board found in one image.

    Attributes
    ----------
    source : str
        Where the image came from (file name, or ``video.mp4#frame``).
    ids : (N,) int
        Which of ``Board.corners_m`` were found.
    corners_px : (N, 2) px
    """

    source: str
    ids: NDArray[np.intp]
    corners_px: FloatArray


def find_board(gray: NDArray[np.uint8], board: Board, source: str = "") -> BoardView | None:
    """The board's corners in a grey image (sub-pixel), or None where it is not seen whole enough.

    A checkerboard must be seen whole (its corners are numbered from one end); a ChArUco board needs >= 6 corners.
    """
    import cv2

    if board.kind == "checkerboard":
        size = (board.columns, board.rows)
        found, corners = cv2.findChessboardCornersSB(gray, size, flags=cv2.CALIB_CB_NORMALIZE_IMAGE)
        if not found:  # the classic detector finds boards the sector-based one misses (the Pose2Sim demo: 21 vs 14)
            found, corners = cv2.findChessboardCorners(gray, size, flags=cv2.CALIB_CB_ADAPTIVE_THRESH |
                                                       cv2.CALIB_CB_NORMALIZE_IMAGE)
            if not found:
                return None
            corners = _subpixel(gray, corners)
        view = BoardView(source, np.arange(board.columns * board.rows), corners.reshape(-1, 2).astype(np.float64))
    else:
        corners, ids, _, _ = cv2.aruco.CharucoDetector(board._charuco()).detectBoard(gray)
        if ids is None or len(ids) < 6:
            return None
        # the detector's own refinement: a window of cornerSubPix reaches the markers' edges (measured: 0.23 vs 0.13 px)
        view = BoardView(source, ids.ravel().astype(np.intp), corners.reshape(-1, 2).astype(np.float64))
    return view if _planar(view, board) else None


def _subpixel(gray: NDArray[np.uint8], corners: ArrayLike) -> FloatArray:
    """(N, 2) corners refined to a fraction of a pixel, in a window of a quarter of their nearest spacing."""
    import cv2

    pts = np.asarray(corners, np.float32).reshape(-1, 2)
    gaps = np.linalg.norm(pts[:, None] - pts[None], axis=-1) + np.eye(len(pts)) * 1e9
    half = int(np.clip(gaps.min() / 4, 2, 11))
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 50, 0.001)
    refined = cv2.cornerSubPix(gray, pts.reshape(-1, 1, 2).copy(), (half, half), (-1, -1), criteria)
    return np.asarray(refined, np.float64).reshape(-1, 2)


def _planar(view: BoardView, board: Board) -> bool:
    """Whether the corners are a view of a plane: a homography explains them to 2% of their extent.

    A lens bends a board's image far less than that; a grid found in the background (a window, a floor) or corners
    numbered in the wrong order do not fit (seen: the sector-based detector's exhaustive search on the Pose2Sim
    demo's images).
    """
    import cv2

    plane = board.corners_m[view.ids, :2]
    H, _ = cv2.findHomography(plane, view.corners_px, 0)
    if H is None:
        return False
    mapped = cv2.perspectiveTransform(plane[None], H)[0]
    extent = float(np.linalg.norm(np.ptp(view.corners_px, axis=0)))
    return bool(np.abs(mapped - view.corners_px).max() < max(3.0, 0.02 * extent))


def _cells(view: BoardView, image_size: tuple[int, int]) -> set[int]:
    w, h = image_size
    cx = np.clip((view.corners_px[:, 0] / w * COVERAGE_GRID).astype(int), 0, COVERAGE_GRID - 1)
    cy = np.clip((view.corners_px[:, 1] / h * COVERAGE_GRID).astype(int), 0, COVERAGE_GRID - 1)
    return set((cy * COVERAGE_GRID + cx).tolist())


def coverage(views: list[BoardView], image_size: tuple[int, int]) -> float:
    """Fraction of the image plane's ``COVERAGE_GRID``² cells holding a board corner of some view."""
    cells: set[int] = set()
    for v in views:
        cells |= _cells(v, image_size)
    return len(cells) / COVERAGE_GRID**2


def select_views(views: list[BoardView], image_size: tuple[int, int], max_views: int) -> list[BoardView]:
    """At most ``max_views`` of ``views``, picked greedily for the image cells they add (the rest for variety).

    Each pick is the view covering the most cells not yet covered; ties (and, once everything a view can add is
    covered, every pick) go to the view whose corners lie farthest from those already picked — other tilts and
    distances of the board, which pin the focal length and the distortion.
    """
    if len(views) <= max_views:
        return list(views)
    cells = [_cells(v, image_size) for v in views]
    centres = np.array([v.corners_px.mean(0) for v in views])
    spans = np.array([np.ptp(v.corners_px, axis=0) for v in views])
    picked: list[int] = []
    covered: set[int] = set()
    while len(picked) < max_views:
        gain = np.array([len(c - covered) if i not in picked else -1 for i, c in enumerate(cells)], float)
        if picked:  # distance, in image fractions, to the nearest picked view's centre and extent
            d = np.hypot(*(centres[:, None] - centres[picked][None]).T).T + \
                np.hypot(*(spans[:, None] - spans[picked][None]).T).T
            novelty = d.min(1) / max(image_size)
        else:
            novelty = np.zeros(len(views))
        score = np.where(gain < 0, -np.inf, gain + np.minimum(novelty, 0.999))
        best = int(np.argmax(score))
        picked.append(best)
        covered |= cells[best]
    return [views[i] for i in sorted(picked)]


@dataclass(frozen=True)
class LensOptions:
    """Settings of :func:`calibrate_lens`.

    Attributes
    ----------
    max_views : int
        Views used (picked by :func:`select_views` when more are found): calibrateCamera's cost grows with them
        and 20-40 well spread views already pin a lens.
    max_view_error_px : float
        A view whose RMS reprojection error exceeds this (or 3x the median view's) is left out and the lens
        calibrated again: a blurred frame, a misnumbered board.
    fix_principal_point : bool
        Keep the principal point at the image centre (few views, all fronto-parallel).
    """

    max_views: int = 40
    max_view_error_px: float = 2.0
    fix_principal_point: bool = False

    def __post_init__(self) -> None:
        if self.max_views < 3 or not self.max_view_error_px > 0:
            raise ValueError(f"LensOptions: max_views must be >= 3 and max_view_error_px > 0, got {self}")


@dataclass(frozen=True)
class LensCalibration:
    """A lens calibrated from board views.

    Attributes
    ----------
    camera : Camera
        The intrinsics (pose: the identity).
    ok : bool
        False when fewer than 3 views were found or the fit failed (``message`` says why); ``camera`` is then None.
    views_found, views_used : int
    view_error_px : dict
        RMS reprojection error of every view used, by source.
    rejected : dict
        Views left out, by source, with the reason.
    median_error_px : float
        Median over the used views' corners.
    coverage : float
        Fraction of the image plane the used views' corners reach (:func:`coverage`).
    message : str
    """

    camera: Camera | None
    ok: bool
    views_found: int
    views_used: int
    view_error_px: dict[str, float] = field(default_factory=dict)
    rejected: dict[str, str] = field(default_factory=dict)
    median_error_px: float = float("nan")
    coverage: float = 0.0
    message: str = ""


def calibrate_lens(name: str, views: list[BoardView], board: Board, image_size: tuple[int, int],
                   options: LensOptions | None = None, unseen: dict[str, str] | None = None) -> LensCalibration:
    """Calibrate the lens of camera ``name`` (images ``image_size`` = (width, height) px) from its board views.

    ``unseen``: images where the board was not found, by source, carried into ``rejected``.
    """
    opts = options or LensOptions()
    rejected = dict(unseen or {})
    used = select_views(views, image_size, opts.max_views)
    for v in views:
        if v not in used:
            rejected[v.source] = "not needed: the views kept cover the same part of the image"
    first = _fit(used, board, image_size, opts)
    if first is None:
        return LensCalibration(None, False, len(views), 0, {}, rejected,
                               message=f"{name}: the board was found in {len(views)} image(s); at least 3 are needed")
    errors = first[2]
    limit = min(opts.max_view_error_px, 3 * float(np.median(list(errors.values()))))
    bad = {s for s, e in errors.items() if e > max(limit, 0.3)}
    if bad and len(used) - len(bad) >= 3:
        used = [v for v in used if v.source not in bad]
        rejected.update({s: f"reprojects {errors[s]:.2f} px RMS (limit {limit:.2f})" for s in bad})
        refit = _fit(used, board, image_size, opts)
        assert refit is not None  # 3 or more views, which the first fit accepted
        first = refit
    K, dist, errors, residuals = first
    camera = Camera(name, K, dist, np.eye(3), np.zeros(3), image_size)
    return LensCalibration(camera, True, len(views), len(used), errors, rejected, float(np.median(residuals)),
                           coverage(used, image_size))


def _fit(views: list[BoardView], board: Board, image_size: tuple[int, int], opts: LensOptions
         ) -> tuple[FloatArray, FloatArray, dict[str, float], FloatArray] | None:
    """K, dist (5,), each view's RMS error and every corner's reprojection distance; None with < 3 views."""
    import cv2

    if len(views) < 3:
        return None
    obj = [board.corners_m[v.ids].astype(np.float32) for v in views]
    img = [v.corners_px.astype(np.float32) for v in views]
    w, h = image_size
    f0 = max(w, h)  # a starting focal length; calibrateCamera refines it
    K0 = np.array([[f0, 0, (w - 1) / 2], [0, f0, (h - 1) / 2], [0, 0, 1]])
    flags = cv2.CALIB_USE_INTRINSIC_GUESS | cv2.CALIB_FIX_K3
    if opts.fix_principal_point:
        flags |= cv2.CALIB_FIX_PRINCIPAL_POINT
    _, K, dist, rvecs, tvecs = cv2.calibrateCamera(obj, img, (w, h), K0, np.zeros(5), flags=flags)
    errors, residuals = {}, []
    for v, o, r, t in zip(views, obj, rvecs, tvecs, strict=True):
        proj, _ = cv2.projectPoints(o, r, t, K, dist)
        d = np.linalg.norm(proj.reshape(-1, 2) - v.corners_px, axis=1)
        errors[v.source] = float(np.sqrt(np.mean(d**2)))
        residuals.append(d)
    return np.asarray(K, np.float64), np.asarray(dist, np.float64).ravel()[:5], errors, np.concatenate(residuals)
