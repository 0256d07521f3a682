"""Lens calibration from a board: synthetic boards with known lenses, and the Pose2Sim demo's checkerboard images."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from polypose.calibrate.board import Board, BoardView, calibrate_lens, coverage, find_board, select_views
from polypose.camera import Camera
from polypose.testing import render_board

LENS = Camera("synthetic", np.array([[900.0, 0, 652.0], [0, 900.0, 468.0], [0, 0, 1]]),
              np.array([-0.12, 0.05, 0.001, -0.0005, 0.0]), np.eye(3), np.zeros(3), (1280, 960))


def _poses(rng, board, n):
    """``n`` board poses 0.45-0.8 m away, tilted up to 35°, spread over the image (a lens is known where it has
    seen the board: the calibration extrapolates elsewhere)."""
    centre = board.corners_m.mean(0)
    for _ in range(n):
        R = Rotation.from_euler("xyz", rng.uniform([-35, -35, -20], [35, 35, 20]), degrees=True).as_matrix()
        z = rng.uniform(0.45, 0.8)
        aim = np.array([rng.uniform(-0.5, 0.5) * z, rng.uniform(-0.38, 0.38) * z, z])
        yield R, aim - R @ centre


# measured over seeds 0-5 (20 rendered views each, 61-87% of the image covered): checkerboard focal within 0.10%,
# principal point within 1.5 px; ChArUco (its corners located less precisely: median 0.10-0.15 px vs 0.05-0.07)
# focal within 0.25%, principal point within 3.7 px
@pytest.mark.parametrize(("spec", "focal_rtol", "centre_px"), [("checkerboard:6x9:30mm", 2e-3, 2.5),
                                                               ("charuco:7x5:40mm:30mm", 4e-3, 5.0)])
def test_a_known_lens_is_recovered_from_rendered_board_images(rng, spec, focal_rtol, centre_px):
    board = Board.parse(spec)
    views = []
    for i, (R, t) in enumerate(_poses(rng, board, 20)):
        view = find_board(render_board(board, LENS, R, t), board, f"view{i}")
        if view is not None:
            views.append(view)
    assert len(views) >= 15
    lens = calibrate_lens("synthetic", views, board, LENS.image_size)
    assert lens.ok and lens.median_error_px < 0.2 and lens.coverage > 0.5, lens
    K, dist = lens.camera.K, lens.camera.dist
    np.testing.assert_allclose(K[[0, 1], [0, 1]], 900.0, rtol=focal_rtol)
    np.testing.assert_allclose(K[:2, 2], [652.0, 468.0], atol=centre_px)
    np.testing.assert_allclose(dist[:2], LENS.dist[:2], atol=0.01)
    np.testing.assert_allclose(dist[2:4], LENS.dist[2:4], atol=0.002)


def test_a_checkerboard_is_found_in_any_order_and_a_grid_that_is_not_a_plane_is_refused(rng):
    board = Board.parse("checkerboard:6x9:30mm")
    R = Rotation.from_euler("xyz", [20, -15, 5], degrees=True).as_matrix()
    t = np.array([0.05, -0.03, 0.6]) - R @ board.corners_m.mean(0)
    view = find_board(render_board(board, LENS, R, t), board)
    truth = LENS.project(board.corners_m @ R.T + t)
    # a checkerboard's corners are numbered from either end (the board turned by 180° is the same board)
    assert min(np.abs(truth - view.corners_px).max(), np.abs(truth[::-1] - view.corners_px).max()) < 0.3
    assert find_board(np.full((960, 1280), 128, np.uint8), board) is None
    from polypose.calibrate.board import _planar

    shuffled = BoardView("x", view.ids, view.corners_px[rng.permutation(len(view.ids))])
    assert _planar(view, board) and not _planar(shuffled, board)


def test_views_are_picked_for_the_image_they_cover(rng):
    board = Board.parse("checkerboard:4x5:30mm")
    size = (1000, 800)
    corners = board.corners_m[:, :2] / 0.03 * 40  # a 120 x 160 px board image
    views = [BoardView(f"centre{i}", np.arange(20), corners + [440, 320] + rng.normal(0, 3, (20, 2)))
             for i in range(30)]
    views += [BoardView(f"edge{i}", np.arange(20), corners + xy) for i, xy in
              enumerate([(0, 0), (840, 0), (0, 620), (840, 620), (420, 0), (420, 620)])]
    picked = select_views(views, size, 8)
    names = {v.source for v in picked}
    assert len(picked) == 8 and {f"edge{i}" for i in range(6)} <= names
    assert coverage(picked, size) == coverage(views, size) > coverage(views[:8], size)


def test_board_specs_are_parsed_or_refused_with_the_form_to_use():
    b = Board.parse("checkerboard:4x7:60mm")
    assert (b.kind, b.columns, b.rows, b.square_m) == ("checkerboard", 4, 7, pytest.approx(0.06))
    assert len(b.corners_m) == 28
    c = Board.parse("charuco:5x7:4cm:3cm:DICT_5X5_100")
    assert (c.marker_m, c.dictionary, len(c.corners_m)) == (pytest.approx(0.03), "DICT_5X5_100", 24)
    for bad in ("checkerboard:4x7", "chess:4x7:60mm", "checkerboard:4x7:60", "charuco:5x7:40mm",
                "charuco:5x7:30mm:40mm", "charuco:5x7:40mm:30mm:DICT_NOPE"):
        with pytest.raises(ValueError, match="board|charuco|marker|dictionary"):
            Board.parse(bad)


def test_the_demos_lenses_from_its_checkerboard_images(pose2sim_demo):
    """Pose2Sim's single-person demo ships 7 checkerboard images per camera (4x7 inner corners, 60 mm): the lenses
    come out within 0.5% of the Qualisys file's focal lengths (measured -0.46 / +0.10 / -0.17 / -0.14%)."""
    from polypose.calibrate.session import board_intrinsics
    from polypose.io.boards import default_board_folder
    from polypose.io.calibration import read_calibration

    qualisys = read_calibration(pose2sim_demo / "calibration.toml")
    rig, lenses = board_intrinsics(default_board_folder(pose2sim_demo), qualisys.names,
                                   Board.parse("checkerboard:4x7:60mm"))
    for cam in qualisys:
        lens = lenses[cam.name]
        assert lens.views_used >= 5 and lens.median_error_px <= 0.5, lens
        assert abs(rig[cam.name].K[0, 0] / cam.K[0, 0] - 1) < 0.01, (cam.name, rig[cam.name].K[0, 0], cam.K[0, 0])
        assert set(lens.view_error_px) | set(lens.rejected) == {f"{cam.name}_{i:02d}_int.jpg" for i in range(1, 8)}


def test_a_camera_without_board_images_is_named(tmp_path):
    import cv2

    from polypose.calibrate.session import board_intrinsics
    from polypose.errors import MissingInputError

    (tmp_path / "int_cam01_img").mkdir()
    cv2.imwrite(str(tmp_path / "int_cam01_img" / "01.png"), np.full((48, 64), 200, np.uint8))
    with pytest.raises(MissingInputError, match="cam02"):
        board_intrinsics(tmp_path, ["cam01", "cam02"], Board.parse("checkerboard:4x7:60mm"))
