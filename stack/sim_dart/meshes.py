"""Indexed triangle meshes of DART's shape primitives, and a reader for OBJ and STL mesh files.

Every function returns a ``Mesh``: vertex positions (v, 3) and unit normals (v, 3) in the shape's
own frame [m], float32, and triangles (t, 3) uint32 indexing them, counter-clockwise seen from
outside. Smooth surfaces share their vertices between triangles, which the renderer's vertex
stage (the costly one on llvmpipe) then shades once. DART's cylinders, capsules and cones stand
along their z axis, centred at the origin.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from stack.sim_dart.exceptions import RendererError


@dataclass(frozen=True, eq=False)
class Mesh:
    """An indexed triangle mesh."""

    positions: NDArray[np.float32]
    """Vertices (v, 3) [m]."""
    normals: NDArray[np.float32]
    """Unit normals (v, 3)."""
    triangles: NDArray[np.uint32]
    """Vertex indices (t, 3), counter-clockwise from outside."""

    @staticmethod
    def join(parts: list[Mesh]) -> Mesh:
        """One mesh holding all ``parts``."""
        offsets = np.cumsum([0] + [len(p.positions) for p in parts[:-1]])
        return Mesh(
            np.concatenate([p.positions for p in parts]),
            np.concatenate([p.normals for p in parts]),
            np.concatenate([p.triangles + offset for p, offset in zip(parts, offsets, strict=True)]).astype(
                np.uint32
            ),
        )

    def transformed(self, transform: NDArray[np.float64]) -> Mesh:
        """The mesh moved by a rigid ``transform`` (4, 4)."""
        rotation, offset = transform[:3, :3], transform[:3, 3]
        return Mesh(
            (self.positions @ rotation.T + offset).astype(np.float32),
            (self.normals @ rotation.T).astype(np.float32),
            self.triangles,
        )

    def is_faceted(self) -> bool:
        """Whether each triangle's three corners share one normal (a box, not a cylinder's side)."""
        corners = self.normals[self.triangles]
        return bool(np.all(corners == corners[:, :1]))

    def triangle_soup(self) -> NDArray[np.float64]:
        """Corner positions (t, 3, 3) of every triangle [m]."""
        result: NDArray[np.float64] = self.positions[self.triangles].astype(np.float64)
        return result


def _mesh(positions: NDArray[np.float64], normals: NDArray[np.float64], triangles: NDArray[np.int64]) -> Mesh:
    return Mesh(positions.astype(np.float32), normals.astype(np.float32), triangles.astype(np.uint32))


def _grid(positions: NDArray[np.float64], normals: NDArray[np.float64]) -> Mesh:
    """Quads between consecutive rows of ``positions`` (rows, columns, 3), facing outwards.

    Rows run upwards (+z) and columns counter-clockwise seen from +z.
    """
    rows, columns = positions.shape[:2]
    index = np.arange(rows * columns).reshape(rows, columns)
    a, b = index[:-1, :-1], index[:-1, 1:]
    c, d = index[1:, 1:], index[1:, :-1]
    triangles = np.concatenate(
        (np.stack((a, b, c), -1).reshape(-1, 3), np.stack((a, c, d), -1).reshape(-1, 3))
    )
    return _mesh(positions.reshape(-1, 3), normals.reshape(-1, 3), triangles)


def _circle(segments: int) -> NDArray[np.float64]:
    """Unit circle (segments + 1, 3) in the z = 0 plane, the first point repeated at the end."""
    angle = np.linspace(0.0, 2.0 * np.pi, segments + 1)
    return np.column_stack((np.cos(angle), np.sin(angle), np.zeros(segments + 1)))


def _disc(radius: float, z: float, segments: int, up: bool) -> Mesh:
    circle = _circle(segments)
    positions = np.vstack(([0.0, 0.0, z], circle * radius + [0.0, 0.0, z]))
    normals = np.tile([0.0, 0.0, 1.0 if up else -1.0], (segments + 2, 1))
    rim = np.arange(1, segments + 1)
    centre = np.zeros(segments, dtype=int)
    triangles = np.stack((centre, rim, rim + 1) if up else (centre, rim + 1, rim), axis=1)
    return _mesh(positions, normals, triangles)


def _surface_of_revolution(
    radii: NDArray[np.float64],
    heights: NDArray[np.float64],
    normal_r: NDArray[np.float64],
    normal_z: NDArray[np.float64],
    segments: int,
) -> Mesh:
    """A surface swept about z from a profile of rows (radius, height) with profile normals (r, z)."""
    circle = _circle(segments)
    positions = (
        radii[:, None, None] * circle[None]
        + np.column_stack((np.zeros_like(heights), np.zeros_like(heights), heights))[:, None, :]
    )
    normals = (
        normal_r[:, None, None] * circle[None]
        + np.column_stack((np.zeros_like(normal_z), np.zeros_like(normal_z), normal_z))[:, None, :]
    )
    return _grid(positions, normals)


def box(size: NDArray[np.float64]) -> Mesh:
    """A box of edge lengths ``size`` (3,) [m]: four vertices and two triangles per face."""
    half = np.asarray(size, dtype=float) / 2.0
    corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=float) * half
    faces = np.array([(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)])
    positions = corners[faces].reshape(-1, 3)
    quads = positions.reshape(6, 4, 3)
    normal = np.cross(quads[:, 1] - quads[:, 0], quads[:, 2] - quads[:, 0])
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    base = 4 * np.arange(6)[:, None]
    triangles = np.concatenate((base + np.array([0, 1, 2]), base + np.array([0, 2, 3])))
    return _mesh(positions, np.repeat(normal, 4, axis=0), triangles)


def cylinder(radius: float, height: float, segments: int = 24) -> Mesh:
    """An upright cylinder of ``radius`` and ``height`` [m] with both caps."""
    side = _surface_of_revolution(
        np.array([radius, radius]), np.array([-height / 2, height / 2]), np.ones(2), np.zeros(2), segments
    )
    return Mesh.join(
        [side, _disc(radius, height / 2, segments, True), _disc(radius, -height / 2, segments, False)]
    )


def cone(radius: float, height: float, segments: int = 24) -> Mesh:
    """A cone of base ``radius`` at z = -height/2 and apex at z = +height/2 [m]."""
    slope = np.hypot(radius, height)
    side = _surface_of_revolution(
        np.array([radius, 0.0]),
        np.array([-height / 2, height / 2]),
        np.full(2, height / slope),
        np.full(2, radius / slope),
        segments,
    )
    return Mesh.join([side, _disc(radius, -height / 2, segments, False)])


def _rings(segments: int) -> int:
    return max(4, segments // 2)


def sphere(radius: float, segments: int = 24) -> Mesh:
    """A sphere of ``radius`` [m] (a latitude-longitude mesh)."""
    polar = np.linspace(np.pi, 0.0, _rings(segments) + 1)  # bottom to top
    r, z = np.sin(polar), np.cos(polar)
    return _surface_of_revolution(radius * r, radius * z, r, z, segments)


def ellipsoid(diameters: NDArray[np.float64], segments: int = 24) -> Mesh:
    """An ellipsoid of ``diameters`` (3,) [m] along x, y, z."""
    unit = sphere(1.0, segments)
    half = np.asarray(diameters, dtype=float) / 2.0
    normals = unit.normals / half
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    return _mesh(unit.positions * half, normals, unit.triangles.astype(np.int64))


def capsule(radius: float, height: float, segments: int = 24) -> Mesh:
    """A capsule: a cylinder of ``radius`` and ``height`` [m] between two hemispheres."""
    rings = max(2, segments // 4)
    lower = np.linspace(np.pi, np.pi / 2, rings + 1)
    upper = np.linspace(np.pi / 2, 0.0, rings + 1)
    polar = np.concatenate((lower, upper))
    shift = np.concatenate((np.full(rings + 1, -height / 2), np.full(rings + 1, height / 2)))
    r, z = np.sin(polar), np.cos(polar)
    # The two equator rows bound the cylinder; their normals are radial, as the side's are.
    return _surface_of_revolution(radius * r, radius * z + shift, r, z, segments)


def flat_normals(corners: NDArray[np.float64]) -> NDArray[np.float64]:
    """Unit normals (t, 3) of triangles ``corners`` (t, 3, 3) from their winding."""
    normal = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    length = np.linalg.norm(normal, axis=1, keepdims=True)
    result: NDArray[np.float64] = np.divide(normal, length, out=np.zeros_like(normal), where=length > 0)
    return result


def _read_obj(text: str) -> NDArray[np.float64]:
    vertices: list[list[float]] = []
    corners: list[list[float]] = []
    for line in text.splitlines():
        fields = line.split()
        if not fields:
            continue
        if fields[0] == "v":
            vertices.append([float(x) for x in fields[1:4]])
        elif fields[0] == "f":
            index = [int(f.split("/")[0]) for f in fields[1:]]
            index = [i - 1 if i > 0 else len(vertices) + i for i in index]
            for k in range(1, len(index) - 1):  # fan-triangulate polygons
                corners += [vertices[index[0]], vertices[index[k]], vertices[index[k + 1]]]
    return np.array(corners, dtype=float).reshape(-1, 3, 3)


def _read_stl(data: bytes) -> NDArray[np.float64]:
    if len(data) >= 84:
        (count,) = struct.unpack_from("<I", data, 80)
        if len(data) == 84 + 50 * count:
            record = np.dtype([("normal", "<f4", 3), ("corners", "<f4", (3, 3)), ("attribute", "<u2")])
            return np.frombuffer(data, dtype=record, count=count, offset=84)["corners"].astype(float)
    text = data.decode("ascii", errors="replace")
    rows = [line.split()[1:4] for line in text.splitlines() if line.strip().startswith("vertex")]
    return np.array(rows, dtype=float).reshape(-1, 3, 3)


MESH_READERS = {
    ".obj": lambda path: _read_obj(path.read_text()),
    ".stl": lambda path: _read_stl(path.read_bytes()),
}
"""File suffix -> reader returning triangle corners (t, 3, 3)."""


def mesh_file(path: str | Path, scale: NDArray[np.float64]) -> Mesh:
    """The triangles of an OBJ or STL file scaled by ``scale`` (3,), flat-shaded.

    Raises:
        RendererError: for a missing, empty, malformed or unsupported file.
    """
    path = Path(path)
    if not path.is_file():
        raise RendererError(f"mesh file {path} does not exist; fix the mesh path in the robot description")
    reader = MESH_READERS.get(path.suffix.lower())
    if reader is None:
        raise RendererError(
            f"mesh {path}: the renderer reads {sorted(MESH_READERS)} files; convert it to one"
        )
    try:
        corners = reader(path)
    except (ValueError, IndexError, struct.error) as error:
        raise RendererError(f"mesh {path} is malformed ({error}); re-export it as .obj or .stl") from error
    if len(corners) == 0:
        raise RendererError(f"mesh {path} holds no triangles")
    corners = corners * np.asarray(scale, dtype=float)
    normals = np.repeat(flat_normals(corners), 3, axis=0)
    return _mesh(corners.reshape(-1, 3), normals, np.arange(3 * len(corners)).reshape(-1, 3))
