"""The house's layout: the import graph has no circle and no import that runs up a layer, each folder says in its
`__init__` what it holds, and the installed distribution carries every folder under its one import name."""

import ast
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
NAME = "rgbd_retarget"
# lowest first: a module may import only its own layer and those before it
LAYERS = ["keyshapes", "keyshapes.method", "keyshapes.files", "keyshapes.source", "keyshapes.truth", "render",
          "tracking.capture", "tracking", "app", "app.avatars", "app.capture", "app.sessions", "app.cli app.__main__"]


def modules() -> dict:
    out = {}
    for top in ("keyshapes", "render", "tracking", "app"):
        for path in (ROOT / top).rglob("*.py"):
            if "node_modules" in path.parts:
                continue
            parts = path.relative_to(ROOT).with_suffix("").parts
            out[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return out


def imports(mods: dict) -> dict:
    """Module -> the project's modules it imports (anywhere in the file: a function's import counts too)."""
    edges = {}
    for name, path in mods.items():
        found = set()
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
                assert not any(t.split(".")[0] in ("keyshapes", "render", "tracking", "app") for t in targets), \
                    f"{path}: a bare import of the project's folders, not under {NAME}"
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = ".".join(package.split(".")[:len(package.split(".")) - node.level + 1] +
                                    ([node.module] if node.module else []))
                elif (node.module or "").startswith(NAME + "."):
                    base = node.module[len(NAME) + 1:]
                else:
                    assert (node.module or "").split(".")[0] not in ("keyshapes", "render", "tracking", "app"), \
                        f"{path}: imports {node.module}, not {NAME}.{node.module}"
                    continue
                targets = [f"{base}.{a.name}" for a in node.names]
            else:
                continue
            for target in targets:
                while target and target not in mods:
                    target = target.rpartition(".")[0]
                if target and target != name:
                    found.add(target)
        edges[name] = found
    return edges


def layer(module: str) -> int:
    """The index in `LAYERS` of the longest prefix of `module` (the folder it sits in, or the module itself)."""
    matches = [(len(p), i) for i, names in enumerate(LAYERS) for p in names.split()
               if module == p or module.startswith(p + ".")]
    return max(matches)[1]


def test_the_import_graph_has_no_circle_and_points_down():
    mods = modules()
    edges = imports(mods)
    up = [f"{a} -> {b}" for a in edges for b in edges[a] if layer(b) > layer(a)]
    assert not up, up
    state = {}

    def visit(node, trail):
        state[node] = "open"
        for nxt in sorted(edges[node]):
            assert state.get(nxt) != "open", " -> ".join(trail + [node, nxt])
            if nxt not in state:
                visit(nxt, trail + [node])
        state[node] = "done"

    for node in sorted(edges):
        if node not in state:
            visit(node, [])
    assert len(mods) > 60 and sum(map(len, edges.values())) > 200  # the graph was read, not empty


def test_every_folder_says_what_it_holds_and_ships():
    folders = sorted(p.parent for p in ROOT.glob("*/**/__init__.py") if "node_modules" not in p.parts
                     and p.parts[len(ROOT.parts)] in ("keyshapes", "render", "tracking", "app"))
    for folder in folders:
        doc = ast.get_docstring(ast.parse((folder / "__init__.py").read_text()))
        assert doc and len(doc.splitlines()[0]) > 20, f"{folder}/__init__.py says nothing of what it holds"
    setuptools = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    packaged = {f"{NAME}." + ".".join(f.relative_to(ROOT).parts) for f in folders}
    assert set(setuptools["packages"]) == packaged
    assert setuptools["package-dir"] == {f"{NAME}.{top}": top for top in ("app", "keyshapes", "render", "tracking")}


def test_the_environment_has_one_opencv_and_pip_check_finds_nothing_of_ours():
    """mediapipe asks for opencv-contrib-python by name, so that is the project's one OpenCV: a headless build
    beside it would be a second cv2 over the same files. `pip check` finds nothing amiss but depthai's own
    packaging: its WHEEL file puts a blank line before its Tag lines, so pip reads no platform tag in it."""
    import subprocess
    import sys
    from importlib.metadata import distributions

    builds = sorted({d.metadata["Name"].lower() for d in distributions()
                     if d.metadata["Name"] and d.metadata["Name"].lower().startswith("opencv")})
    assert builds == ["opencv-contrib-python"], builds
    check = subprocess.run([sys.executable, "-m", "pip", "check"], capture_output=True, text=True)
    complaints = [line for line in check.stdout.splitlines()
                  if line.strip() and "No broken requirements" not in line
                  and not (line.startswith("depthai ") and line.endswith("is not supported on this platform"))]
    assert not complaints, check.stdout
