"""An OpenGL renderer of a DART scene: RGB (uint8) and metric z-depth (float32) from a pinhole camera.

Speed comes from doing the scene walk once. Every visual shape is tessellated in its body's frame
and uploaded into one vertex buffer, grouped by body. A frame then costs one world-transform read
per moving body, one batched matrix product on the CPU, one uniform and one draw call per body
(static bodies at one pose share theirs), and two ``glReadPixels``. (A single draw indexing an
array of body matrices per vertex is twice as slow on llvmpipe, which gathers such indexed
uniforms vertex by vertex.) Boxes, whose triangles each have one normal, are lit once per
triangle, curved shapes per fragment. Bodies that hide much of the scene
(``RendererConfig.draw_first``, the table) are drawn early, so the depth test rejects what they
hide before it is shaded. The fragment shaders write the eye-space z-depth into a float colour
attachment, so depth is metric without inverting the z-buffer.
"""

from __future__ import annotations

import ctypes
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, cast

import cv2
import dartpy as dart
import numpy as np
from numpy.typing import NDArray

from stack.sim_dart import meshes
from stack.sim_dart.camera import CameraModel
from stack.sim_dart.config import LightConfig, RendererConfig
from stack.sim_dart.exceptions import RendererError
from stack.sim_dart.gl_context import GLContext, bare_function, create_context

ShapeMesher = Callable[[Any, int], meshes.Mesh]
_DrawCall = tuple["_Program", ctypes.c_void_p, int, ctypes.c_void_p]
"""(program, body matrix pointer, index count, index byte offset)"""

SHAPE_MESHERS: dict[str, ShapeMesher] = {
    "BoxShape": lambda shape, _: meshes.box(shape.getSize()),
    "CylinderShape": lambda shape, n: meshes.cylinder(shape.getRadius(), shape.getHeight(), n),
    "SphereShape": lambda shape, n: meshes.sphere(shape.getRadius(), n),
    "EllipsoidShape": lambda shape, n: meshes.ellipsoid(shape.getDiameters(), n),
    "CapsuleShape": lambda shape, n: meshes.capsule(shape.getRadius(), shape.getHeight(), n),
    "ConeShape": lambda shape, n: meshes.cone(shape.getRadius(), shape.getHeight(), n),
    "MeshShape": lambda shape, _: meshes.mesh_file(shape.getMeshPath(), shape.getScale()),
}
"""DART shape type name -> tessellation in the shape's frame."""

_SHADE = """
uniform vec3 u_to_light;
uniform float u_intensity;
uniform float u_ambient;
// Diffuse light on the side that faces the camera, whatever the mesh's winding.
vec4 shade(vec3 normal, vec3 eye, vec4 color) {
    vec3 n = normalize(normal);
    if (dot(n, eye) > 0.0) n = -n;
    float diffuse = max(dot(n, u_to_light), 0.0);
    return vec4(min(color.rgb * (u_ambient + u_intensity * diffuse), 1.0), 1.0);
}
"""

_INPUTS = """
#version 330 core
layout(location = 0) in vec3 a_position;
layout(location = 1) in vec3 a_normal;
layout(location = 2) in vec4 a_color;
uniform mat4 u_eye_from_body;
uniform mat4 u_projection;
"""

_SMOOTH_VERTEX_SHADER = (
    _INPUTS
    + """
out vec3 v_normal;
out vec3 v_eye;
out vec4 v_color;
void main() {
    vec4 eye = u_eye_from_body * vec4(a_position, 1.0);
    v_normal = mat3(u_eye_from_body) * a_normal;
    v_eye = eye.xyz;
    v_color = a_color;
    gl_Position = u_projection * eye;
}
"""
)

_SMOOTH_FRAGMENT_SHADER = (
    "#version 330 core\n"
    + _SHADE
    + """
in vec3 v_normal;
in vec3 v_eye;
in vec4 v_color;
layout(location = 0) out vec4 o_color;
layout(location = 1) out float o_depth;
void main() {
    o_color = shade(v_normal, v_eye, v_color);
    o_depth = -v_eye.z;
}
"""
)

# A faceted triangle has one normal and one colour, so one lit colour: its provoking corner is
# shaded and no fragment is lit again.
_FACETED_VERTEX_SHADER = (
    _INPUTS
    + _SHADE
    + """
flat out vec4 v_color;
out float v_depth;
void main() {
    vec4 eye = u_eye_from_body * vec4(a_position, 1.0);
    v_color = shade(mat3(u_eye_from_body) * a_normal, eye.xyz, a_color);
    v_depth = -eye.z;
    gl_Position = u_projection * eye;
}
"""
)

_FACETED_FRAGMENT_SHADER = """
#version 330 core
flat in vec4 v_color;
in float v_depth;
layout(location = 0) out vec4 o_color;
layout(location = 1) out float o_depth;
void main() {
    o_color = v_color;
    o_depth = v_depth;
}
"""

_FLOATS_PER_VERTEX = 10  # position 3, normal 3, colour 4


@dataclass(frozen=True, eq=False)
class VisualShape:
    """One visual shape baked into its body's frame."""

    body: int
    """Index of the body in ``Renderer.bodies``."""
    node: dart.dynamics.ShapeNode
    """The DART shape node (its visual aspect holds the colour)."""
    mesh: meshes.Mesh
    """The shape's triangles in the body frame [m]."""


def visual_shapes(
    skeletons: Sequence[dart.dynamics.Skeleton], segments: int = 24, first: Sequence[str] = ()
) -> tuple[list[dart.dynamics.BodyNode], list[VisualShape]]:
    """Walk the skeletons once: the bodies that carry visuals, and every visual shape on them.

    Bodies come skeleton by skeleton, in each the bodies named in ``first`` (in that order) before
    the others (in the skeleton's order); that is the order they are drawn in.

    Raises:
        RendererError: for a shape type the renderer cannot tessellate.
    """
    bodies: list[dart.dynamics.BodyNode] = []
    shapes: list[VisualShape] = []
    rank = {name: k for k, name in enumerate(first)}
    for skeleton in skeletons:
        ordered = sorted(skeleton.getBodyNodes(), key=lambda body: rank.get(body.getName(), len(rank)))
        for body in ordered:
            index = len(bodies)
            for k in range(body.getNumShapeNodes()):
                node = body.getShapeNode(k)
                if not node.hasVisualAspect() or node.getVisualAspect().isHidden():
                    continue
                shape = node.getShape()
                mesher = SHAPE_MESHERS.get(shape.getType())
                if mesher is None:
                    raise RendererError(
                        f"shape node {node.getName()!r} holds a {shape.getType()}, which the renderer cannot "
                        f"draw ({sorted(SHAPE_MESHERS)}); remove its visual aspect or use one of those"
                    )
                mesh = mesher(shape, segments).transformed(node.getRelativeTransform().matrix())
                shapes.append(VisualShape(body=index, node=node, mesh=mesh))
            if shapes and shapes[-1].body == index:
                bodies.append(body)
    return bodies, shapes


def _vertex_array(shapes: Sequence[VisualShape]) -> NDArray[np.float32]:
    """Interleaved vertices (n, 10): position, normal, colour; shapes in order (grouped by body)."""
    blocks = [
        np.hstack(
            (
                shape.mesh.positions,
                shape.mesh.normals,
                np.tile(shape.node.getVisualAspect().getRGBA(), (len(shape.mesh.positions), 1)),
            )
        )
        for shape in shapes
    ]
    return np.ascontiguousarray(np.vstack(blocks), dtype=np.float32)


def _index_array(shapes: Sequence[VisualShape]) -> tuple[NDArray[np.uint32], list[tuple[int, int]]]:
    """All triangles as one index array, and each body's (first index, index count) in it."""
    offsets = np.cumsum([0] + [len(shape.mesh.positions) for shape in shapes[:-1]])
    indices = np.concatenate(
        [shape.mesh.triangles.reshape(-1) + offset for shape, offset in zip(shapes, offsets, strict=True)]
    ).astype(np.uint32)
    counts = np.zeros(shapes[-1].body + 1, dtype=int)
    for shape in shapes:
        counts[shape.body] += shape.mesh.triangles.size
    firsts = np.cumsum(counts) - counts
    return indices, list(zip(firsts.tolist(), counts.tolist(), strict=True))


@dataclass(frozen=True)
class _Program:
    """A linked shader program and its uniforms' locations."""

    id: int
    uniforms: dict[str, int]


class _Framebuffer:
    """An FBO with an RGBA8 colour, an R32F z-depth colour and a depth buffer, of one size."""

    def __init__(self, gl: Any, width: int, height: int) -> None:
        self.width, self.height = width, height
        self.fbo = gl.glGenFramebuffers(1)
        gl.glBindFramebuffer(gl.GL_FRAMEBUFFER, self.fbo)
        self.buffers = gl.glGenRenderbuffers(3)
        attachments = (
            (gl.GL_RGBA8, gl.GL_COLOR_ATTACHMENT0),
            (gl.GL_R32F, gl.GL_COLOR_ATTACHMENT1),
            (gl.GL_DEPTH_COMPONENT24, gl.GL_DEPTH_ATTACHMENT),
        )
        for buffer, (storage, attachment) in zip(self.buffers, attachments, strict=True):
            gl.glBindRenderbuffer(gl.GL_RENDERBUFFER, buffer)
            gl.glRenderbufferStorage(gl.GL_RENDERBUFFER, storage, width, height)
            gl.glFramebufferRenderbuffer(gl.GL_FRAMEBUFFER, attachment, gl.GL_RENDERBUFFER, buffer)
        gl.glDrawBuffers(2, [gl.GL_COLOR_ATTACHMENT0, gl.GL_COLOR_ATTACHMENT1])
        status = gl.glCheckFramebufferStatus(gl.GL_FRAMEBUFFER)
        if status != gl.GL_FRAMEBUFFER_COMPLETE:
            raise RendererError(f"framebuffer {width}x{height} is incomplete (status {status:#x})")
        # Colour is read as RGBA, the renderbuffer's own layout, which Mesa copies without converting.
        self.rgba = np.empty((height, width, 4), dtype=np.uint8)
        self.depth = np.empty((height, width), dtype=np.float32)
        self.rgba_pointer = ctypes.c_void_p(self.rgba.ctypes.data)
        self.depth_pointer = ctypes.c_void_p(self.depth.ctypes.data)


class Renderer:
    """Draws every visual shape of some DART skeletons; one GL context per renderer.

    Args:
        skeletons: the skeletons to draw (their visual shapes are read now; see ``rebuild``).
        config: backend, lighting, background and tessellation.
    """

    def __init__(
        self, skeletons: Sequence[dart.dynamics.Skeleton], config: RendererConfig | None = None
    ) -> None:
        self.config = config or RendererConfig()
        self._skeletons = list(skeletons)
        self.context: GLContext = create_context(self.config.backend)
        try:
            self._build()
        except BaseException:
            # A renderer that fails to build (no visual shapes, shaders that do not compile) must
            # not keep its context: each costs a few MB and OSMesa keeps them to the process's end.
            self.context.close()
            raise

    def _build(self) -> None:
        """Everything of ``__init__`` after the context: the GL entry points, buffers and the scene."""
        from OpenGL import GL
        from OpenGL.raw.GL.VERSION import GL_1_0, GL_1_1, GL_2_0, GL_3_0

        # The per-frame calls go straight to the driver with ready pointers: no argument wrapping.
        self._gl = GL
        uint, int_, float_, pointer = ctypes.c_uint, ctypes.c_int, ctypes.c_float, ctypes.c_void_p
        self._bind_framebuffer = bare_function(GL_3_0.glBindFramebuffer, None, uint, uint)
        self._viewport = bare_function(GL_1_0.glViewport, None, int_, int_, int_, int_)
        self._clear_buffer = bare_function(GL_3_0.glClearBufferfv, None, uint, int_, pointer)
        self._use_program = bare_function(GL_2_0.glUseProgram, None, uint)
        self._uniform_matrix = bare_function(
            GL_2_0.glUniformMatrix4fv, None, int_, int_, ctypes.c_ubyte, pointer
        )
        self._uniform3 = bare_function(GL_2_0.glUniform3f, None, int_, float_, float_, float_)
        self._bind_vertex_array = bare_function(GL_3_0.glBindVertexArray, None, uint)
        self._draw = bare_function(GL_1_1.glDrawElements, None, uint, int_, uint, pointer)
        self._read_buffer = bare_function(GL_1_0.glReadBuffer, None, uint)
        self._read_pixels = bare_function(
            GL_1_0.glReadPixels, None, int_, int_, int_, int_, uint, uint, pointer
        )
        self._camera: CameraModel | None = None
        self._intrinsics: tuple[float, ...] = ()
        self._view = np.eye(4)
        self._projection = np.eye(4, dtype=np.float32)
        self._projection_pointer = ctypes.c_void_p(self._projection.ctypes.data)
        self._far = np.zeros(4, dtype=np.float32)
        self._far_pointer = ctypes.c_void_p(self._far.ctypes.data)
        self._to_light_eye = (0.0, 0.0, 0.0)
        self._background = np.asarray(self.config.background, dtype=np.float32)
        self._background_pointer = ctypes.c_void_p(self._background.ctypes.data)
        self._depth_one = np.ones(1, dtype=np.float32)
        self._depth_one_pointer = ctypes.c_void_p(self._depth_one.ctypes.data)
        self._framebuffers: dict[tuple[int, int], _Framebuffer] = {}
        self._programs: dict[bool, _Program] = {}  # by faceted
        self._vao = GL.glGenVertexArrays(1)
        self._vbo, self._ibo = GL.glGenBuffers(2)
        self.light = self.config.light
        self.rebuild()
        GL.glEnable(GL.GL_DEPTH_TEST)
        GL.glPixelStorei(GL.GL_PACK_ALIGNMENT, 1)

    @property
    def backend(self) -> str:
        """The GL backend in use: ``osmesa`` or ``egl``."""
        return self.context.name

    # Scene ------------------------------------------------------------------------------------------

    def rebuild(self) -> None:
        """Walk the skeletons' visual shapes again and upload them (after adding or changing shapes)."""
        gl = self._gl
        self._make_current()
        self.bodies, self.shapes = visual_shapes(
            self._skeletons, self.config.segments, self.config.draw_first
        )
        if not self.shapes:
            raise RendererError("the skeletons hold no visual shapes to draw")
        # Bodies that no joint moves keep their transform: fetch them once, not every frame.
        # getTransform() is the world transform, at half getWorldTransform()'s cost in dartpy.
        self._moving = [
            (i, b.getTransform) for i, b in enumerate(self.bodies) if b.getNumDependentGenCoords() > 0
        ]
        self._world_from_body = np.empty((len(self.bodies), 4, 4))
        for i, body in enumerate(self.bodies):
            self._world_from_body[i] = body.getWorldTransform().matrix()
        self._eye_from_body = np.empty((len(self.bodies), 4, 4), dtype=np.float32)
        if not self._programs:
            self._compile()
        self._vertices = _vertex_array(self.shapes)
        indices, ranges = _index_array(self.shapes)
        faceted = [self.config.facet_lighting] * len(self.bodies)
        for shape in self.shapes:
            faceted[shape.body] = faceted[shape.body] and shape.mesh.is_faceted()
        self._draws = self._draw_calls(ranges, {i for i, _ in self._moving}, faceted)
        gl.glBindVertexArray(self._vao)
        gl.glBindBuffer(gl.GL_ARRAY_BUFFER, self._vbo)
        gl.glBufferData(gl.GL_ARRAY_BUFFER, self._vertices.nbytes, self._vertices, gl.GL_STATIC_DRAW)
        gl.glBindBuffer(gl.GL_ELEMENT_ARRAY_BUFFER, self._ibo)
        gl.glBufferData(gl.GL_ELEMENT_ARRAY_BUFFER, indices.nbytes, indices, gl.GL_STATIC_DRAW)
        stride = _FLOATS_PER_VERTEX * 4
        for location, (size, offset) in enumerate(((3, 0), (3, 3), (4, 6))):
            gl.glEnableVertexAttribArray(location)
            gl.glVertexAttribPointer(location, size, gl.GL_FLOAT, False, stride, ctypes.c_void_p(offset * 4))
        self.set_light(self.light)

    def _draw_calls(
        self, ranges: list[tuple[int, int]], moving: set[int], faceted: list[bool]
    ) -> list[_DrawCall]:
        """The draws, in drawing order.

        A body whose shapes are all faceted (boxes) is lit once per triangle, the others per
        fragment: a tenth off an 84 px frame of the wrist camera on llvmpipe. The smooth bodies
        are drawn first, then the faceted, so the program changes once a frame. Within each kind
        the order stays, and the bodies that meet at one depth are of one kind (the links and the
        pedestal, the fingers and the cube), so every pixel stays as well. Consecutive
        static bodies with the same world transform and kind (the scene's, all fixed to the world
        at its origin) share one draw: the same triangles in the same order, so the same pixels,
        for one call fewer each.
        """
        address = self._eye_from_body.ctypes.data
        draws: list[tuple[int, int, int]] = []  # body, first index, count
        for body, (first, count) in enumerate(ranges):
            if (
                draws
                and body not in moving
                and draws[-1][0] not in moving
                and faceted[body] == faceted[draws[-1][0]]
            ):
                last, last_first, last_count = draws[-1]
                if last_first + last_count == first and np.array_equal(
                    self._world_from_body[last], self._world_from_body[body]
                ):
                    draws[-1] = (last, last_first, last_count + count)
                    continue
            draws.append((body, first, count))
        draws.sort(key=lambda draw: faceted[draw[0]])
        programs = self._programs
        # Byte offsets into the index buffer, as the pointers glDrawElements takes.
        return [
            (programs[faceted[body]], ctypes.c_void_p(address + 64 * body), count, ctypes.c_void_p(4 * first))
            for body, first, count in draws
        ]

    def refresh_colors(self) -> None:
        """Read every visual shape's colour from DART again (after randomising colours); cheap."""
        gl = self._gl
        self._make_current()
        start = 0
        for shape in self.shapes:
            end = start + len(shape.mesh.positions)
            self._vertices[start:end, 6:10] = shape.node.getVisualAspect().getRGBA()
            start = end
        gl.glBindBuffer(gl.GL_ARRAY_BUFFER, self._vbo)
        gl.glBufferSubData(gl.GL_ARRAY_BUFFER, 0, self._vertices.nbytes, self._vertices)

    def set_light(self, light: LightConfig) -> None:
        """Use ``light`` from the next frame on."""
        gl = self._gl
        self._make_current()  # the uniforms go to this renderer's programs, not the current context's
        self.light = light
        direction = -np.asarray(light.direction, dtype=float)
        self._to_light = (direction / np.linalg.norm(direction)).astype(np.float32)
        self._camera = None  # the light in the eye frame goes with the camera's matrices
        for program in self._programs.values():
            gl.glUseProgram(program.id)
            gl.glUniform1f(program.uniforms["u_intensity"], light.intensity)
            gl.glUniform1f(program.uniforms["u_ambient"], light.ambient)

    def _compile(self) -> None:
        gl = self._gl
        from OpenGL.GL import shaders

        names = ("u_eye_from_body", "u_projection", "u_to_light", "u_intensity", "u_ambient")
        sources = {
            False: (_SMOOTH_VERTEX_SHADER, _SMOOTH_FRAGMENT_SHADER),
            True: (_FACETED_VERTEX_SHADER, _FACETED_FRAGMENT_SHADER),
        }
        for faceted, (vertex, fragment) in sources.items():
            try:
                program = shaders.compileProgram(
                    shaders.compileShader(vertex, gl.GL_VERTEX_SHADER),
                    shaders.compileShader(fragment, gl.GL_FRAGMENT_SHADER),
                    validate=False,
                )
            except (RuntimeError, shaders.ShaderCompilationError) as error:
                message = f"the renderer's shaders do not compile on this driver: {error}"
                raise RendererError(message) from error
            uniforms = {name: gl.glGetUniformLocation(program, name) for name in names}
            self._programs[faceted] = _Program(int(program), uniforms)

    def _framebuffer(self, width: int, height: int) -> _Framebuffer:
        framebuffer = self._framebuffers.get((width, height))
        if framebuffer is None:
            framebuffer = self._framebuffers[(width, height)] = _Framebuffer(self._gl, width, height)
        return framebuffer

    # Frames -----------------------------------------------------------------------------------------

    def render(self, camera: CameraModel) -> tuple[NDArray[np.uint8], NDArray[np.float32]]:
        """One frame through ``camera``.

        Returns:
            rgb: (height, width, 3) uint8, top row first.
            depth: (height, width) float32 z-depth along the optical axis [m]; ``camera.far`` where
                nothing is seen.
        """
        gl = self._gl
        self._make_current()
        world_from_body = self._world_from_body
        for i, transform in self._moving:
            world_from_body[i] = transform().matrix()
        view = self._camera_matrices(camera)
        np.matmul(view, world_from_body, out=self._eye_from_body, casting="same_kind")
        framebuffer = self._framebuffer(camera.width, camera.height)
        w, h = camera.width, camera.height
        self._bind_framebuffer(gl.GL_FRAMEBUFFER, framebuffer.fbo)
        self._viewport(0, 0, w, h)
        clear = self._clear_buffer
        clear(gl.GL_COLOR, 0, self._background_pointer)
        clear(gl.GL_COLOR, 1, self._far_pointer)
        clear(gl.GL_DEPTH, 0, self._depth_one_pointer)
        use, upload, draw = self._use_program, self._uniform_matrix, self._draw
        for program in self._programs.values():
            use(program.id)
            upload(program.uniforms["u_projection"], 1, True, self._projection_pointer)
            self._uniform3(program.uniforms["u_to_light"], *self._to_light_eye)  # lit in the eye frame
        self._bind_vertex_array(self._vao)
        triangles, index_type = gl.GL_TRIANGLES, gl.GL_UNSIGNED_INT
        current = None
        for program, pointer, count, offset in self._draws:
            if program is not current:
                use(program.id)
                location, current = program.uniforms["u_eye_from_body"], program
            upload(location, 1, True, pointer)
            draw(triangles, count, index_type, offset)
        self._read_buffer(gl.GL_COLOR_ATTACHMENT0)
        self._read_pixels(0, 0, w, h, gl.GL_RGBA, gl.GL_UNSIGNED_BYTE, framebuffer.rgba_pointer)
        self._read_buffer(gl.GL_COLOR_ATTACHMENT1)
        self._read_pixels(0, 0, w, h, gl.GL_RED, gl.GL_FLOAT, framebuffer.depth_pointer)
        # OpenCV drops the alpha channel some 25 times faster than a strided numpy copy does.
        rgb = cast(NDArray[np.uint8], cv2.cvtColor(framebuffer.rgba, cv2.COLOR_RGBA2RGB))
        return rgb, framebuffer.depth.copy()

    def _camera_matrices(self, camera: CameraModel) -> NDArray[np.float64]:
        """The GL view (4, 4) of ``camera``; its projection, far plane and eye-frame light go to buffers.

        All are kept while the same camera (and light) is used.
        """
        if self._camera is not camera:
            # A moving camera is a new model every frame with the same intrinsics: only its view changes.
            c = camera
            intrinsics = (c.width, c.height, c.fx, c.fy, c.cx, c.cy, c.near, c.far)
            if intrinsics != self._intrinsics:
                projection = camera.gl_projection()
                # Rows come back from glReadPixels bottom first; drawing upside down makes them top first.
                projection[1] *= -1.0
                self._projection[:] = projection
                self._far[0] = camera.far
                self._intrinsics = intrinsics
            self._camera = camera
            self._view = camera.gl_view()
            to_light = self._view[:3, :3] @ self._to_light
            self._to_light_eye = (float(to_light[0]), float(to_light[1]), float(to_light[2]))
        return self._view

    def _make_current(self) -> None:
        """Make the renderer's context current, or a RendererError once ``close`` released it."""
        if self.context.closed:
            raise RendererError(
                "the renderer is closed (close() released its GL context); create a new Renderer to draw"
            )
        self.context.make_current()

    def close(self) -> None:
        """Release the GL context; later calls that draw raise RendererError. Closing twice is harmless."""
        self.context.close()
