"""The bad-input matrix (issue 11): every reader, every kind of broken file → one PolyposeError naming the file.

Broken files are made from real ones (../shared/data, the Pose2Sim demo): empty, truncated to 40 %, another
format's bytes, and, for calibrations, NaN numbers, a zero focal length and a non-orthonormal rotation.
"""

from __future__ import annotations

import json
import os
import shutil
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from polypose.errors import PolyposeError

PNG = b"\x89PNG\r\n\x1a\n" + bytes(range(256)) * 4


def _readers(data: Path, demo: Path) -> dict[str, tuple[Path, Callable[[Path], object]]]:
    from polypose.io.calibration import read_calibration
    from polypose.io.mocap import read_bvh
    from polypose.io.reconstruction import read_reconstruction

    bvh = sorted((data / "mocap" / "cmu_bvh").glob("*.bvh"))[0]
    return {
        "panoptic calibration": (data / "panoptic" / "calibration_160906.json", read_calibration),
        "shelf calibration": (data / "shelf" / "calibration_metres.json", read_calibration),
        "voxelpose calibration": (data / "campus" / "calibration_voxelpose.json", read_calibration),
        "qualisys calibration": (demo / "calibration" / "Calib.qca.txt", read_calibration),
        "toml calibration": (demo / "calibration.toml", read_calibration),
        "bvh": (bvh, read_bvh),
        "reconstruction": (Path(__file__).parent / "data" / "reconstruction_small.json", read_reconstruction),
    }


CORRUPTIONS: dict[str, Callable[[bytes], bytes]] = {
    "empty": lambda b: b"",
    "truncated": lambda b: b[: int(len(b) * 0.4)],
    "other format": lambda b: PNG,
    "text noise": lambda b: b"this is not the file you are looking for\n" * 20,
}


@pytest.fixture(scope="module")
def readers(data_dir, pose2sim_demo):
    return _readers(data_dir, pose2sim_demo)


@pytest.mark.parametrize("corruption", list(CORRUPTIONS))
@pytest.mark.parametrize("reader", ["panoptic calibration", "shelf calibration", "voxelpose calibration",
                                    "qualisys calibration", "toml calibration", "bvh"])
def test_broken_files_give_one_clear_error(readers, reader, corruption, tmp_path):
    src, read = readers[reader]
    bad = tmp_path / src.name
    bad.write_bytes(CORRUPTIONS[corruption](src.read_bytes()))
    with pytest.raises(PolyposeError) as err:
        read(bad)
    assert src.name in str(err.value), str(err.value)


def _toml_variant(demo: Path, tmp: Path, edit: Callable[[dict], None]) -> Path:
    import tomllib

    import tomli_w

    doc = tomllib.loads((demo / "calibration.toml").read_text())
    edit(doc)
    out = tmp / "calibration.toml"
    out.write_text(tomli_w.dumps(doc))
    return out


@pytest.mark.parametrize("what", ["nan translation", "zero focal", "negative focal", "non-orthonormal rotation",
                                  "inf distortion", "zero image size"])
def test_impossible_calibration_values(pose2sim_demo, tmp_path, what):
    from polypose.io.calibration import read_calibration

    def edit(doc: dict) -> None:
        cam = doc["cam_01"]
        if what == "nan translation":
            cam["translation"][0] = float("nan")
        elif what == "zero focal":
            cam["matrix"][0][0] = 0.0
        elif what == "negative focal":
            cam["matrix"][1][1] = -1200.0
        elif what == "non-orthonormal rotation":
            cam["rotation"] = [0.0, 0.0, 0.0]  # a valid Rodrigues vector; the matrix test is below
        elif what == "inf distortion":
            cam["distortions"][0] = float("inf")
        else:
            cam["size"] = [0.0, 0.0]

    path = _toml_variant(pose2sim_demo, tmp_path, edit)
    if what == "non-orthonormal rotation":  # TOML stores Rodrigues vectors: make the matrix form instead
        from polypose.io.calibration import write_opencv_calibration

        rig = read_calibration(path)
        intri, extri = write_opencv_calibration(rig, tmp_path / "cv")
        text = extri.read_text()
        i = text.index("Rot_")
        j = text.index("data: [", i) + len("data: [")
        extri.write_text(text[:j] + "1.5" + text[j + text[j:].index(","):])  # Rot's first entry 1 → 1.5
        path = intri
    with pytest.raises(PolyposeError) as err:
        read_calibration(path)
    assert path.name in str(err.value) or "extri" in str(err.value), str(err.value)


def test_reconstruction_files(tmp_path):
    from polypose.io.reconstruction import read_reconstruction, write_reconstruction
    from polypose.reconstruction import JointStatus, Reconstruction
    from polypose.skeleton import SHELF14

    T, J = 3, len(SHELF14)
    rec = Reconstruction(SHELF14, np.arange(T), 30.0, np.array([0]), np.zeros((T, 1, J, 3)), np.ones((T, 1, J)),
                         np.full((T, 1, J), JointStatus.TRIANGULATED, np.int8), np.zeros((T, 1, J)),
                         np.ones((T, 1, J), np.int32))
    good = write_reconstruction(rec, tmp_path / "ok" / "reconstruction.json")
    for name, data in (("empty", b""), ("truncated", good.read_bytes()[:50]), ("png", PNG),
                       ("wrong", json.dumps({"format": "something else"}).encode())):
        bad = tmp_path / name / "reconstruction.json"
        bad.parent.mkdir()
        bad.write_bytes(data)
        with pytest.raises(PolyposeError) as err:
            read_reconstruction(bad)
        assert "reconstruction.json" in str(err.value), (name, str(err.value))
    npz = good.with_suffix(".npz")  # wrong shapes in the arrays beside the JSON
    shutil.copytree(good.parent, tmp_path / "shapes")
    z = dict(np.load(npz))
    key = next(k for k in z if z[k].ndim == 4)
    z[key] = z[key][:, :, :3]
    np.savez(tmp_path / "shapes" / npz.name, **z)
    with pytest.raises(PolyposeError):
        read_reconstruction(tmp_path / "shapes" / good.name)
    (tmp_path / "list" / "reconstruction.json").parent.mkdir()
    (tmp_path / "list" / "reconstruction.json").write_text("[1, 2]")  # JSON, but not an object
    with pytest.raises(PolyposeError, match="not a polypose-reconstruction file"):
        read_reconstruction(tmp_path / "list" / "reconstruction.json")
    (tmp_path / "notes.txt").write_text("x")  # another file: named as given, not with .json put in its place
    with pytest.raises(PolyposeError, match=r"notes\.txt: not a reconstruction"):
        read_reconstruction(tmp_path / "notes.txt")
    shutil.copytree(good.parent, tmp_path / "no_npz")
    (tmp_path / "no_npz" / npz.name).unlink()
    with pytest.raises(PolyposeError, match="reconstruction.npz is missing.*keep reconstruction.npz beside"):
        read_reconstruction(tmp_path / "no_npz" / good.name)
    shutil.copytree(good.parent, tmp_path / "junk_npz")
    (tmp_path / "junk_npz" / npz.name).write_bytes(PNG)
    with pytest.raises(PolyposeError, match="reconstruction.npz is damaged"):
        read_reconstruction(tmp_path / "junk_npz" / good.name)
    assert read_reconstruction(good.parent).frames.tolist() == [0, 1, 2]  # a reconstruction's folder


def test_videos_and_sessions(tmp_path, pose2sim_demo):
    from polypose.io.video import open_session, open_source

    bad = tmp_path / "broken.mp4"
    bad.write_bytes(PNG)
    with pytest.raises(PolyposeError) as err:
        open_source(bad)
    assert "broken.mp4" in str(err.value)
    empty = tmp_path / "empty.mp4"
    empty.write_bytes(b"")
    with pytest.raises(PolyposeError):
        open_source(empty)
    with pytest.raises(PolyposeError):  # a folder with no videos
        (tmp_path / "nothing").mkdir()
        open_session([tmp_path / "nothing"])


def test_video_size_against_its_calibration(tmp_path, pose2sim_demo, pose2sim_multi):
    """A calibration made at another resolution or crop is named per camera (and kept in the reconstruction)."""
    import cv2

    from polypose.io.calibration import read_calibration
    from polypose.io.video import open_session

    single = open_session([pose2sim_demo])  # cam01, cam02: 1080 px wide; the Qualisys file says 1088
    lines = single.size_mismatches(read_calibration(single.calibration))
    assert [line.split(":")[0] for line in lines] == ["cam01", "cam02"]
    assert all("1080x1920" in line and "1088x1920" in line and "not in proportion" in line for line in lines)
    multi = open_session([pose2sim_multi])
    assert multi.size_mismatches(read_calibration(multi.calibration)) == []
    # a video at half the calibration's resolution: "scaled"
    root = tmp_path / "half"
    (root / "videos").mkdir(parents=True)
    for cam in ("cam01", "cam02"):
        out = cv2.VideoWriter(str(root / "videos" / f"{cam}.mp4"), cv2.VideoWriter_fourcc(*"mp4v"), 30, (544, 960))
        for _ in range(3):
            out.write(np.zeros((960, 544, 3), np.uint8))
        out.release()
    half = open_session([root])
    lines = half.size_mismatches(read_calibration(multi.calibration))
    assert len(lines) == 2 and all("544x960" in line and "scaled" in line for line in lines)


def test_openpose_detections(tmp_path):
    from polypose.io.detections import read_openpose_folder

    for name, data in (("empty", b""), ("truncated", b'{"people": [{"pose_keypoints_2d": [1, 2'), ("png", PNG),
                       ("wrong shape", json.dumps({"people": [{"pose_keypoints_2d": [1.0, 2.0]}]}).encode())):
        folder = tmp_path / name.replace(" ", "_")
        folder.mkdir()
        (folder / "cam_000000000000_keypoints.json").write_bytes(data)
        with pytest.raises(PolyposeError) as err:
            read_openpose_folder(folder)
        assert "keypoints.json" in str(err.value) or folder.name in str(err.value), (name, str(err.value))


def test_cli_prints_one_line_and_exits_2(tmp_path):
    import subprocess
    import sys

    bad = tmp_path / "calibration.toml"
    bad.write_bytes(PNG)
    r = subprocess.run([sys.executable, "-m", "polypose.cli", "info", str(bad)], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 2 and "Traceback" not in r.stderr + r.stdout
    out = (r.stderr + r.stdout).strip().splitlines()
    assert len(out) <= 2 and "calibration.toml" in out[0]


def _session_with(tmp: Path, demo: Path, cameras: tuple[str, ...], rename: str | None = None) -> Path:
    import os

    (tmp / "videos").mkdir(parents=True)
    for c in cameras:
        os.symlink(demo / "videos" / f"{c}.mp4", tmp / "videos" / f"{c}.mp4")
    text = (demo / "calibration.toml").read_text()
    (tmp / "calibration.toml").write_text(text.replace('name = "cam01"', f'name = "{rename}"') if rename else text)
    return tmp


@pytest.mark.parametrize("case", ["camera names differ", "one camera"])
def test_sessions_that_cannot_be_reconstructed(case, tmp_path, pose2sim_demo, blazepose_models):
    import subprocess
    import sys

    cams = ("cam01", "cam02") if case == "camera names differ" else ("cam01",)
    root = _session_with(tmp_path / "s", pose2sim_demo, cams, "camA" if case == "camera names differ" else None)
    r = subprocess.run([sys.executable, "-m", "polypose.cli", "reconstruct", str(root), "--frames", "0:2",
                        "--no-report"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 2, r.stdout + r.stderr
    err = (r.stderr + r.stdout).strip().splitlines()[-1]
    assert "Traceback" not in r.stderr and ("calibration.toml" in err or str(root) in err), err
    assert not (root / "reconstruction" / "reconstruction.json").exists()  # no partial output


# --- fuzzing: readers raise PolyposeError or return, nothing else -----------------------------------------------
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

FUZZ_FILES = ("calibration.toml", "Calib.qca.txt", "bvh", "reconstruction.json", "calibration_shelf.json")


def _seed_bytes(kind: str, data: Path, demo: Path) -> tuple[str, bytes]:
    if kind == "calibration.toml":
        return "calibration.toml", (demo / "calibration.toml").read_bytes()
    if kind == "Calib.qca.txt":
        return "Calib.qca.txt", (demo / "calibration" / "Calib.qca.txt").read_bytes()[:6000]
    if kind == "bvh":
        return "clip.bvh", sorted((data / "mocap" / "cmu_bvh").glob("*.bvh"))[0].read_bytes()[:8000]
    if kind == "calibration_shelf.json":
        return "calibration_shelf.json", (data / "shelf" / "calibration_metres.json").read_bytes()
    return "reconstruction.json", json.dumps({"format": "polypose-reconstruction", "version": 1,
                                              "skeleton": "SHELF14", "frames": [0], "arrays": "r.npz"}).encode()


def _read_any(path: Path) -> object:
    from polypose.io.calibration import read_calibration
    from polypose.io.mocap import read_bvh
    from polypose.io.reconstruction import read_reconstruction

    if path.suffix == ".bvh":
        return read_bvh(path)
    if path.name == "reconstruction.json":
        return read_reconstruction(path)
    return read_calibration(path)


@settings(max_examples=int(os.environ.get("POLYPOSE_FUZZ_EXAMPLES", "120")), deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(kind=st.sampled_from(FUZZ_FILES), edits=st.lists(st.tuples(st.floats(0, 1), st.integers(0, 255),
                                                                  st.sampled_from(["set", "delete", "insert"])),
                                                        min_size=1, max_size=8))
def test_mutated_files_raise_only_polypose_errors(data_dir, pose2sim_demo, tmp_path, kind, edits):
    name, seed = _seed_bytes(kind, data_dir, pose2sim_demo)
    b = bytearray(seed)
    for where, value, op in edits:
        i = min(int(where * len(b)), max(len(b) - 1, 0))
        if op == "set" and b:
            b[i] = value
        elif op == "delete" and b:
            del b[i]
        else:
            b.insert(i, value)
    path = tmp_path / name
    path.write_bytes(bytes(b))
    try:
        _read_any(path)
    except PolyposeError as exc:
        assert name in str(exc) or path.parent.name in str(exc), str(exc)


@pytest.mark.parametrize("corruption", list(CORRUPTIONS))
@pytest.mark.parametrize("reader", ["shelf detections", "asf", "amc"])
def test_broken_detection_and_motion_files(data_dir, tmp_path, reader, corruption):
    from polypose.io.detections import read_shelf_candidates
    from polypose.io.mocap import read_amc, read_asf

    if reader == "shelf detections":
        src = data_dir / "shelf" / "detections" / "0.txt"
        read: Callable[[Path], object] = lambda p: read_shelf_candidates(p, (1032, 776))  # noqa: E731
    elif reader == "asf":
        src = data_dir / "mocap" / "cmu_asfamc" / "01.asf"
        read = read_asf
    else:
        src = data_dir / "mocap" / "cmu_asfamc" / "01_01.amc"
        skel = read_asf(data_dir / "mocap" / "cmu_asfamc" / "01.asf")
        read = lambda p: read_amc(p, skel)  # noqa: E731
    bad = tmp_path / src.name
    data = src.read_bytes()
    bad.write_bytes(CORRUPTIONS[corruption](data))
    if reader == "amc" and corruption == "truncated":  # a motion cut short reads as its complete frames
        full, cut = read(src), read(bad)
        assert 0 < cut.local_rotations.shape[0] < full.local_rotations.shape[0]  # type: ignore[attr-defined]
        n = cut.local_rotations.shape[0]  # type: ignore[attr-defined]
        np.testing.assert_allclose(cut.local_rotations, full.local_rotations[:n])  # type: ignore[attr-defined]
        return
    with pytest.raises(PolyposeError) as err:
        read(bad)
    assert src.name in str(err.value), str(err.value)


def _grey_videos(root: Path, counts: dict[str, int], demo: Path) -> Path:
    import cv2

    (root / "videos").mkdir(parents=True)
    for name, n in counts.items():
        w = cv2.VideoWriter(str(root / "videos" / f"{name}.mp4"), cv2.VideoWriter_fourcc(*"mp4v"), 30, (320, 240))
        for i in range(n):
            w.write(np.full((240, 320, 3), 40 + 10 * i, np.uint8))
        w.release()
    shutil.copy(demo / "calibration.toml", root / "calibration.toml")
    return root


@pytest.mark.parametrize("case", ["different frame counts", "nobody in any frame"])
def test_sessions_without_a_reconstruction_to_make(case, tmp_path, pose2sim_demo, blazepose_models):
    from polypose.io.video import open_session
    from polypose.reconstruct import reconstruct

    counts = {"cam01": 5, "cam02": 9} if case == "different frame counts" else {"cam01": 4, "cam02": 4}
    root = _grey_videos(tmp_path / "s", counts, pose2sim_demo)
    with pytest.raises(PolyposeError) as err:
        reconstruct(open_session([root]))
    msg = str(err.value)
    assert str(root) in msg and ("--frames 0:5" in msg if case == "different frame counts" else "nobody" in msg), msg


@pytest.mark.parametrize("args, named", [
    (["--gt", "/nonexistent/gt.txt"], "/nonexistent/gt.txt"),
    (["--data", "/nonexistent"], "/nonexistent/shelf"),
    (["--calibration", "/nonexistent/calib.toml"], "/nonexistent/calib.toml"),
])
def test_eval_shelf_with_a_missing_file_prints_one_line(args, named, data_dir):
    import subprocess
    import sys

    extra = [] if "--data" in args else ["--data", str(data_dir)]
    r = subprocess.run([sys.executable, "-m", "polypose.cli", "eval", "shelf", *args, *extra], capture_output=True,
                       text=True, timeout=120)
    out = (r.stderr + r.stdout).strip().splitlines()
    assert r.returncode == 2 and "Traceback" not in r.stderr + r.stdout, r.stderr[-1000:]
    assert len(out) == 1 and named in out[0], out
