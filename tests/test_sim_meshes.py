import math
import struct
from pathlib import Path

import numpy as np
import pytest

from stack.sim_dart import meshes
from stack.sim_dart.exceptions import RendererError

PRIMITIVES = {
    "box": (meshes.box(np.array([0.1, 0.2, 0.3])), 0.1 * 0.2 * 0.3),
    "cylinder": (meshes.cylinder(0.05, 0.2, 32), math.pi * 0.05**2 * 0.2),
    "cone": (meshes.cone(0.05, 0.2, 32), math.pi * 0.05**2 * 0.2 / 3),
    "sphere": (meshes.sphere(0.05, 32), 4 / 3 * math.pi * 0.05**3),
    "ellipsoid": (meshes.ellipsoid(np.array([0.1, 0.2, 0.3]), 32), 4 / 3 * math.pi * 0.05 * 0.1 * 0.15),
    "capsule": (meshes.capsule(0.05, 0.2, 32), math.pi * 0.05**2 * 0.2 + 4 / 3 * math.pi * 0.05**3),
}


def signed_volume(mesh: meshes.Mesh) -> float:
    corners = mesh.triangle_soup()
    return float(np.einsum("ij,ij->i", corners[:, 0], np.cross(corners[:, 1], corners[:, 2])).sum() / 6)


@pytest.mark.parametrize("name", sorted(PRIMITIVES))
def test_primitive_is_closed_outward_and_has_the_right_volume(name: str) -> None:
    mesh, volume = PRIMITIVES[name]
    # Outward winding gives a positive volume; a hole or a flipped face would change it.
    assert signed_volume(mesh) == pytest.approx(volume, rel=0.02)
    corners = mesh.triangle_soup()
    face = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    area = np.linalg.norm(face, axis=1)
    real = area > 1e-12  # poles and apexes leave degenerate triangles
    centroid = corners.mean(axis=1)
    assert np.all(np.einsum("ij,ij->i", face[real], centroid[real]) > 0), "a face points inwards"
    # Every vertex normal is unit and on the same side as the faces using it.
    np.testing.assert_allclose(np.linalg.norm(mesh.normals, axis=1), 1.0, atol=1e-5)
    vertex_normals = mesh.normals[mesh.triangles]
    assert np.all(np.einsum("ij,ikj->ik", face[real], vertex_normals[real]) > 0)


def test_smooth_surfaces_share_vertices() -> None:
    mesh = meshes.cylinder(0.05, 0.2, 24)
    assert len(mesh.positions) < 0.5 * mesh.triangles.size


@pytest.mark.parametrize("name", sorted(PRIMITIVES))
def test_only_flat_sided_meshes_are_faceted(name: str) -> None:
    mesh, _ = PRIMITIVES[name]
    assert mesh.is_faceted() == (name == "box")
    turned = np.eye(4)
    turned[:3, :3] = [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]
    assert mesh.transformed(turned).is_faceted() == (name == "box")


def test_transformed_moves_positions_and_turns_normals() -> None:
    mesh = meshes.box(np.array([0.1, 0.1, 0.1]))
    transform = np.eye(4)
    transform[:3, :3] = [[0, -1, 0], [1, 0, 0], [0, 0, 1]]
    transform[:3, 3] = (1.0, 2.0, 3.0)
    moved = mesh.transformed(transform)
    np.testing.assert_allclose(moved.positions.mean(axis=0), (1.0, 2.0, 3.0), atol=1e-6)
    np.testing.assert_allclose(moved.normals, mesh.normals @ transform[:3, :3].T, atol=1e-6)
    assert signed_volume(moved) == pytest.approx(1e-3, rel=1e-4)


CUBE_OBJ = """# unit cube with quads and a negative index
v 0 0 0
v 1 0 0
v 1 1 0
v 0 1 0
v 0 0 1
v 1 0 1
v 1 1 1
v 0 1 1
f 1 4 3 2
f 5 6 7 8
f 1 2 6 5
f 2/1 3/1 7/1 6/1
f 3 4 8 7
f 4 1 5 -1
"""


def test_obj_reader_triangulates_faces(tmp_path: Path) -> None:
    path = tmp_path / "cube.obj"
    path.write_text(CUBE_OBJ)
    mesh = meshes.mesh_file(path, np.array([0.1, 0.2, 0.3]))
    assert mesh.triangles.shape == (12, 3)
    assert signed_volume(mesh) == pytest.approx(0.1 * 0.2 * 0.3, rel=1e-5)


def test_binary_and_ascii_stl_read_alike(tmp_path: Path) -> None:
    obj = tmp_path / "cube.obj"
    obj.write_text(CUBE_OBJ)
    corners = meshes.mesh_file(obj, np.ones(3)).triangle_soup()
    binary = bytearray(b"\0" * 80 + struct.pack("<I", len(corners)))
    lines = ["solid cube"]
    for tri in corners:
        binary += struct.pack("<12fH", 0, 0, 0, *tri.reshape(-1), 0)
        lines += [
            "facet normal 0 0 0",
            "outer loop",
            *(f"vertex {x} {y} {z}" for x, y, z in tri),
            "endloop",
            "endfacet",
        ]
    (tmp_path / "b.stl").write_bytes(bytes(binary))
    (tmp_path / "a.stl").write_text("\n".join([*lines, "endsolid cube"]))
    for name in ("a.stl", "b.stl"):
        mesh = meshes.mesh_file(tmp_path / name, np.ones(3))
        np.testing.assert_allclose(mesh.triangle_soup(), corners, atol=1e-6)


def test_bad_mesh_files_are_refused_with_the_reason(tmp_path: Path) -> None:
    with pytest.raises(RendererError, match="does not exist"):
        meshes.mesh_file(tmp_path / "missing.obj", np.ones(3))
    (tmp_path / "part.dae").write_text("<COLLADA/>")
    with pytest.raises(RendererError, match="convert"):
        meshes.mesh_file(tmp_path / "part.dae", np.ones(3))
    (tmp_path / "empty.obj").write_text("# nothing\n")
    with pytest.raises(RendererError, match="no triangles"):
        meshes.mesh_file(tmp_path / "empty.obj", np.ones(3))
    (tmp_path / "bad.obj").write_text("v 0 0 zero\nf 1 2 3\n")
    with pytest.raises(RendererError, match="malformed"):
        meshes.mesh_file(tmp_path / "bad.obj", np.ones(3))
