import json

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from rgbd_retarget.keyshapes import InputError, Landmarks, load_landmarks, save_landmarks
from rgbd_retarget.keyshapes.landmarks import NAMES, PARTS

FACES = np.array([[i, i + 1, i + 2] for i in range(100)])


def test_scheme_has_51_named_points_in_six_parts():
    assert len(NAMES) == 51
    assert sorted(np.concatenate(list(PARTS.values())).tolist()) == list(range(51))
    assert NAMES[0].endswith("(dlib 17)") and NAMES[-1].endswith("(dlib 67)")


@settings(max_examples=30, deadline=None)
@given(st.lists(st.integers(0, 101), min_size=51, max_size=51, unique=True), st.sampled_from(["json", "txt"]))
def test_vertex_landmarks_round_trip(tmp_path_factory, idx, kind):
    path = tmp_path_factory.mktemp("lm") / f"l.{kind}"
    if kind == "txt":
        path.write_text(" ".join(map(str, idx)))
    else:
        save_landmarks(path, Landmarks.from_vertices(idx, FACES))
    marks = load_landmarks(path, FACES, 102)
    np.testing.assert_array_equal(marks.vertex, idx)
    v = np.random.default_rng(0).normal(size=(102, 3))
    np.testing.assert_allclose(marks.positions(v, FACES), v[idx])


def test_barycentric_points_round_trip(tmp_path):
    doc = {"scheme": "dlib51", "points": [{"face": i, "bary": [0.2, 0.3, 0.5]} for i in range(51)]}
    path = tmp_path / "l.json"
    path.write_text(json.dumps(doc))
    marks = load_landmarks(path, FACES, 102)
    save_landmarks(tmp_path / "again.json", marks)
    assert json.loads((tmp_path / "again.json").read_text()) == doc


@pytest.mark.parametrize("text,message", [
    (" ".join(map(str, range(50))), "expected 51 landmarks .* found 50"),
    (" ".join(map(str, list(range(50)) + [3])), r"dlib 20\) and .*\(dlib 67\) are the same point of the mesh \(vertex 3\)"),
    (" ".join(map(str, list(range(50)) + [500])), "out of range"),
    ("1 2 three", "whitespace-separated vertex indices"),
    ('{"points": [{"face": 1000, "bary": [1, 0, 0]}' + ', {"face": 1, "bary": [1, 0, 0]}' * 50 + "]}", "face 1000"),
    ('{"points": ' + json.dumps([{"face": 3, "bary": [0.2, 0.3, 0.5]}] * 51) + "}", "same point of the mesh .face 3."),
    ('{"points": [{"face": 1, "bary": [0.5, 0.6, 0.5]}]}', "expected 51"),
    ('{"scheme": "dlib68", "points": []}', "not supported"),
    ("{not json", "not a landmark file"),
    ('{"points": [{"vertex": 1}, null]}', r"right brow 2 \(outer to inner\) \(dlib 18\) is null \(not placed\); place the rest with 'retarget landmarks fit"),
])
def test_bad_landmark_files(tmp_path, text, message):
    path = tmp_path / ("l.json" if text.startswith("{") else "l.txt")
    path.write_text(text)
    with pytest.raises(InputError, match=message):
        load_landmarks(path, FACES, 102)


def test_missing_landmark_file(tmp_path):
    with pytest.raises(InputError, match="cannot read landmark file"):
        load_landmarks(tmp_path / "none.json", FACES, 102)
