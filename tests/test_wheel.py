"""The wheel is the product: built from the checkout's files as a build machine has them, installed into a fresh
venv beside the checkout's, it carries every verb and the viewer's libraries under its one import name, and
`retarget view` serves a VRM that three-vrm loads with every request answered."""

import ast
import importlib.metadata
import json
import os
import re
import shutil
import site
import subprocess
import sys
import venv
import zipfile
from pathlib import Path

import cv2
import pytest

from rgbd_retarget.app.data import data_dir

ROOT = Path(__file__).resolve().parents[1]
TOPS = ("app", "keyshapes", "render", "tracking")


@pytest.fixture(scope="module")
def checkout(tmp_path_factory) -> Path:
    """The checkout's files as git lists them (a clean clone's), in a folder of their own."""
    src = tmp_path_factory.mktemp("src")
    listed = subprocess.run(["git", "ls-files", "-co", "--exclude-standard"], cwd=ROOT, capture_output=True,
                            text=True, check=True).stdout.split()
    for name in listed:
        if (ROOT / name).is_file():
            (src / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(ROOT / name, src / name)
    return src


@pytest.fixture(scope="module")
def wheel(checkout, tmp_path_factory) -> Path:
    """The wheel built from the checkout's files plus the lock file's node_modules (what `npm ci` gives a build
    machine): no viewer-lib, so the build itself collects the pages' libraries."""
    src = checkout
    shutil.copytree(ROOT / "app" / "web" / "node_modules", src / "app" / "web" / "node_modules", symlinks=True)
    assert not (src / "app" / "avatars" / "viewer-lib").exists()
    dist = tmp_path_factory.mktemp("dist")
    # no index and no build isolation: the build uses the checkout venv's setuptools and reaches nothing
    subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "--no-index", "--no-build-isolation",
                    "-w", str(dist), str(src)], check=True, capture_output=True)
    return next(dist.glob("rgbd_retarget-*.whl"))


@pytest.fixture(scope="module")
def installed(wheel, tmp_path_factory) -> Path:
    """A fresh venv with the wheel alone; its dependencies are the checkout venv's, seen through a path file
    (installing open3d, OpenCV, depthai and Ray again would take minutes; `test_the_wheel_declares_what_it_imports`
    checks they are the wheel's declared requirements). The checkout's own package is not visible there: its
    editable finder is a path file of the checkout venv's, which a path line does not run."""
    env = tmp_path_factory.mktemp("venv")
    venv.create(env, with_pip=False)
    python = env / "bin" / "python"
    subprocess.run([sys.executable, "-m", "pip", "--python", str(python), "install", "-q", "--no-deps",
                    "--no-index", str(wheel)], check=True, capture_output=True)
    purelib = subprocess.run([python, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                             capture_output=True, text=True, check=True).stdout.strip()
    Path(purelib, "checkout-dependencies.pth").write_text("\n".join(site.getsitepackages()) + "\n")
    return env


def run(env: Path, *args, **kwargs) -> subprocess.CompletedProcess:
    """A command of the fresh venv, from outside the checkout (so nothing is importable from the working folder)."""
    environ = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    return subprocess.run([str(env / "bin" / args[0]), *map(str, args[1:])], cwd=env, env=environ,
                          capture_output=True, text=True, timeout=300, **kwargs)


def test_the_wheel_carries_its_pages_libraries_under_one_import_name(wheel):
    names = zipfile.ZipFile(wheel).namelist()
    assert {n.split("/")[0] for n in names} == {"rgbd_retarget", "-".join(wheel.name.split("-")[:2]) + ".dist-info"}
    lib = "rgbd_retarget/app/avatars/viewer-lib/"
    for f in ("three/build/three.module.js", "three/build/three.core.js", "three/examples/jsm/loaders/GLTFLoader.js",
              "three/examples/jsm/controls/OrbitControls.js", "three-vrm/three-vrm.module.js", "three/LICENSE",
              "three-vrm/LICENSE"):
        assert lib + f in names, f
    assert "rgbd_retarget/app/avatars/viewer.html" in names and "rgbd_retarget/app/manifest.json" in names
    assert not any("node_modules" in n or n.startswith(("app/", "tests/")) for n in names)
    # only what the pages load: three's own tree is hundreds of files
    assert sum(n.startswith(lib) and n.endswith(".js") for n in names) < 12


def test_the_source_distribution_carries_what_its_wheels_build_needs(checkout, tmp_path):
    """A wheel built from the sdist (pip's way where no wheel fits) collects the libraries as a checkout does:
    the collecting script and the lock file travel with it."""
    import tarfile

    built = subprocess.run([sys.executable, "-c", "import sys; from setuptools import build_meta; "
                            "print(build_meta.build_sdist(sys.argv[1]))", str(tmp_path)], cwd=checkout,
                           capture_output=True, text=True, check=True).stdout.split()[-1]
    names = {n.split("/", 1)[1] for n in tarfile.open(tmp_path / built).getnames() if "/" in n}
    assert {"setup.py", "app/web/libraries.py", "app/web/package.json", "app/web/package-lock.json",
            "app/avatars/viewer.html"} <= names


def test_every_verb_runs_from_the_installed_wheel(installed):
    where = run(installed, "python", "-c", "import rgbd_retarget.app.cli as c; print(c.__file__)")
    assert where.returncode == 0, where.stderr
    assert Path(where.stdout.strip()).is_relative_to(installed), where.stdout  # the wheel's, not the checkout's
    for top in TOPS:
        gone = run(installed, "python", "-c", f"import {top}")
        assert gone.returncode != 0 and "ModuleNotFoundError" in gone.stderr, top
    helped = run(installed, "retarget", "--help")
    assert helped.returncode == 0 and all(v in helped.stdout for v in ("keyshapes", "view", "live", "batch"))
    assert run(installed, "retarget", "view", "--help").returncode == 0
    avatar = data_dir() / "avatars" / "demosthenes" / "demosthenes-low-res.obj"
    info = run(installed, "retarget", "info", avatar)
    assert info.returncode == 0 and "vertices" in info.stdout, info.stderr


def test_the_installed_viewer_serves_a_vrm_with_every_request_answered(installed, augmented, browser):
    proc = subprocess.Popen([str(installed / "bin" / "retarget"), "view", str(augmented["vrm1"][0])], cwd=installed,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = proc.stdout.readline()
        url = re.search(r"http://127\.0\.0\.1:\d+/", line)
        assert url, line + proc.stderr.read() if proc.poll() is not None else line
        url = url.group(0)
        page = browser.new_page()
        failed, outside = [], []
        page.on("response", lambda r: r.status == 200 or failed.append((r.url, r.status)))
        # ERR_ABORTED is Chromium's word for a request whose reader let go (seen once on avatar.glb in a page
        # that then loaded it and came up ready): the server's answers are what is checked, with the page's load
        page.on("requestfailed", lambda r: r.failure == "net::ERR_ABORTED" or failed.append((r.url, r.failure)))
        page.on("request", lambda r: r.url.startswith((url, "blob:", "data:")) or outside.append(r.url))
        page.goto(url)
        page.wait_for_function("window.viewer && window.viewer.ready", timeout=90_000)
        assert page.evaluate("window.viewer.vrm") is True and "aa" in page.evaluate("window.viewer.names")
        assert not failed and not outside, (failed, outside)
        page.close()
    finally:
        proc.terminate()
        proc.wait(timeout=10)


def test_the_wheel_declares_what_it_imports(wheel):
    """Every third-party module the package imports comes from a requirement the wheel declares (base or an
    extra), so a fresh `pip install` has it."""
    meta = zipfile.ZipFile(wheel).read(next(n for n in zipfile.ZipFile(wheel).namelist()
                                            if n.endswith("dist-info/METADATA"))).decode()
    declared = {re.split(r"[ ;<>=\[!~]", line.split(":", 1)[1].strip())[0].lower().replace("_", "-")
                for line in meta.splitlines() if line.startswith("Requires-Dist:")}
    imported = set()
    for top in TOPS:
        for path in (ROOT / top).rglob("*.py"):
            if "node_modules" in path.parts or path.parts[-3:-1] == ("app", "web"):
                continue  # app/web/libraries.py runs at build time on the standard library alone
            for node in ast.walk(ast.parse(path.read_text())):
                if isinstance(node, ast.Import):
                    imported |= {a.name.split(".")[0] for a in node.names}
                elif isinstance(node, ast.ImportFrom) and not node.level:
                    imported.add(node.module.split(".")[0])
    third_party = imported - set(sys.stdlib_module_names) - {"rgbd_retarget"}
    providers = importlib.metadata.packages_distributions()
    missing = {}
    for module in sorted(third_party):
        dists = {d.lower().replace("_", "-") for d in providers.get(module, [])}
        if not dists & declared:  # top_level.txt can be wrong (dlib-bin's names its extension alone): the files
            dists = {d.metadata["Name"].lower().replace("_", "-") for d in importlib.metadata.distributions()
                     if re.search(rf"^{module}(/|\.)", d.read_text("RECORD") or "", re.M)}
        if not dists & declared:
            missing[module] = sorted(dists)
    assert not missing, f"imported but not declared (module: distributions): {missing}"
    assert len(third_party) > 10


def test_make_demo_installs_nothing_only_the_tests_use():
    """`make demo` from nothing (every target forced, nothing run) names none of the tests' own tools; `make test`
    adds them."""
    def plan(target):
        return subprocess.run(["make", "-n", "-B", target], cwd=ROOT, capture_output=True, text=True,
                              check=True).stdout.lower()

    demo, test = plan("demo"), plan("test")
    for tool in ("blender", "chromium", "xvfb", "[test"):
        assert tool not in demo and tool in test, tool
    assert "npm ci --omit=dev" in demo and "retarget demo" in demo


def test_make_demo_on_a_fresh_clone_fetches_the_sample_data(checkout, installed, data_server, tmp_path):
    """A clean clone with no data beside it (no ../shared): `make demo` fetches the sample data from the mirror it
    is given, into the user data folder, and runs; a dead mirror is one line and writes nothing. The set-up is the
    wheel's venv (its markers touched: its packages come from PyPI, which no test reaches)."""
    assert not (checkout.parent / "shared").exists()
    for marker in (".debs", ".installed", ".web"):
        (installed / marker).touch()
    data = tmp_path / "rgbd-retarget" / "data"  # the user data folder under XDG_DATA_HOME
    environ = {k: v for k, v in os.environ.items() if k not in ("RETARGET_DATA", "PYTHONPATH", "VIRTUAL_ENV",
                                                               "MAKEFLAGS", "MFLAGS", "MAKELEVEL")}

    def make_demo(mirror):
        return subprocess.run(["make", "demo", f"VENV={installed}"], cwd=checkout, capture_output=True, text=True,
                              timeout=600, env={**environ, "XDG_DATA_HOME": str(tmp_path), "RETARGET_DATA_MIRROR": mirror})

    dead = make_demo("http://127.0.0.1:9")
    said = [line for line in dead.stderr.splitlines() if line.startswith("retarget")]
    assert dead.returncode == 2 and len(said) == 1 and "cannot fetch" in said[0] and "127.0.0.1:9" in said[0], \
        dead.stderr
    assert not data.exists()

    done = make_demo(data_server.url)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    assert f"{data}: the sample data is complete" in done.stdout
    assert len({path for path, _ in data_server.requests}) == len(json.loads((ROOT / "app" / "manifest.json")
                                                                          .read_text())["files"])
    video = cv2.VideoCapture(str(checkout / "demo-output" / "demo.mp4"))
    frames, fps = int(video.get(cv2.CAP_PROP_FRAME_COUNT)), video.get(cv2.CAP_PROP_FPS)
    shown = re.search(r"(\d+\.\d+) s of performance, (\d+) of its (\d+) frames shown, .*, (\d+) repeated",
                      done.stdout)
    # played at a camera's rate: a frame that comes while one is drawn is dropped, the one before repeated
    assert shown and int(shown[3]) == 90 == int(shown[2]) + int(shown[4]) == frames, done.stdout
    assert abs(frames / fps - float(shown[1])) < 0.05  # the video as long as the performance it says
    assert cv2.imread(str(checkout / "demo-output" / "sheet.png")).shape[1] == 8 * 192  # eight key shapes a row
    assert (checkout / "demo-output" / "performance" / "meta.json").is_file()  # the performance, as a recording
