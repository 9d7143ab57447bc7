import io
from pathlib import Path

import pytest

from rgbd_retarget.app import data
from rgbd_retarget.app.progress import Transfer
from rgbd_retarget.keyshapes import InputError


def test_data_status_finds_the_sample_data():
    states = data.status()
    assert states and all(s == "ok" for _, s in states), [e["path"] for e, s in states if s != "ok"]


def test_fetch_downloads_checks_and_writes_everything(tmp_path, data_server, monkeypatch):
    dest = tmp_path / "data"
    monkeypatch.setenv("RETARGET_DATA_MIRROR", data_server.url)  # as `make demo` is given one
    n = data.fetch(dest, progress=lambda *_: None)
    assert n == len(data.manifest())
    assert all(s == "ok" for _, s in data.status(dest, verify=True))
    assert not any((dest / data.PARTIAL).rglob("*.*"))
    assert data.fetch(dest, progress=lambda *_: None) == 0  # nothing left to do


def test_a_download_cut_off_is_resumed_where_it_stopped(tmp_path, data_server, monkeypatch):
    entry = max(data.manifest()[:20], key=lambda e: e["bytes"])
    monkeypatch.setattr(data, "manifest", lambda: [entry])
    data_server.cut[entry["path"]] = entry["bytes"] // 3
    with pytest.raises(InputError, match=r"stopped at .* of .* MB; run it again to resume"):
        data.fetch(tmp_path, mirror=data_server.url, progress=lambda *_: None)
    assert not (tmp_path / entry["path"]).exists()  # nothing half-written where the data goes
    seen = []
    assert data.fetch(tmp_path, mirror=data_server.url, progress=lambda path, done: seen.append(done)) == 1
    assert data_server.requests == [(entry["path"], 0), (entry["path"], entry["bytes"] // 3)]
    assert seen[0] == entry["bytes"] // 3 and seen[-1] == entry["bytes"]
    assert data.status(tmp_path, verify=True)[0][1] == "ok"


def test_the_bar_shows_bytes_rate_time_left_and_the_file():
    class Terminal(io.StringIO):
        def isatty(self):
            return True

    shown = Terminal()
    bar = Transfer(4_000_000, stream=shown)
    bar("source/ict-facekit/jawOpen.obj", 1_000_000)
    bar("source/ict-facekit/jawOpen.obj", 4_000_000)
    bar.done()
    last = shown.getvalue().split("\r")[-1]
    assert "4.0/4.0 MB" in last and "MB/s" in last and "s left" in last and "jawOpen.obj" in last


def test_fetch_refuses_a_corrupt_download_and_writes_nothing(tmp_path, data_server, monkeypatch):
    entry = next(e for e in data.manifest() if e["path"].endswith("LICENSE"))
    monkeypatch.setattr(data, "manifest", lambda: [{**entry, "sha256": "0" * 64}])
    with pytest.raises(InputError, match="does not match the manifest"):
        data.fetch(tmp_path, mirror=data_server.url, progress=lambda *_: None)
    assert not any(p.is_file() for p in Path(tmp_path).rglob("*"))


def test_an_unreachable_mirror_is_one_line_and_nothing_written(tmp_path, monkeypatch, capsys):
    from rgbd_retarget.app.cli import main

    entry = data.manifest()[0]
    monkeypatch.setattr(data, "manifest", lambda: [entry])
    monkeypatch.setenv("RETARGET_DATA_MIRROR", "http://127.0.0.1:9")
    assert main(["data", "fetch", "--dest", str(tmp_path / "data")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("retarget: error: cannot fetch " + entry["path"]), err
    assert "http://127.0.0.1:9/" in err[0] and "RETARGET_DATA_MIRROR" in err[0]
    assert not (tmp_path / "data").exists()
