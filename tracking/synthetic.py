"""Synthetic RGB-D sequences with ground truth: the source model rendered through a scripted performance
(talking, blinks, smiles, jaw, brows, head turns up to ±30° and moves), with an OAK/Kinect-like depth noise model.

The head is painted (skin, lips, brows, eyes, teeth) so that the 68-point face detector finds it in the colour
image; the depth is the renderer's, degraded by noise growing with z², quantisation, and holes at grazing angles
and depth edges.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, replace

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from keyshapes.atomic import atomic_path
from keyshapes.ict import opaque_faces
from keyshapes.landmarks import dlib
from keyshapes.model import BlendshapeModel
from render.camera import Intrinsics, model_to_camera

from .frames import RGBDFrame

SKIN, LIPS, BROWS = (0.80, 0.60, 0.50), (0.66, 0.33, 0.33), (0.24, 0.17, 0.13)
PART_COLORS = {
    "mouth_socket": (0.35, 0.12, 0.12), "gums_and_tongue": (0.72, 0.34, 0.36), "teeth": (0.93, 0.91, 0.84),
    "eyeball_left": (0.93, 0.92, 0.90), "eyeball_right": (0.93, 0.92, 0.90),
    "eyelashes_left": (0.10, 0.08, 0.07), "eyelashes_right": (0.10, 0.08, 0.07),
    "eye_socket_left": (0.30, 0.20, 0.18), "eye_socket_right": (0.30, 0.20, 0.18),
}
IRIS_RANGES = ((22221, 23020), (23791, 24590))  # ICT README: iris vertices of the left and right eyeball


def painted(model: BlendshapeModel) -> BlendshapeModel:
    """The ICT model with vertex colours (skin, lips, brows, eyes, teeth), without its see-through meshes."""
    colors = np.tile(np.float64(SKIN), (model.n_vertices, 1))
    for k, name in enumerate(model.part_names):
        if name in PART_COLORS:
            colors[model.vertex_part == k] = PART_COLORS[name]
    for first, last in IRIS_RANGES:
        if last < model.n_vertices:
            iris = np.arange(first, last + 1)
            centre = model.neutral[iris].mean(axis=0)
            r = np.linalg.norm(model.neutral[iris, :2] - centre[:2], axis=1)
            colors[iris] = np.where((r < 0.45 * r.max())[:, None], (0.05, 0.04, 0.04), (0.32, 0.22, 0.14))
    p = model.landmark_positions()
    skin = model.surface
    xy = model.neutral[:, :2].astype(np.float32)
    lips = np.array([p[dlib(i), :2] for i in range(48, 60)], dtype=np.float32)
    front = model.neutral[:, 2] > p[dlib(48), 2] - 0.01
    inside = np.array([cv2.pointPolygonTest(lips, (float(x), float(y)), True) for x, y in xy[skin & front]])
    idx = np.flatnonzero(skin & front)
    colors[idx[inside > -0.0015]] = LIPS
    for brow in (range(17, 22), range(22, 27)):
        line = np.array([p[dlib(i)] for i in brow])
        d = _distance_to_polyline(model.neutral[:, :2], line[:, :2])
        above = model.neutral[:, 2] > line[:, 2].min() - 0.015
        colors[skin & above & (d < 0.0045)] = BROWS
    return replace(model, faces=opaque_faces(model), colors=(255 * colors).astype(np.uint8))


def _distance_to_polyline(points: np.ndarray, line: np.ndarray) -> np.ndarray:
    best = np.full(len(points), np.inf)
    for a, b in zip(line[:-1], line[1:]):
        ab = b - a
        t = np.clip(((points - a) @ ab) / (ab @ ab), 0, 1)
        best = np.minimum(best, np.linalg.norm(points - (a + t[:, None] * ab), axis=1))
    return best


@dataclass(frozen=True)
class DepthNoise:
    """OAK/Kinect-like depth degradation. `sigma_z2`: noise std in metres per metre² of depth (σ = k·z²);
    `step`: quantisation (the OAK reports millimetres); holes where the surface is seen at more than
    `grazing_deg` from head-on, within `edge_px` of a depth jump larger than `edge_jump` metres, and a random
    `dropout` fraction."""

    sigma_z2: float = 0.0025
    step: float = 0.001
    grazing_deg: float = 72.0
    edge_jump: float = 0.02
    edge_px: int = 1
    dropout: float = 0.01

    def apply(self, depth: np.ndarray, intrinsics: Intrinsics, rng: np.random.Generator) -> np.ndarray:
        valid = depth > 0
        z = depth.astype(np.float64)
        # surface normals from the depth map (back-projected neighbours)
        h, w = depth.shape
        u, v = np.meshgrid(np.arange(w), np.arange(h))
        pts = intrinsics.unproject(u, v, z)
        du = np.gradient(pts, axis=1)
        dv = np.gradient(pts, axis=0)
        n = np.cross(du, dv)
        n /= np.linalg.norm(n, axis=2, keepdims=True) + 1e-12
        view = pts / (np.linalg.norm(pts, axis=2, keepdims=True) + 1e-12)
        cos = np.abs((n * view).sum(axis=2))
        jump = np.maximum(np.abs(np.gradient(z, axis=0)), np.abs(np.gradient(z, axis=1))) > self.edge_jump
        jump |= cv2.dilate((~valid).astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool) & valid
        if self.edge_px > 1:
            jump = cv2.dilate(jump.astype(np.uint8), np.ones((self.edge_px, self.edge_px), np.uint8)).astype(bool)
        holes = (cos < np.cos(np.radians(self.grazing_deg))) | jump | (rng.random(depth.shape) < self.dropout)
        noisy = z + rng.normal(size=z.shape) * self.sigma_z2 * z**2
        noisy = np.round(noisy / self.step) * self.step
        return np.where(valid & ~holes, noisy, 0.0).astype(np.float32)


def _smooth_noise(rng: np.random.Generator, t: np.ndarray, scale: float, octaves: int = 3) -> np.ndarray:
    """A smooth random signal in about [-1, 1] over times `t` (sum of random sinusoids)."""
    out = np.zeros_like(t)
    for o in range(octaves):
        f = scale * (1.7**o) * rng.uniform(0.7, 1.3)
        out += np.sin(2 * np.pi * f * t + rng.uniform(0, 2 * np.pi)) / (1.6**o)
    return out / sum(1 / (1.6**o) for o in range(octaves))


def performance(names: list, frames: int, fps: float = 30.0, seed: int = 0, lead_in: float = 0.0
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A scripted performance: weights `(frames, k)` in [0,1], head rotations `(frames,3,3)` (model space) and
    head positions `(frames,3)` (camera space, metres). The first `lead_in` seconds are a neutral face that
    expressions then fade into over half a second (the calibration second of a live session)."""
    rng = np.random.default_rng(seed)
    t = np.arange(frames) / fps
    w = np.zeros((frames, len(names)))
    index = {n: i for i, n in enumerate(names)}

    def put(name, values):
        if name in index:
            w[:, index[name]] = np.clip(values, 0, 1)

    # talking: syllables at ~4 Hz under a slow phrase envelope
    phrase = np.clip(_smooth_noise(rng, t, 0.25) + 0.3, 0, 1)
    syllable = 0.5 + 0.5 * np.sin(2 * np.pi * 4.0 * t + 3 * _smooth_noise(rng, t, 0.5))
    put("jawOpen", 0.45 * phrase * syllable + 0.5 * np.clip(_smooth_noise(rng, t, 0.08) - 0.6, 0, 1))
    put("mouthFunnel", 0.5 * phrase * np.clip(_smooth_noise(rng, t, 0.7), 0, 1))
    put("mouthPucker", 0.4 * phrase * np.clip(-_smooth_noise(rng, t, 0.6), 0, 1))
    put("mouthClose", 0.2 * phrase * np.clip(_smooth_noise(rng, t, 0.9), 0, 1))
    # blinks: both eyes, ~150 ms, every 2-4 s
    blink = np.zeros(frames)
    at = rng.uniform(0.3, 1.5)
    while frames and at < t[-1] + 1:
        blink = np.maximum(blink, np.exp(-((t - at) / 0.06) ** 2))
        at += rng.uniform(2.0, 4.0)
    put("eyeBlink_L", blink)
    put("eyeBlink_R", blink)
    smile = np.clip(_smooth_noise(rng, t, 0.1) * 1.3, 0, 1)
    put("mouthSmile_L", smile)
    put("mouthSmile_R", smile * rng.uniform(0.8, 1.0))
    put("cheekSquint_L", 0.5 * smile)
    put("cheekSquint_R", 0.5 * smile)
    brows = _smooth_noise(rng, t, 0.15)
    put("browInnerUp_L", 0.9 * brows)
    put("browInnerUp_R", 0.9 * brows)
    put("browOuterUp_L", 0.6 * brows)
    put("browOuterUp_R", 0.6 * brows)
    put("browDown_L", -0.7 * brows)
    put("browDown_R", -0.7 * brows)
    if lead_in > 0:
        w *= np.clip((t - lead_in) / 0.5, 0, 1)[:, None]
    euler = np.stack([15 * _smooth_noise(rng, t, 0.12), 30 * _smooth_noise(rng, t, 0.08),
                      8 * _smooth_noise(rng, t, 0.1)], axis=1)
    rotations = Rotation.from_euler("xyz", euler, degrees=True).as_matrix()
    positions = np.stack([0.03 * _smooth_noise(rng, t, 0.1), 0.02 * _smooth_noise(rng, t, 0.1),
                          0.5 + 0.05 * _smooth_noise(rng, t, 0.07)], axis=1)
    return w, rotations, positions


class Synthetic:
    """A synthetic frame source: `for frame, truth in Synthetic(model, ...)`, where truth is the tracker's schema.

    The head pivots about its neck (the centroid of its landmarks), which sits at `positions[i]` in camera space.
    """

    def __init__(self, model: BlendshapeModel, frames: int = 150, seed: int = 0, intrinsics: Intrinsics | None = None,
                 fps: float = 30.0, noise: DepthNoise | None = DepthNoise(), ctx=None, lead_in: float = 1.0):
        self.model = model
        self.intrinsics = intrinsics or Intrinsics.from_fov(640, 480, 57.0)  # a Kinect's field of view
        self.weights, self.rotations, self.positions = performance(model.names, frames, fps, seed, lead_in)
        self.fps, self.noise, self.seed = fps, noise, seed
        self.pivot = model.landmark_positions().mean(axis=0)
        self.ctx = ctx
        self.renderer = None  # made on first use, in the thread that iterates (GL contexts belong to one thread)

    def __len__(self) -> int:
        return len(self.weights)

    def pose(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """(R, t) with ``x_cam = R x_model + t`` for frame i."""
        r, _ = model_to_camera(self.rotations[i])
        return r, self.positions[i] - r @ self.pivot

    def truth(self, i: int) -> dict:
        r, t = self.pose(i)
        return {"frame": i, "timestamp_ns": self.timestamp(i), "pose": {"R": r.tolist(), "t": t.tolist()},
                "weights": {n: float(v) for n, v in zip(self.model.names, self.weights[i])}}

    def timestamp(self, i: int) -> int:
        return int(round(i * 1e9 / self.fps))

    def __iter__(self):
        if self.renderer is None:
            from render.context import headless_context
            from render.renderer import Renderer

            self.renderer = Renderer(self.ctx or headless_context(), painted(self.model), self.intrinsics,
                                     background=(0.42, 0.44, 0.47))
        rng = np.random.default_rng(self.seed + 1)
        for i in range(len(self)):
            self.renderer.draw(self.weights[i], *self.pose(i))
            color = self.renderer.read_color().copy()
            depth = self.renderer.read_depth()
            color = np.clip(color + rng.normal(0, 2.0, color.shape), 0, 255).astype(np.uint8)  # sensor noise
            if self.noise is not None:
                depth = self.noise.apply(depth, self.intrinsics, rng)
            yield RGBDFrame(color, depth, self.intrinsics, self.timestamp(i), i), self.truth(i)

    def close(self) -> None:
        pass

    def frames(self) -> "SyntheticFrames":
        """The same sequence as a plain frame source (frames only, no truth)."""
        return SyntheticFrames(self)


class SyntheticFrames:
    def __init__(self, synthetic: Synthetic):
        self.synthetic, self.intrinsics = synthetic, synthetic.intrinsics

    def __len__(self) -> int:
        return len(self.synthetic)

    def __iter__(self):
        return (frame for frame, _ in self.synthetic)

    def close(self) -> None:
        pass


def write_synthetic(folder, source: Synthetic, progress=None) -> None:
    """Write the sequence as a recording plus `truth.jsonl`."""
    from .recording import RecordingWriter

    with RecordingWriter(folder, source.intrinsics, device="synthetic") as writer, \
            atomic_path(f"{folder}/truth.jsonl") as tmp, open(tmp, "w") as truth:
        for frame, t in source:
            writer.write(frame.color, frame.depth, frame.timestamp_ns)
            truth.write(json.dumps(t) + "\n")
            if progress:
                progress(frame.index + 1, len(source))
