"""Where the sample data lives, what is there, and fetching it from its public origins.

The folder is `RETARGET_DATA`, else the user data folder `~/.local/share/rgbd-retarget/data` (where
`retarget data fetch` writes by default). `app/manifest.json` lists every file with its origin, SHA-256 and licence.
"""

from __future__ import annotations

import hashlib
import json
import os
import urllib.request
from pathlib import Path

from rgbd_retarget.keyshapes.errors import InputError

MANIFEST = Path(__file__).with_name("manifest.json")
ICT_SUBDIR = "source/ict-facekit"
PARTIAL = ".partial"  # downloads cut off, kept under the data folder to be resumed


def default_user_data() -> Path:
    return Path(os.environ.get("XDG_DATA_HOME") or Path.home() / ".local" / "share") / "rgbd-retarget" / "data"


def data_dir() -> Path:
    """The sample-data folder in use (it may not exist yet)."""
    env = os.environ.get("RETARGET_DATA")
    return Path(env) if env else default_user_data()


def manifest() -> list[dict]:
    return json.loads(MANIFEST.read_text())["files"]


def ict_dir() -> Path:
    """The ICT-FaceKit folder, or a clear error saying how to get it."""
    path = data_dir() / ICT_SUBDIR
    if not (path / "generic_neutral_mesh.obj").is_file():
        raise InputError(
            f"no ICT-FaceKit source model in {path}; set RETARGET_DATA to the sample-data folder "
            "or run 'retarget data fetch'"
        )
    return path


def _model(relative: str, what: str, instead: str) -> Path:
    """A model file in the data folder, or a clear error naming `what` it is and the flag that does `instead`."""
    path = data_dir() / "models" / relative
    if not path.is_file():
        raise InputError(f"no {what} at {path}; set RETARGET_DATA to the sample-data folder or run "
                         f"'retarget data fetch' (or use {instead})")
    return path


def gaze_model() -> Path:
    """OpenSeeFace's pupil network (BSD-2-Clause), or a clear error saying how to get it."""
    return _model("openseeface/mnv3_gaze32_split_opt.onnx", "pupil network", "--pupils disc")


def face_landmarker_model() -> Path:
    """MediaPipe's Face Landmarker (Apache-2.0), or a clear error saying how to get it."""
    return _model("mediapipe/face_landmarker.task", "MediaPipe face landmarker", "--landmarks dlib")


def avatar_path(name: str) -> Path:
    """The mesh of a sample avatar (demosthenes, goathead, nefertiti)."""
    folder = data_dir() / "avatars" / name
    meshes = sorted(folder.glob("*.obj"))
    if not meshes:
        raise InputError(f"no sample avatar {name!r} in {folder.parent}; run 'retarget data' to see what is there")
    return meshes[0]


def status(root: Path | None = None, verify: bool = False) -> list[tuple[dict, str]]:
    """(entry, state) per manifest file; state is 'ok', 'missing', 'size differs' or 'checksum differs'."""
    root = data_dir() if root is None else Path(root)
    out = []
    for entry in manifest():
        path = root / entry["path"]
        if not path.is_file():
            state = "missing"
        elif path.stat().st_size != entry["bytes"]:
            state = "size differs"
        elif verify and _sha256(path) != entry["sha256"]:
            state = "checksum differs"
        else:
            state = "ok"
        out.append((entry, state))
    return out


def mirror_of(mirror: str | None = None) -> str | None:
    """The base URL to fetch from instead of each file's origin: `mirror`, else `RETARGET_DATA_MIRROR`."""
    return (mirror or os.environ.get("RETARGET_DATA_MIRROR") or "").rstrip("/") or None


def fetch(dest: Path | None = None, mirror: str | None = None, progress=None) -> int:
    """Download every missing or wrong file, check its SHA-256, put it in place whole. Returns the count fetched.

    `mirror` (default `RETARGET_DATA_MIRROR`) replaces each file's origin with ``mirror/<path>`` (a copy of the
    data folder served over HTTP). A download cut off is kept in `dest/.partial/` and resumed from where it
    stopped by the next fetch (an HTTP range request; a server that ignores it sends the file whole again).
    `progress(path, done_bytes)` is called as bytes arrive, the bytes counted over all files (default:
    `Transfer`'s bar).
    """
    from rgbd_retarget.app.progress import Transfer

    dest = data_dir() if dest is None else Path(dest)
    mirror = mirror_of(mirror)
    todo = [entry for entry, state in status(dest, verify=True) if state != "ok"]
    meter = progress or Transfer(sum(e["bytes"] for e in todo))
    done = 0
    for entry in todo:
        url = f"{mirror}/{entry['path']}" if mirror else entry["url"]
        for got in _download(url, dest, entry):
            meter(entry["path"], done + got)
        done += entry["bytes"]
    if progress is None:
        meter.done()
    return len(todo)


def _download(url: str, dest: Path, entry: dict):
    """Fetch one manifest entry into `dest` through its partial file, yielding the bytes it holds so far; the
    file reaches its place only whole and with the manifest's SHA-256."""
    import http.client
    import urllib.error

    partial = dest / PARTIAL / entry["path"]
    have = partial.stat().st_size if partial.is_file() else 0
    if have > entry["bytes"]:
        partial.unlink()
        have = 0
    yield have
    if have < entry["bytes"] or not partial.is_file():
        request = urllib.request.Request(url, headers={"Range": f"bytes={have}-"} if have else {})
        try:
            with urllib.request.urlopen(request, timeout=60) as response:
                if response.status != 206:  # the server sends it whole
                    have = 0
                partial.parent.mkdir(parents=True, exist_ok=True)
                with open(partial, "ab" if have else "wb") as out:
                    while block := response.read(1 << 16):
                        out.write(block)
                        have += len(block)
                        yield have
                if have < entry["bytes"]:
                    raise ConnectionError("the connection closed early")
        except urllib.error.HTTPError as exc:
            raise InputError(f"cannot fetch {entry['path']} from {url} (HTTP {exc.code} {exc.reason}); "
                             f"{_what_to_do(url)}") from None
        except (OSError, http.client.HTTPException) as exc:
            reason = getattr(exc, "reason", None) or str(exc) or exc.__class__.__name__
            where = f" (stopped at {have / 1e6:.1f} of {entry['bytes'] / 1e6:.1f} MB; run it again to resume)" \
                if have else ""
            raise InputError(f"cannot fetch {entry['path']} from {url}: {reason}{where}; {_what_to_do(url)}") \
                from None
    digest = _sha256(partial)
    if digest != entry["sha256"]:
        partial.unlink()
        raise InputError(f"{url}: SHA-256 {digest[:12]}... does not match the manifest's {entry['sha256'][:12]}...; "
                         "nothing was written (is the mirror a copy of this manifest's files?)")
    (dest / entry["path"]).parent.mkdir(parents=True, exist_ok=True)
    os.replace(partial, dest / entry["path"])


def _what_to_do(url: str) -> str:
    origin = url.split("/")[2] if "://" in url else url
    return (f"check that {origin} is reachable, or fetch from a copy of the data with --mirror URL or "
            "RETARGET_DATA_MIRROR=URL (a folder of the manifest's paths served over HTTP)")


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()
