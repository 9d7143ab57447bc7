"""Drawing a `BlendshapeModel` with moderngl: blendshapes summed on the GPU, shaded, read back as colour and
depth in metres.

The key-shape deltas are uploaded once, *sparsely*: each vertex keeps only the shapes that move it (an eyelid
vertex is untouched by jawOpen, the back of the head by almost everything), as (shape, delta) entries in a float
texture. Each frame a blend pass draws one fragment per vertex into a position and a normal texture, summing
``neutral + Σ w_s · delta_s`` over the vertex's own entries and blending the shapes' normal deltas the same way
(as glTF morph targets do), so the shading follows the expression. Then the mesh is drawn with a vertex shader
that only fetches its blended vertex. Why a fragment pass: fragments run on every core and SIMD lane (llvmpipe
runs vertex shaders on one thread), and each vertex is blended once, not once per triangle corner.

With `blend="cpu"` the same drawing code reads vertices blended by numpy and uploaded every frame: the baseline
the benchmark compares against.
"""

from __future__ import annotations

import moderngl
import numpy as np

from keyshapes.gradients import vertex_normals
from keyshapes.model import BlendshapeModel

from .camera import Intrinsics

TEX_WIDTH = 1024
CLAY = (0.78, 0.72, 0.66)

QUAD_SHADER = """
#version 330
in vec2 in_xy;
void main() { gl_Position = vec4(in_xy, 0.0, 1.0); }
"""

BLEND_SHADER = """
#version 330
uniform sampler2D neutral_pos;
uniform sampler2D neutral_nrm;
uniform isampler2D spans;     // (first entry, entry count) of each vertex's key-shape deltas
uniform sampler2D delta_pos;  // rgb = position delta, a = shape index
uniform sampler2D delta_nrm;  // rgb = normal delta
uniform float weights[%SHAPES%];
layout(location = 0) out vec4 out_pos;
layout(location = 1) out vec4 out_nrm;
void main() {
    ivec2 at = ivec2(gl_FragCoord.xy);
    vec3 p = texelFetch(neutral_pos, at, 0).xyz;
    vec3 n = texelFetch(neutral_nrm, at, 0).xyz;
    ivec2 span = texelFetch(spans, at, 0).xy;
    for (int i = 0; i < span.y; ++i) {
        int e = span.x + i;
        ivec2 where = ivec2(e % %TEX_WIDTH%, e / %TEX_WIDTH%);
        vec4 d = texelFetch(delta_pos, where, 0);
        float w = weights[int(d.a)];
        p += w * d.xyz;
        n += w * texelFetch(delta_nrm, where, 0).xyz;
    }
    out_pos = vec4(p, 1.0);
    out_nrm = vec4(n, 0.0);
}
"""

VERTEX_SHADER = """
#version 330
in vec3 in_color;
in vec2 in_uv;
uniform sampler2D blended_pos;
uniform sampler2D blended_nrm;
uniform mat3 rot;             // model -> camera (OpenCV)
uniform vec3 trans;
uniform vec4 proj;            // fx, fy, cx, cy in pixels
uniform vec2 size;            // width, height
uniform vec2 depth_range;     // near, far in the model's units
out vec3 v_pos;
out vec3 v_normal;
out vec3 v_color;
out vec2 v_uv;
void main() {
    ivec2 at = ivec2(gl_VertexID % %TEX_WIDTH%, gl_VertexID / %TEX_WIDTH%);
    vec3 c = rot * texelFetch(blended_pos, at, 0).xyz + trans;
    v_pos = c;
    v_normal = rot * texelFetch(blended_nrm, at, 0).xyz;
    v_color = in_color;
    v_uv = in_uv;
    float near = depth_range.x, far = depth_range.y;
    // OpenCV pinhole straight to clip space; +0.5 moves pixel centres to GL's. NDC y follows image rows, so
    // row 0 of the read-back is the top image row.
    gl_Position = vec4(
        2.0 * proj.x / size.x * c.x + (2.0 * (proj.z + 0.5) / size.x - 1.0) * c.z,
        2.0 * proj.y / size.y * c.y + (2.0 * (proj.w + 0.5) / size.y - 1.0) * c.z,
        ((far + near) * c.z - 2.0 * far * near) / (far - near),
        c.z);
}
"""

FRAGMENT_SHADER = """
#version 330
in vec3 v_pos;
in vec3 v_normal;
in vec3 v_color;
in vec2 v_uv;
uniform sampler2D albedo;
uniform bool textured;
layout(location = 0) out vec4 out_color;
layout(location = 1) out float out_depth;
void main() {
    vec3 n = normalize(v_normal);
    vec3 view = normalize(-v_pos);
    if (dot(n, view) < 0.0) n = -n;  // two-sided: open meshes show their inside lit, not black
    vec3 base = textured ? texture(albedo, v_uv).rgb : v_color;
    // camera-space lights (OpenCV axes: y down): a key from the upper left, a fill from the right, a rim
    vec3 key = normalize(vec3(-0.5, -0.6, -0.65));
    vec3 fill = normalize(vec3(0.7, -0.1, -0.7));
    float diffuse = 0.75 * max(dot(n, key), 0.0) + 0.25 * max(dot(n, fill), 0.0);
    float s = max(dot(reflect(-key, n), view), 0.0);
    s *= s; s *= s; s *= s; s *= s;  // ^16, cheaper than pow() per fragment on a software rasteriser
    float r = 1.0 - max(dot(n, view), 0.0);
    vec3 rgb = base * (0.2 + 0.95 * diffuse) + vec3(0.12 * s + 0.15 * r * r * r);
    out_color = vec4(clamp(rgb, 0.0, 1.0), 1.0);
    out_depth = v_pos.z;
}
"""


def sparse_deltas(model: BlendshapeModel, normal_deltas: np.ndarray, tolerance: float):
    """Per-vertex lists of the shapes that move each vertex: spans `(n,2)` and entries `(E,4)`, `(E,3)`.

    A shape "moves" a vertex when its position delta exceeds `tolerance` or its normal turns by more than
    ~0.06°; below that is scan noise (ICT's shapes jitter every vertex by ~1e-7 m), and dropping it halves the work.
    """
    moves = (np.abs(model.deltas).max(axis=2) > tolerance) | (np.abs(normal_deltas).max(axis=2) > 1e-3)
    vertex, shape = np.nonzero(moves.T)  # vertex-major: each vertex's entries are contiguous
    counts = np.bincount(vertex, minlength=model.n_vertices)
    spans = np.stack([np.r_[0, np.cumsum(counts)[:-1]], counts], axis=1).astype(np.int32)
    pos = np.c_[model.deltas[shape, vertex], shape].astype(np.float32)
    nrm = normal_deltas[shape, vertex].astype(np.float32)
    return spans, pos, nrm


class Renderer:
    """One model, one camera, one offscreen target. `draw(weights, R, t)` then `read_color()`/`read_depth()`."""

    def __init__(self, ctx, model: BlendshapeModel, intrinsics: Intrinsics, blend: str = "gpu",
                 background=(0.13, 0.13, 0.15)):
        if blend not in ("gpu", "cpu"):
            raise ValueError("blend is 'gpu' or 'cpu'")
        self.ctx, self.model, self.intrinsics, self.blend = ctx, model, intrinsics, blend
        self.background = background
        n = model.n_vertices
        self.centre = 0.5 * (model.neutral.min(axis=0) + model.neutral.max(axis=0))
        reach = np.abs(model.deltas).max() if model.n_shapes else 0.0
        self.radius = float(np.linalg.norm(model.neutral - self.centre, axis=1).max() + reach)
        self.normals = vertex_normals(model.neutral, model.faces)
        self._normal_deltas = np.stack([vertex_normals(model.neutral + d, model.faces) for d in model.deltas]) \
            - self.normals if model.n_shapes else np.zeros((0, n, 3))
        size = np.linalg.norm(np.ptp(model.neutral, axis=0))
        spans, pos, nrm = sparse_deltas(model, self._normal_deltas, 1e-6 * size)
        self.entries = len(pos)

        def source(text):
            return text.replace("%TEX_WIDTH%", str(TEX_WIDTH)).replace("%SHAPES%", str(max(model.n_shapes, 1)))

        # blend pass: one fragment per vertex
        self._rows = max(1, -(-n // TEX_WIDTH))
        self._blended_pos = self._texture(model.neutral, 4)
        self._blended_nrm = self._texture(self.normals, 4)
        self._blend_fbo = ctx.framebuffer(color_attachments=[self._blended_pos, self._blended_nrm])
        self._blend_prog = ctx.program(vertex_shader=QUAD_SHADER, fragment_shader=source(BLEND_SHADER))
        quad = ctx.buffer(np.array([[-1, -1], [1, -1], [-1, 1], [1, 1]], dtype="f4").tobytes())
        self._quad = ctx.vertex_array(self._blend_prog, [(quad, "2f", "in_xy")])
        self._blend_inputs = [
            ("neutral_pos", self._texture(model.neutral, 4)), ("neutral_nrm", self._texture(self.normals, 4)),
            ("spans", self._texture(spans, 2, "i4")), ("delta_pos", self._texture(pos, 4)),
            ("delta_nrm", self._texture(nrm, 3)),
        ]

        # draw pass
        self.prog = ctx.program(vertex_shader=source(VERTEX_SHADER), fragment_shader=FRAGMENT_SHADER)
        color = np.tile(np.float32(CLAY), (n, 1)) if model.colors is None else model.colors[:, :3] / 255.0
        uv = np.zeros((n, 2)) if model.uv is None else model.uv
        self._ibo = ctx.buffer(model.faces.astype("i4").tobytes())
        self.vao = ctx.vertex_array(self.prog, [(ctx.buffer(np.c_[color, uv].astype("f4").tobytes()), "3f 2f",
                                                 "in_color", "in_uv")], index_buffer=self._ibo)
        textured = model.texture is not None and model.uv is not None and model.colors is None
        albedo = ctx.texture(
            model.texture.shape[1::-1], model.texture.shape[2], np.ascontiguousarray(model.texture[::-1]).tobytes()
        ) if textured else ctx.texture((1, 1), 3, bytes([255, 255, 255]))
        albedo.build_mipmaps()
        self.prog["textured"].value = textured
        self._draw_inputs = [("blended_pos", self._blended_pos), ("blended_nrm", self._blended_nrm),
                             ("albedo", albedo)]
        w, h = intrinsics.width, intrinsics.height
        self._depth_m = ctx.renderbuffer((w, h), 1, dtype="f4")
        self.fbo = ctx.framebuffer(color_attachments=[ctx.renderbuffer((w, h), 4), self._depth_m],
                                   depth_attachment=ctx.depth_renderbuffer((w, h)))
        self._fbo_depth_m = ctx.framebuffer(color_attachments=[self._depth_m])
        self.prog["proj"].value = (intrinsics.fx, intrinsics.fy, intrinsics.cx, intrinsics.cy)
        self.prog["size"].value = (w, h)

    def _texture(self, data: np.ndarray, components: int, dtype: str = "f4"):
        """Rows of `data` as texels, row-major in a `TEX_WIDTH`-wide texture (nearest sampling)."""
        rows = max(1, -(-len(data) // TEX_WIDTH))
        padded = np.zeros((rows * TEX_WIDTH, components), dtype=dtype)
        padded[: len(data), : data.shape[1]] = data
        tex = self.ctx.texture((TEX_WIDTH, rows), components, padded.tobytes(), dtype=dtype)
        tex.filter = (moderngl.NEAREST, moderngl.NEAREST)
        return tex

    @staticmethod
    def _bind(prog, inputs):
        for unit, (name, tex) in enumerate(inputs):
            if name in prog:
                prog[name].value = unit
                tex.use(unit)

    def blend_vertices(self, weights) -> None:
        """Blend the model into the position/normal textures (GPU pass, or numpy + upload for "cpu")."""
        w = self.model.weight_vector(weights)
        if self.blend == "cpu":
            positions = self.model.evaluate(w)
            normals = self.normals + np.tensordot(w, self._normal_deltas, axes=1) if self.model.n_shapes \
                else self.normals
            for tex, values in ((self._blended_pos, positions), (self._blended_nrm, normals)):
                padded = np.zeros((self._rows * TEX_WIDTH, 4), dtype=np.float32)
                padded[: len(values), :3] = values
                tex.write(padded.tobytes())
            return
        if self.model.n_shapes:
            self._blend_prog["weights"].write(w.astype("f4").tobytes())
        self._blend_fbo.use()
        self.ctx.disable(moderngl.DEPTH_TEST | moderngl.CULL_FACE)  # the quad must cover every texel
        self._bind(self._blend_prog, self._blend_inputs)
        self._quad.render(moderngl.TRIANGLE_STRIP)

    def draw(self, weights=None, rotation=np.eye(3), translation=(0, 0, 0.5)) -> None:
        """Render the model blended by `weights` (array or dict; None = neutral) at pose (R, t) model->camera."""
        self.blend_vertices(np.zeros(self.model.n_shapes) if weights is None else weights)
        self.prog["rot"].write(np.asarray(rotation, dtype="f4").T.tobytes())  # GLSL matrices are column-major
        self.prog["trans"].value = tuple(float(x) for x in translation)
        # near/far hug the model (any units, any distance) so the depth buffer keeps its precision
        distance = float((np.asarray(rotation) @ self.centre)[2] + np.asarray(translation, float)[2])
        self.prog["depth_range"].value = (max(distance - 1.5 * self.radius, 1e-3 * self.radius),
                                          distance + 1.5 * self.radius)
        self.fbo.use()
        self.ctx.enable(moderngl.DEPTH_TEST)
        # Back faces are culled: they are half the triangles and hidden behind front ones on a closed head.
        # The pinhole projection flips y, so front faces wind clockwise on screen.
        self.ctx.enable(moderngl.CULL_FACE)
        self.ctx.front_face = "cw"
        self.fbo.clear(*self.background, 1.0, depth=1.0)
        self._fbo_depth_m.clear(0.0, 0.0, 0.0, 0.0)  # a clear sets every attachment; empty depth must read 0
        self.fbo.use()
        self._bind(self.prog, self._draw_inputs)
        self.vao.render()

    def read_color(self) -> np.ndarray:
        """The last frame as `(H,W,3)` uint8 RGB, row 0 at the top."""
        w, h = self.intrinsics.width, self.intrinsics.height
        return np.frombuffer(self.fbo.read(components=3, attachment=0), dtype=np.uint8).reshape(h, w, 3)

    def read_depth(self) -> np.ndarray:
        """The last frame's depth `(H,W)` float32 in metres along the optical axis; 0 where nothing was drawn."""
        w, h = self.intrinsics.width, self.intrinsics.height
        return np.frombuffer(self.fbo.read(components=1, attachment=1, dtype="f4"), dtype=np.float32).reshape(h, w)
