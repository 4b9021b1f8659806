import numpy as np
import pytest
import trimesh

from synth.errors import MeshError
from synth.geometry.meshio import load_surface
from synth.geometry.tetmesh import (
    BACKENDS,
    TetMesh,
    boundary_faces,
    check_tetmesh,
    structured_box_tetmesh,
    tet_signed_volumes,
    tetrahedralize,
)


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("name", ["bar", "sphere", pytest.param("tube", marks=pytest.mark.slow)])
def test_backends_give_checked_meshes(backend, name):
    surface = load_surface(name)
    mesh = tetrahedralize(surface, backend=backend, resolution=0.08)
    assert mesh.tets.dtype == np.int64 and mesh.vertices.shape[1] == 3
    assert np.all(tet_signed_volumes(mesh.vertices, mesh.tets) > 0)
    rtol = 1e-6 if backend == "tetgen" else 0.05
    assert mesh.volume == pytest.approx(surface.volume, rel=rtol)
    # the boundary of the tet mesh is a closed, outward surface enclosing the same volume
    boundary = trimesh.Trimesh(mesh.vertices, boundary_faces(mesh.tets), process=True)
    assert boundary.is_watertight
    assert boundary.volume == pytest.approx(mesh.volume, rel=1e-9)


def test_resolution_refines():
    coarse = tetrahedralize("cube", resolution=0.2, cache=False)
    fine = tetrahedralize("cube", resolution=0.05, cache=False)
    assert fine.n_tets > 8 * coarse.n_tets


def test_cache_makes_pytetwild_reproducible(tmp_path):
    first = tetrahedralize("bar", backend="pytetwild", resolution=0.1, cache_dir=tmp_path)
    files = list((tmp_path / "tetmesh").glob("*.npz"))
    assert len(files) == 1
    second = tetrahedralize("bar", backend="pytetwild", resolution=0.1, cache_dir=tmp_path)
    np.testing.assert_array_equal(first.vertices, second.vertices)
    np.testing.assert_array_equal(first.tets, second.tets)
    assert first.source_hash == second.source_hash
    # a different resolution is a different entry
    tetrahedralize("bar", backend="pytetwild", resolution=0.2, cache_dir=tmp_path)
    assert len(list((tmp_path / "tetmesh").glob("*.npz"))) == 2
    assert not list((tmp_path / "tetmesh").glob("*.tmp*"))


def test_tetgen_is_deterministic():
    a = tetrahedralize("tube", resolution=0.08, cache=False)
    b = tetrahedralize("tube", resolution=0.08, cache=False)
    np.testing.assert_array_equal(a.tets, b.tets)


def test_inverted_surface_is_accepted_by_tetgen():
    surface = trimesh.creation.box(extents=(1, 2, 3))
    surface.invert()
    mesh = tetrahedralize(surface, cache=False, resolution=0.2)
    assert mesh.volume == pytest.approx(6.0)


@pytest.mark.parametrize(
    "surface, backend, message",
    [
        (trimesh.Trimesh(np.zeros((0, 3)), np.zeros((0, 3), dtype=int), process=False), "tetgen", "empty"),
        (trimesh.Trimesh([[0, 0, 0], [1, 0, 0], [0, np.nan, 0], [0, 0, 1]], [[0, 1, 2], [0, 1, 3], [1, 2, 3], [0, 2, 3]], process=False), "tetgen", "non-finite"),
        (trimesh.Trimesh([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]], [[0, 1, 2], [1, 3, 2], [0, 2, 1], [1, 2, 3]], process=False), "tetgen", "zero extent"),
        (trimesh.Trimesh(trimesh.creation.box().vertices, trimesh.creation.box().faces[:-2], process=False), "tetgen", "not watertight"),
    ],
    ids=["empty", "nan", "flat", "open"],
)
def test_bad_surfaces_get_clear_errors(surface, backend, message):
    with pytest.raises(MeshError, match=message):
        tetrahedralize(surface, backend=backend, cache=False)


def test_bad_arguments_and_files(tmp_path):
    with pytest.raises(MeshError, match="unknown tetrahedralization backend"):
        tetrahedralize("cube", backend="gmsh")
    with pytest.raises(MeshError, match=r"resolution must be in \(0, 1\]"):
        tetrahedralize("cube", resolution=0)
    with pytest.raises(MeshError, match="mesh file not found"):
        tetrahedralize(tmp_path / "missing.obj")
    corrupt = tmp_path / "corrupt.stl"
    corrupt.write_bytes(b"solid x\n facet normal 0 0 1\n garbage\n")
    with pytest.raises(MeshError, match="corrupt.stl"):
        tetrahedralize(corrupt)


def test_mesh_files_are_read(tmp_path):
    for ext in ("obj", "stl", "ply", "off"):
        path = tmp_path / f"box.{ext}"
        trimesh.creation.box(extents=(0.1, 0.2, 0.3)).export(path)
        mesh = tetrahedralize(path, resolution=0.2, cache=False)
        assert mesh.volume == pytest.approx(0.006)


def test_structured_box_and_checks():
    mesh = structured_box_tetmesh((2.0, 1.0, 0.5), (4, 2, 1))
    assert mesh.n_tets == 6 * 8
    assert mesh.volume == pytest.approx(1.0)
    flipped = TetMesh(mesh.vertices, mesh.tets[:, [1, 0, 2, 3]])
    with pytest.raises(MeshError, match="inverted or flat"):
        check_tetmesh(flipped)
    sliver = TetMesh(np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0.5, 0.5, 1e-7]]), np.array([[0, 1, 2, 3]]))
    with pytest.raises(MeshError, match="degenerate"):
        check_tetmesh(sliver)
    with pytest.raises(MeshError, match="differs from the enclosed surface volume"):
        check_tetmesh(mesh, expected_volume=1.1)


def test_nearly_coplanar_facets_keep_the_volume():
    """A revolved cone top (30 degrees over 40 sections) has facets tetgen would merge; the volume still matches."""
    import math

    profile = np.array([[0, 0], [1, 0], [1, 0.5], [0, 0.5 + math.tan(math.radians(30))]])
    surface = trimesh.creation.revolve(profile, sections=40)
    mesh = tetrahedralize(surface, resolution=0.1, cache=False)
    assert mesh.volume == pytest.approx(surface.volume, rel=1e-5)
