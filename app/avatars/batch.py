"""`retarget batch`: key shapes for a whole catalogue of avatars, on this machine or on a Ray cluster.

Each avatar is one Ray task that calls `generate_one`, the same pipeline `retarget keyshapes` runs. The source
model is prepared for transfer once, while Ray starts, and goes into Ray's object store; each worker process
reads it from there on its first task (its arrays shared, not copied) and keeps it. Without an address a local
Ray starts with one worker per core (on 127.0.0.1, no dashboard, no usage statistics); with one, the batch joins
that cluster, whose nodes need the package installed and the catalogue's paths readable.

Safe to stop and to rerun: every rig is written to a temporary name and renamed, an avatar whose rig is newer
than its mesh and landmarks is skipped, a bad avatar fails alone with one line in the report, a task whose
worker dies (killed, out of memory) runs again up to `RETRIES` times, Ctrl-C cancels what is still running
and keeps what finished, and a cluster that goes away (its head stopped, its network gone) keeps what
finished and reports the rest as unfinished: a rerun makes them.
"""

from __future__ import annotations

import csv
import json
import os
import resource
import socket
import threading
import time
import traceback
from collections import Counter
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rgbd_retarget.keyshapes.atomic import atomic_path
from rgbd_retarget.keyshapes.errors import InputError
from rgbd_retarget.keyshapes.files.mesh_io import MESH_SUFFIXES

RETRIES = 2
# how long a cluster's head may not answer before the batch gives it up: longer than a network's hiccup, shorter
# than the minute after which Ray ends a driver whose head has gone (the process, with no report written)
LOST_S = 10.0
FIELDS = ["avatar", "status", "seconds", "vertices", "blink_left", "blink_right", "jaw_ratio", "drift",
          "peak_mb", "output", "error"]


@dataclass(frozen=True)
class Item:
    """One avatar of a catalogue: its mesh, its landmark file, and where its rig goes."""

    avatar: Path
    landmarks: Path
    output: Path

    def row(self, status: str, **fields) -> dict:
        """This avatar's report row."""
        return {"avatar": str(self.avatar), "output": str(self.output), "status": status, **fields}

    def up_to_date(self) -> bool:
        """The rig exists and is newer than both inputs."""
        try:
            done = self.output.stat().st_mtime
        except OSError:
            return False
        return all(p.is_file() and p.stat().st_mtime <= done for p in (self.avatar, self.landmarks))


def catalogue(path: Path, outdir: Path) -> list[Item]:
    """The avatars of a catalogue: a folder (each mesh with a landmark file of the same stem beside it,
    `NAME.json`, `NAME.landmarks.json` or `NAME.txt`) or a CSV with columns `avatar,landmarks[,output]`
    (relative paths are relative to the CSV). Rigs go to `outdir/NAME.glb` unless the CSV names them."""
    path = Path(path)
    if path.is_dir():
        items = []
        for mesh in sorted(p for p in path.iterdir() if p.suffix.lower() in MESH_SUFFIXES):
            marks = next((c for c in (mesh.with_suffix(".json"), mesh.with_name(f"{mesh.stem}.landmarks.json"),
                                      mesh.with_suffix(".txt")) if c.is_file()), None)
            if marks is None:
                raise InputError(f"{mesh}: no landmark file beside it ({mesh.stem}.json or {mesh.stem}.txt); "
                                 "add one or list the avatars in a CSV")
            items.append(Item(mesh, marks, outdir / _rig_name(mesh)))
        if not items:
            raise InputError(f"{path}: no meshes in this folder ({', '.join(sorted(MESH_SUFFIXES))})")
        return items
    if path.suffix.lower() != ".csv" or not path.is_file():
        raise InputError(f"{path}: a catalogue is a folder of meshes with landmark files, or a .csv file")
    items = []
    with open(path, newline="") as f:
        for line, row in enumerate(csv.DictReader(f), start=2):
            if not row.get("avatar") or not row.get("landmarks"):
                raise InputError(f"{path}:{line}: each row needs 'avatar' and 'landmarks' (header "
                                 "avatar,landmarks[,output])")
            avatar, marks = path.parent / row["avatar"], path.parent / row["landmarks"]
            output = path.parent / row["output"] if row.get("output") else outdir / _rig_name(avatar)
            items.append(Item(avatar, marks, output))
    if not items:
        raise InputError(f"{path}: the catalogue lists no avatars")
    outputs = [i.output for i in items]
    if len(set(outputs)) != len(outputs):
        dup = next(o for o in outputs if outputs.count(o) > 1)
        raise InputError(f"{path}: two avatars would write {dup}; give them different outputs")
    return items


def _rig_name(avatar: Path) -> str:
    """A VRM comes back as a VRM; any other avatar as a GLB (its own document where it was a glTF)."""
    return avatar.stem + (".vrm" if avatar.suffix.lower() == ".vrm" else ".glb")


def generate_one(source, item: Item, method: str = "paper", names: str = "ict") -> dict:
    """Make one rig (the single-avatar pipeline) and return its report row; a bad avatar gives a failed row
    with the reason in one line instead of raising. `source` is a `Source` or a `BlendshapeModel`."""
    from rgbd_retarget.keyshapes.arkit import arkit_rig
    from rgbd_retarget.keyshapes.files.avatar_file import save_rig
    from rgbd_retarget.keyshapes.files.model_io import load_model
    from rgbd_retarget.keyshapes.landmarks import load_landmarks
    from rgbd_retarget.keyshapes.method.pipeline import Options, generate

    start = time.perf_counter()
    row = item.row("failed")
    try:
        avatar = load_model(item.avatar)
        avatar.landmarks = load_landmarks(item.landmarks, avatar.faces, avatar.n_vertices, avatar.file_vertices)
        rig, report = generate(avatar, source, Options(method=method, cores=1))  # a worker is a core
        if names == "arkit":
            rig, _ = arkit_rig(rig)
        save_rig(item.output, rig, item.avatar)
        shapes = report["shapes"]
        size = float(np.linalg.norm(np.ptp(avatar.neutral, axis=0)))
        row.update(
            status="done", vertices=avatar.n_vertices,
            blink_left=round(shapes["eyeBlink_L"]["eyelid_gap_ratio"], 3),
            blink_right=round(shapes["eyeBlink_R"]["eyelid_gap_ratio"], 3),
            jaw_ratio=round(shapes["jawOpen"]["jaw_open_ratio"] / shapes["jawOpen"]["source_jaw_open_ratio"], 3),
            drift=float(f"{max(s['far_drift'] for s in shapes.values()) / size:.2e}"),
        )
    except InputError as exc:
        row["error"] = str(exc)
    except Exception as exc:  # a crash in one avatar must not end the catalogue: it becomes its row
        row["error"] = f"{exc.__class__.__name__}: {exc}".splitlines()[0][:300]
    row["seconds"] = round(time.perf_counter() - start, 2)
    row["peak_mb"] = round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024)
    return row


# one BLAS thread a worker: a worker is a core, and two workers' thread pools on two cores fight
ONE_THREAD = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}
_SOURCES = {}  # per worker process: the prepared Source of each source model in the object store


def _remote_task():
    import ray

    @ray.remote(max_retries=RETRIES, retry_exceptions=False)
    def generate_rig(boxed_ref, item, method, names):
        ref = boxed_ref[0]  # boxed, so Ray hands over the reference and this worker resolves it only once
        key = ref.hex()
        if key not in _SOURCES:
            _SOURCES[key] = ray.get(ref)
        return generate_one(_SOURCES[key], item, method, names)

    return generate_rig


def start_ray(address: str | None, workers: int):
    """Join the cluster at `address`, or start a private local Ray with `workers` CPUs."""
    try:
        import ray
    except ImportError:
        raise InputError("batch runs on Ray, which is not installed; pip install 'rgbd-retarget[cluster]'") from None
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")  # Ray would otherwise report usage over the network
    # Ray's client waits 30 s for a head that went away; the batch's own watch (`Head`) waits `LOST_S`
    os.environ.setdefault("RAY_CLIENT_RECONNECT_GRACE_PERIOD", str(int(LOST_S)))
    quiet = dict(include_dashboard=False, log_to_driver=False, logging_level="ERROR", ignore_reinit_error=True)
    try:
        if address:
            _quiet_closed_channel_polls()
            _join(ray, address, dict(runtime_env={"env_vars": ONE_THREAD}, **quiet))
        else:
            # a local Ray's workers inherit this environment; a runtime_env would leave the workers Ray starts
            # with it idle and start new ones at the first task (about 1 s of every batch, measured)
            os.environ.update(ONE_THREAD)
            ray.init(num_cpus=workers, _node_ip_address="127.0.0.1", **quiet)
    except (ConnectionError, RuntimeError, ValueError) as exc:
        raise InputError(f"cannot start or reach Ray at {address or 'this machine'} "
                         f"({str(exc).splitlines()[0][:160]}); for a cluster, run 'ray start --head' there first")
    return ray


def _quiet_closed_channel_polls() -> None:
    """Keep grpc's known race off the batch's output: the thread a Ray client's channel polls its state in can
    find the channel closed under it once the cluster has gone ('Cannot monitor channel state: Channel
    closed!', grpc/grpc#29848) and prints a traceback after the batch's own one line (seen once in a clean CI
    run). That one error of that one thread is dropped; any other goes to the hook as before."""
    previous = threading.excepthook
    if getattr(previous, "quiets_closed_channels", False):
        return

    def hook(args):
        polling = any(frame.name == "_poll_connectivity" for frame in traceback.extract_tb(args.exc_traceback))
        if not (polling and isinstance(args.exc_value, ValueError) and "Channel closed" in str(args.exc_value)):
            previous(args)

    hook.quiets_closed_channels = True
    threading.excepthook = hook


def _join(ray, address: str, options: dict, tries: int = 6) -> None:
    """`ray.init(address)`, tried again where Ray's client server fails to start this client's own server (it
    forks while its gRPC threads run, and the child sometimes dies at once: 'Initialization failure from
    server'; seen in about one first connection in three to a head started a moment before, and three times
    running once, on a busy machine): a second longer each time, 15 s in all."""
    for attempt in range(tries):
        try:
            ray.init(address=address, **options)
            return
        except ConnectionError as exc:
            if attempt == tries - 1 or "Initialization failure" not in str(exc):
                raise
            ray.shutdown()
            time.sleep(1.0 + attempt)


def run(items: list[Item], source_model, workers: int, address: str | None = None, method: str = "paper",
        names: str = "ict", progress=None) -> list[dict]:
    """Every item's report row, in catalogue order: up-to-date rigs are skipped, the rest run as Ray tasks.
    `progress(done, failed, total)` after each finished avatar. Ctrl-C cancels what is still running."""
    rows = {i: it.row("skipped") for i, it in enumerate(items) if it.up_to_date()}
    todo = [i for i in task_order(items) if i not in rows]
    if todo:
        from rgbd_retarget.keyshapes.method.pipeline import Source

        # the source is prepared here while Ray starts (its processes mostly wait on one another), once, instead
        # of by every worker on its first task; the workers share it from the object store
        with ThreadPoolExecutor(1) as pool:
            prepared = pool.submit(lambda: Source(source_model).prepare())
            ray = start_ray(address, workers)
            source_ref = ray.put(prepared.result())
        task = _remote_task()
        pending = {task.remote([source_ref], items[i], method, names): i for i in todo}
        head = Head(ray, address) if address else None
        failed = 0
        try:
            while pending:
                ready, _ = ray.wait(list(pending), num_returns=1, timeout=1.0)
                if not ready:
                    if head is not None:
                        head.check()
                    continue
                i = pending.pop(ready[0])
                try:
                    rows[i] = ray.get(ready[0])
                except ray.exceptions.RayError as exc:
                    rows[i] = items[i].row("failed", error=f"its worker died {RETRIES + 1} times (killed or out of "
                                                           f"memory): {exc.__class__.__name__}")
                failed += rows[i]["status"] == "failed"
                if progress:
                    progress(len(todo) - len(pending), failed, len(todo))
        except KeyboardInterrupt:
            # a Ray of this batch's own is shut down below, its workers with it; cancelling them one by one
            # races their replies in Ray's driver ('Tried to complete task that was not pending': a crash seen
            # once in a clean test run), so only a cluster's tasks are cancelled
            for ref in pending if address else ():
                ray.cancel(ref, force=True)
            for i, item in enumerate(items):
                # a task can finish its rig between the last result read and the Ctrl-C: that rig is done
                rows.setdefault(i, item.row("done" if item.up_to_date() else "cancelled"))
            raise Interrupted([rows[i] for i in range(len(items))]) from None
        except (ClusterLost, ConnectionError) as exc:  # Ray's client raises ConnectionError once it gives up
            reason = str(exc).splitlines()[0][:200] if isinstance(exc, ClusterLost) else \
                f"the Ray client lost the cluster ({str(exc).splitlines()[0][:120]})"
            for i, item in enumerate(items):
                rows.setdefault(i, item.row("done") if item.up_to_date() else
                                item.row("unfinished", error=reason))
            raise Lost([rows[i] for i in range(len(items))], reason) from None
        finally:
            if not address:
                stop_local_ray(ray)
    return [rows[i] for i in range(len(items))]


class ClusterLost(ConnectionError):
    """The cluster's head has not answered for `LOST_S` seconds."""


class Head:
    """Whether a cluster's head still answers: a TCP connection to its GCS (or, through Ray's client, to its
    client server), tried while the batch waits for results. Ray itself would wait a minute on a head that went
    away and then end the driver's process, report unwritten."""

    def __init__(self, ray, address: str):
        if address.startswith("ray://"):
            host, _, port = address[len("ray://"):].partition(":")
            self.endpoint = (host, int(port or 10001))
        else:
            host, _, port = ray.get_runtime_context().gcs_address.rpartition(":")
            self.endpoint = (host, int(port))
        self.since = None

    def check(self) -> None:
        """Raise `ClusterLost` once the head has refused or ignored every try for `LOST_S` seconds."""
        try:
            socket.create_connection(self.endpoint, timeout=1.0).close()
            self.since = None
        except OSError as exc:
            now = time.monotonic()
            self.since = now if self.since is None else self.since
            if now - self.since >= LOST_S:
                raise ClusterLost(f"the cluster's head at {self.endpoint[0]}:{self.endpoint[1]} has not answered "
                                  f"for {LOST_S:.0f} s ({exc.__class__.__name__})") from None


def stop_local_ray(ray) -> None:
    """`ray.shutdown()` of the Ray this batch started, less the second it waits on the autoscaler's monitor.

    Ray stops its processes one after another, each given a second to exit on SIGTERM before SIGKILL; the
    monitor takes the whole second (measured: 1.0 of shutdown's 1.4 s here), and a local batch never scales, so
    it is killed first. That reaches into Ray's private node object: if a Ray version has moved it, the plain
    shutdown still runs."""
    try:
        from ray._private import ray_constants, worker

        for info in worker._global_node.all_processes.get(ray_constants.PROCESS_TYPE_MONITOR, []):
            info.process.kill()
            info.process.wait(timeout=1)  # reaped: Ray's shutdown then finds it gone and goes on
    except Exception:  # noqa: BLE001 (see the docstring)
        pass
    ray.shutdown()


def task_order(items: list[Item]) -> list[int]:
    """The order the avatars are given to the workers: biggest mesh file first, so the last task to finish is a
    small one and no worker idles while one big rig runs."""

    def size(path: Path) -> int:
        try:
            return path.stat().st_size
        except OSError:
            return 0

    return sorted(range(len(items)), key=lambda i: -size(items[i].avatar))


class Interrupted(KeyboardInterrupt):
    """Ctrl-C during a batch, with the rows so far (finished, failed, and the cancelled rest)."""

    def __init__(self, rows: list[dict]):
        super().__init__()
        self.rows = rows


class Lost(Exception):
    """The cluster went away during a batch, with the rows so far (finished, failed, and the unfinished rest)."""

    def __init__(self, rows: list[dict], reason: str):
        super().__init__(reason)
        self.rows, self.reason = rows, reason


def write_report(rows: list[dict], csv_path: Path, json_path: Path | None = None) -> None:
    """The rows as CSV (always) and JSON (if asked), each written whole or not at all."""
    with atomic_path(csv_path) as tmp:
        with open(tmp, "w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=FIELDS)
            writer.writeheader()
            for row in rows:
                writer.writerow({k: row.get(k, "") for k in FIELDS})
    if json_path is not None:
        with atomic_path(json_path) as tmp:
            tmp.write_text(json.dumps([{k: row.get(k) for k in FIELDS if k in row} for row in rows], indent=1) + "\n")


def summary(rows: list[dict]) -> dict:
    """Counts of each status, in the order they first appear."""
    return dict(Counter(row["status"] for row in rows))

