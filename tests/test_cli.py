import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from rgbd_retarget.app.cli import main
from rgbd_retarget.keyshapes import BlendshapeModel, InputError
from rgbd_retarget.keyshapes.files.model_io import save_model

ROOT = Path(__file__).resolve().parents[1]


def run(capsys, *argv):
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def test_info_on_a_mesh_and_a_rig(tmp_path, capsys):
    p = tmp_path / "t.obj"
    p.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 2 3\nf 1 2 4\n")
    code, out, _ = run(capsys, "info", p)
    assert code == 0 and "4 vertices, 2 triangles, 0 key shapes" in out and "boundary_edges" in out
    rig = tmp_path / "r.npz"
    save_model(rig, BlendshapeModel(np.eye(3), [[0, 1, 2]], np.ones((1, 3, 3)), ["jawOpen"]))
    code, out, _ = run(capsys, "info", rig)
    assert code == 0 and "jawOpen" in out


def test_info_on_a_landmark_file(tmp_path, capsys):
    mesh = tmp_path / "strip.obj"
    mesh.write_text("".join(f"v {i} {i % 2} 0\n" for i in range(60)) + "".join(f"f {i} {i+1} {i+2}\n" for i in range(1, 59)))
    lm = tmp_path / "l.txt"
    lm.write_text(" ".join(map(str, range(51))))
    code, out, _ = run(capsys, "info", lm, "--mesh", mesh)
    assert code == 0 and "51 landmarks" in out and "mouth" in out


@pytest.mark.parametrize("argv,message", [
    (["info", "/nonexistent/mesh.obj"], "no such file"),
    (["info", "landmarks.txt"], "--mesh"),
])
def test_bad_input_is_one_line_and_status_2(capsys, argv, message):
    code, out, err = run(capsys, *argv)
    assert code == 2
    assert err.count("\n") == 1 and message in err and "Traceback" not in err


def test_console_script_exits_2_without_traceback(tmp_path):
    bad = tmp_path / "bad.obj"
    bad.write_text("v nan 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    proc = subprocess.run([sys.executable, "-m", "rgbd_retarget.app", "info", str(bad)], capture_output=True, text=True,
                          cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert proc.returncode == 2
    assert proc.stderr.strip().startswith("retarget: error:") and "Traceback" not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1


def test_keyshapes_verb_writes_a_rig_and_a_report(tmp_path, capsys, skin, monkeypatch):
    """A scan as MeshLab writes it (a PLY in centimetres with texture coordinates per face corner, so the loader
    splits its vertices at the charts' seams) with its own landmark file by the file's vertex indices: `info`
    counts the file's vertices, `landmarks auto` writes points that name the face's places in the file's
    numbering, and `keyshapes` gives the rig in the file's vertex order and count, right against self-transfer."""
    import json

    import trimesh
    from avatar_files import corner_charts, write_meshlab_ply

    from rgbd_retarget.keyshapes.files.model_io import load_model
    from rgbd_retarget.keyshapes.landmarks import load_landmarks

    mesh = tmp_path / "avatar.ply"
    write_meshlab_ply(mesh, skin.neutral * 100, skin.faces, corner_charts(skin.neutral, skin.faces))
    marks = tmp_path / "avatar.txt"  # 51 vertex indices into the file's vertices, as the paper's own files are
    marks.write_text(" ".join(map(str, skin.landmarks.vertex)) + "\n")
    code, out, err = run(capsys, "info", mesh)
    assert code == 0 and f"{mesh}: {skin.n_vertices} vertices" in out and "landmark files count the file's" in out

    code, _, err = run(capsys, "landmarks", "auto", mesh, "-o", tmp_path / "auto.json")
    assert code == 0, err
    file_mesh = tmp_path / "file.obj"  # the file's vertices and faces as they are, read without the loader's split
    trimesh.Trimesh(skin.neutral * 100, skin.faces, process=False).export(file_mesh)
    as_listed = load_model(file_mesh)
    auto = load_landmarks(tmp_path / "auto.json", as_listed.faces, as_listed.n_vertices)
    eye_span = np.linalg.norm(np.subtract(*skin.landmark_positions()[[19, 28]])) * 100  # outer eye corners
    error = np.linalg.norm(auto.positions(as_listed.neutral, as_listed.faces) - 100 * skin.landmark_positions(),
                           axis=1)
    assert np.median(error) < 0.1 * eye_span, np.median(error) / eye_span

    code, out, err = run(capsys, "keyshapes", mesh, "--landmarks", marks, "-o", tmp_path / "rig.npz",
                         "--report", tmp_path / "report.json")
    assert code == 0, err
    rig = load_model(tmp_path / "rig.npz")
    assert rig.n_shapes == 57 and rig.n_vertices == skin.n_vertices and rig.deltas.dtype == np.float32
    np.testing.assert_allclose(rig.neutral, skin.neutral * 100, atol=1e-5)  # the file prints 6 decimals
    np.testing.assert_array_equal(rig.faces, skin.faces)
    i = rig.index("jawOpen")
    np.testing.assert_allclose(rig.deltas[i] / 100, skin.deltas[i], atol=2e-4)
    report = json.loads((tmp_path / "report.json").read_text())
    assert report["avatar"]["vertices"] == skin.n_vertices < report["avatar"]["loaded_vertices"]
    assert set(report["timings_s"]) >= {"align", "register", "correspond", "factorise", "transfer"}
    assert report["shapes"]["eyeBlink_L"]["eyelid_gap_ratio"] < 0.2
    assert "eyeBlink_L" in out and f"on {skin.n_vertices} vertices" in out
    assert set(report["files_s"]) == {"read", "write"} and "files read in" in out

    code, _, err = run(capsys, "keyshapes", mesh, "--landmarks", marks, "-o", tmp_path / "rig.fbx")
    assert code == 2 and ".glb, .vrm or .npz" in err
    assert not (tmp_path / "rig.fbx").exists()

    # the file is written by a child while the report is made: where the report fails, no file is left, nor a
    # temporary one
    def broken(*_):
        raise InputError("the report failed")

    monkeypatch.setattr("rgbd_retarget.keyshapes.method.pipeline.shape_report", broken)
    code, _, err = run(capsys, "keyshapes", mesh, "--landmarks", marks, "-o", tmp_path / "again.npz")
    assert code == 2 and "the report failed" in err
    assert not [p.name for p in tmp_path.iterdir() if "again" in p.name]
