"""Exports read back by independent readers: TRC (parsed from OpenSim's format description), C3D (ezc3d and the
``c3d`` package), CSV, the JSON schema, calibrations (aniposelib for TOML, polypose's readers), rerun."""

from __future__ import annotations

import csv
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from polypose.io.calibration import (
    read_calibration,
    write_opencv_calibration,
    write_toml_calibration,
)
from polypose.io.export import ZUP_TO_YUP, ExportError, export, write_c3d, write_csv, write_trc
from polypose.io.mocap import read_bvh
from polypose.io.reconstruction import write_reconstruction
from polypose.reconstruction import JointStatus, Reconstruction
from polypose.skeleton import COCO17
from polypose.testing import random_people, random_points, random_rig


def _recon(rng: np.random.Generator, T: int = 12, P: int = 2) -> Reconstruction:
    people = np.stack([random_people(rng, P) + [0.01 * t, 0, 0] for t in range(T)])  # (T, P, 17, 3)
    people[3, 0, 5] = np.nan  # a missing joint
    people[:, 1][:4] = np.nan  # person 1 appears at frame 4
    ok = np.isfinite(people).all(-1)
    status = np.where(ok, JointStatus.TRIANGULATED, JointStatus.MISSING).astype(np.int8)
    conf = np.where(ok, rng.uniform(0.3, 1.0, ok.shape), 0.0)
    return Reconstruction(COCO17, np.arange(100, 100 + T), 30.0, np.array([4, 9]), people, conf, status,
                          np.where(ok, 1.0, np.nan), ok.astype(np.int32) * 3, random_rig(rng, 3), {"test": True})


def _parse_trc(path: Path) -> tuple[dict[str, str], list[str], np.ndarray]:
    """A TRC reader written from OpenSim's description: 3 header lines, marker names (every third column), the
    X/Y/Z labels, a blank line, then Frame#, Time and 3 values per marker; an empty field is a missing value."""
    lines = path.read_text().split("\n")
    assert lines[0].split("\t")[:3] == ["PathFileType", "4", "(X/Y/Z)"]
    header = dict(zip(lines[1].split("\t"), lines[2].split("\t"), strict=True))
    names = [n for n in lines[3].split("\t")[2:] if n]
    assert lines[4].split("\t")[2:5] == ["X1", "Y1", "Z1"] and lines[5] == ""
    rows = [ln.split("\t") for ln in lines[6:] if ln]
    values = np.array([[float(v) if v else np.nan for v in r[2:]] for r in rows]).reshape(len(rows), len(names), 3)
    assert [int(r[0]) for r in rows] == list(range(1, len(rows) + 1))
    return header, names, values


def test_trc_round_trip(tmp_path, rng):
    recon = _recon(rng)
    paths = write_trc(recon, tmp_path / "walk.trc")
    assert [p.name for p in paths] == ["walk_p4.trc", "walk_p9.trc"]
    header, names, values = _parse_trc(paths[0])
    assert header["DataRate"] == "30" and header["NumFrames"] == "12" and header["Units"] == "m"
    assert names == list(COCO17.joints)
    back = values @ ZUP_TO_YUP  # y up → z up
    np.testing.assert_allclose(back, recon.points_3d[:, 0], atol=1e-6)  # NaN where missing, both sides
    _, _, v2 = _parse_trc(write_trc(recon, tmp_path / "one.trc", person=9, axes="zup")[0])
    np.testing.assert_allclose(v2, recon.points_3d[:, 1], atol=1e-6)
    assert np.isnan(v2[:4]).all()


@pytest.mark.filterwarnings("ignore:No analog data found")
def test_c3d_read_back_by_two_readers(tmp_path, rng):
    import c3d
    import ezc3d

    recon = _recon(rng)
    path = write_c3d(recon, tmp_path / "walk.c3d")
    r = ezc3d.c3d(str(path))
    labels = r["parameters"]["POINT"]["LABELS"]["value"]
    assert labels[0] == "p4_nose" and len(labels) == 2 * 17
    assert r["parameters"]["POINT"]["RATE"]["value"][0] == 30.0 and r["parameters"]["POINT"]["UNITS"]["value"] == ["m"]
    pts = r["data"]["points"][:3].transpose(2, 1, 0).reshape(12, 2, 17, 3) @ ZUP_TO_YUP
    res = r["data"]["meta_points"]["residuals"][0].T.reshape(12, 2, 17)
    ok = np.isfinite(recon.points_3d).all(-1)
    np.testing.assert_allclose(pts[ok], recon.points_3d[ok], atol=1e-5)  # float32 in the file
    assert np.isnan(pts[~ok]).all() and (res[~ok] < 0).all()  # missing = invalid
    np.testing.assert_allclose(res[ok], 1 - recon.confidence[ok], atol=0.0051)  # stored to 0.01
    with path.open("rb") as f:  # the pure-python reader agrees
        frames = [p for _, p, _ in c3d.Reader(f).read_frames()]
    other = np.stack(frames)  # (T, S*J, 5): x y z residual cameras
    np.testing.assert_allclose((other[:, :, :3].reshape(12, 2, 17, 3) @ ZUP_TO_YUP)[ok], recon.points_3d[ok],
                               atol=1e-5)
    assert (other[:, :, 3].reshape(12, 2, 17)[~ok] == -1).all()


def test_csv_and_json_schema(tmp_path, rng):
    import jsonschema

    recon = _recon(rng)
    rows = list(csv.DictReader(write_csv(recon, tmp_path / "p.csv").open()))
    assert len(rows) == int(np.isfinite(recon.points_3d).all(-1).sum())
    r = rows[-1]
    t, p, j = int(r["frame"]) - 100, [4, 9].index(int(r["person"])), COCO17.index(r["joint"])
    np.testing.assert_allclose([float(r["x"]), float(r["y"]), float(r["z"])], recon.points_3d[t, p, j], atol=1e-6)
    assert r["status"] == "triangulated"
    schema = json.loads((Path(__file__).parents[1] / "src/polypose/io/reconstruction.schema.json").read_text())
    doc = json.loads(write_reconstruction(recon, tmp_path / "r.json").read_text())
    jsonschema.validate(doc, schema)
    doc["units"] = "cm"
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(doc, schema)
    files = export(recon, "json", tmp_path / "only9.json", person=9)
    assert json.loads(files[0].read_text())["person_ids"] == [9]


def test_bad_exports_name_the_problem_and_write_nothing(tmp_path, rng):
    recon = _recon(rng)
    with pytest.raises(ExportError, match=r"no person with id 5.*\[4, 9\]"):
        write_trc(recon, tmp_path / "x.trc", person=5)
    empty = Reconstruction(COCO17, np.arange(3), 30.0, np.zeros(0, np.int64), np.zeros((3, 0, 17, 3)),
                           np.zeros((3, 0, 17)), np.zeros((3, 0, 17), np.int8), np.zeros((3, 0, 17)),
                           np.zeros((3, 0, 17), np.int32))
    with pytest.raises(ExportError, match="no people"):
        write_c3d(empty, tmp_path / "e.c3d")
    (tmp_path / "afile").write_text("x")
    with pytest.raises(ExportError, match="cannot create the folder"):
        write_csv(recon, tmp_path / "afile" / "sub" / "p.csv")
    with pytest.raises(ExportError, match="unknown format"):
        export(recon, "fbx", tmp_path / "p.fbx")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["afile"]  # no partial output anywhere


def test_calibrations_out_are_read_back(tmp_path, rng):
    from aniposelib.cameras import CameraGroup

    rig = random_rig(rng, n_cameras=3, distortion=True)
    X = random_points(rng, 50)
    a, _ = write_opencv_calibration(rig, tmp_path / "easymocap")
    np.testing.assert_allclose(read_calibration(a).project(X), rig.project(X), atol=1e-6)
    flat = type(rig)(tuple(type(c)(c.name, c.K, np.r_[c.dist[:4], 0.0], c.R_cam_from_world, c.t_cam_from_world,
                                   c.image_size) for c in rig))
    write_toml_calibration(flat, tmp_path / "calib.toml")
    group = CameraGroup.load(str(tmp_path / "calib.toml"))  # aniposelib's own loader
    theirs = group.project(X)  # (C, N, 2), with the distortion
    np.testing.assert_allclose(theirs, flat.project(X), atol=1e-4)
    assert group.get_names() == flat.names


def test_rerun_recording(tmp_path, rng):
    from polypose.viz.rerun import write_rerun

    recon = _recon(rng)
    path = write_rerun(recon, tmp_path / "r.rrd")
    out = subprocess.run([sys.executable, "-m", "rerun", "rrd", "print", str(path)], capture_output=True, text=True,
                         timeout=120, env={"RERUN_ANALYTICS": "0", "PATH": "/usr/bin:/bin"})
    rows: dict[str, int] = {}
    for m in re.finditer(r"with (\d+) rows .* - (/\S+)", out.stdout):
        rows[m.group(2)] = rows.get(m.group(2), 0) + int(m.group(1))
    assert rows.get("/world/people/4/joints") == 12 and rows.get("/world/people/9/joints") == 8
    assert any(k.startswith("/world/cameras/cam00") for k in rows)


def test_view_cli_writes_a_recording(tmp_path, rng):
    """`polypose view RECON.json --out R.rrd`: the recording holds every person's joints and the cameras."""
    recon = _recon(rng)
    write_reconstruction(recon, tmp_path / "r.json")
    env = {**os.environ, "RERUN_ANALYTICS": "0"}
    env.pop("DISPLAY", None)
    out = subprocess.run([sys.executable, "-m", "polypose.cli", "view", str(tmp_path / "r.json"), "--out",
                          str(tmp_path / "v.rrd")], capture_output=True, text=True, timeout=300, env=env)
    assert out.returncode == 0 and "rerun recording" in out.stdout, out.stderr
    printed = subprocess.run([sys.executable, "-m", "rerun", "rrd", "print", str(tmp_path / "v.rrd")],
                             capture_output=True, text=True, timeout=120, env={"RERUN_ANALYTICS": "0",
                                                                                "PATH": "/usr/bin:/bin"})
    rows: dict[str, int] = {}
    for m in re.finditer(r"with (\d+) rows .* - (/\S+)", printed.stdout):
        rows[m.group(2)] = rows.get(m.group(2), 0) + int(m.group(1))
    assert rows.get("/world/people/4/joints") == 12 and rows.get("/world/people/9/joints") == 8
    assert {f"/world/cameras/{c.name}" for c in recon.rig} <= set(re.findall(r" - (/\S+)", printed.stdout))


def test_export_cli(tmp_path, rng):
    recon = _recon(rng)
    write_reconstruction(recon, tmp_path / "r.json")
    run = [sys.executable, "-m", "polypose.cli"]
    out = subprocess.run([*run, "export", str(tmp_path / "r.json"), "--format", "c3d", "--out", str(tmp_path / "r.c3d")],
                         capture_output=True, text=True)
    assert out.returncode == 0 and (tmp_path / "r.c3d").stat().st_size > 1000, out.stderr
    out = subprocess.run([*run, "export", str(tmp_path / "r.json"), "--format", "bvh", "--out", str(tmp_path / "r.bvh"),
                          "--person", "4"], capture_output=True, text=True)
    assert out.returncode == 0 and (tmp_path / "r.bvh").read_text().startswith("HIERARCHY"), out.stderr
    out = subprocess.run([*run, "export", str(tmp_path / "r.json"), "--format", "fbx", "--out", str(tmp_path / "r.fbx")],
                         capture_output=True, text=True)
    assert out.returncode == 2 and "unknown format" in out.stderr and not (tmp_path / "r.fbx").exists()
    write_toml_calibration(type(recon.rig)(tuple(type(c)(c.name, c.K, np.r_[c.dist[:4], 0.0], c.R_cam_from_world,
                                                         c.t_cam_from_world, c.image_size) for c in recon.rig)),
                           tmp_path / "c.toml")
    out = subprocess.run([*run, "convert-calibration", str(tmp_path / "c.toml"), "--to", "opencv", "--out",
                          str(tmp_path / "ocv")], capture_output=True, text=True)
    assert out.returncode == 0 and (tmp_path / "ocv" / "extri.yml").is_file(), out.stderr


def test_make_demo_leaves_exports_that_read_back(tmp_path, pose2sim_multi, blazepose_models):
    import ezc3d
    from typer.testing import CliRunner

    from polypose.cli import app
    from polypose.io.reconstruction import read_reconstruction

    r = CliRunner().invoke(app, ["demo", "--out", str(tmp_path)])
    assert r.exit_code == 0, r.output
    recon = read_reconstruction(tmp_path / "reconstruction.json")
    for slot, pid in enumerate(recon.person_ids):
        header, names, values = _parse_trc(tmp_path / f"demo_p{pid}.trc")
        assert names == list(recon.skeleton.joints) and int(header["NumFrames"]) == len(recon.frames)
        np.testing.assert_allclose(values @ ZUP_TO_YUP, recon.points_3d[:, slot], atol=1e-6)
    c = ezc3d.c3d(str(tmp_path / "demo.c3d"))
    assert c["data"]["points"].shape == (4, len(recon.person_ids) * len(recon.skeleton), len(recon.frames))
    from polypose.body.model import JOINTS
    from polypose.sim.motion import forward_kinematics as mocap_fk

    shared = [n for n in JOINTS if n in recon.skeleton.joints]  # hips, knees, ankles, shoulders, elbows, wrists
    assert len(shared) == 12
    bones = recon.skeleton.bone_indices
    for slot, pid in enumerate(recon.person_ids):  # BVH → forward kinematics → the reconstruction's joints
        lengths = np.linalg.norm(recon.points_3d[:, slot, bones[:, 0]] - recon.points_3d[:, slot, bones[:, 1]], axis=-1)
        assert np.nanmax(np.nanstd(lengths, axis=0)) < 1e-3  # one skeleton per person (rigid bones)
        m = read_bvh(tmp_path / f"demo_p{pid}.bvh")
        P = (mocap_fk(m)[0] * 0.01) @ ZUP_TO_YUP
        err = np.linalg.norm(P[:, [m.names.index(n) for n in shared]]
                             - recon.points_3d[:, slot, [recon.skeleton.index(n) for n in shared]], axis=-1)
        # issue 10's 1 cm: measured median 0.3-0.7 mm, 99.6-100 % within 1 cm, worst 13 mm (a hip, 5 of 1200)
        assert np.isfinite(err).mean() > 0.9 and np.nanmean(err < 0.01) >= 0.99 and np.nanmedian(err) < 0.002
    # the new user's next step: `polypose edit OUT` opens the demo's reconstruction over its videos
    from polypose.app.sessions import open_editing_session

    ws = open_editing_session(tmp_path)
    assert ws.folder == tmp_path / "edit" and len(ws.camera_names) == 4
    assert ws.people == {int(p): len(recon.frames) for p in recon.person_ids}  # both people, every frame
    assert ws.current == int(recon.person_ids[0]) and (ws.folder / f"p{ws.current}" / "edit.sqlite").is_file()
    track = ws.person(ws.current).session.track
    assert track.rig is not None and track.n_frames == len(recon.frames)
    w, h = track.rig[2].image_size
    assert ws.media.rgb(0, 2).shape == (h, w, 3)
    # the body sits on the reconstruction's first person (the body fit's error, not the edit's)
    from polypose.body.fit import skeleton_from_body

    fitted = skeleton_from_body(track.positions(), recon.skeleton)
    err = np.linalg.norm(fitted - recon.points_3d[:, 0], axis=-1)
    assert np.nanmedian(err) < 0.03
