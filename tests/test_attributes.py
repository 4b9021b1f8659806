"""3D shape attributes on shapes with known answers."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from manifold3d import Manifold, OpType

from synth.geometry import attributes as attr
from synth.geometry.attributes import ATTRIBUTE_NAMES, compute_attributes
from synth.errors import MeshError
from synth.geometry.shapes import get_shape, make_shape


def _from_manifold(solid: Manifold) -> trimesh.Trimesh:
    mesh = solid.to_mesh()
    return trimesh.Trimesh(np.asarray(mesh.vert_properties)[:, :3], np.asarray(mesh.tri_verts))


def _rough_sphere(amplitude: float = 0.04, seed: int = 0) -> trimesh.Trimesh:
    """An icosphere whose vertices are displaced radially by Gaussian noise (relative std ``amplitude``)."""
    sphere = trimesh.creation.icosphere(subdivisions=4)
    rng = np.random.default_rng(seed)
    return trimesh.Trimesh(sphere.vertices * (1.0 + amplitude * rng.standard_normal((len(sphere.vertices), 1))),
                           sphere.faces)


def _asymmetric_blob(seed: int = 3) -> trimesh.Trimesh:
    """Five spheres of random radii at random places, united: no plane of symmetry."""
    rng = np.random.default_rng(seed)
    centres, radii = rng.uniform(-0.5, 0.5, (5, 3)), rng.uniform(0.25, 0.45, 5)
    parts = [Manifold.sphere(float(r), 32).translate(tuple(c)) for c, r in zip(centres, radii)]
    return _from_manifold(Manifold.batch_boolean(parts, OpType.Add))


@pytest.fixture(scope="module")
def known():
    meshes = {
        "sphere": trimesh.creation.icosphere(subdivisions=3),
        "box": trimesh.creation.box(extents=(1.0, 1.0, 0.8)),
        "torus": trimesh.creation.torus(major_radius=1.0, minor_radius=0.3),
        "cup": get_shape("cup_paper").mesh,
        "mug": get_shape("mug_classic").mesh,
        "chair": get_shape("chair_slatted").mesh,
        "blob": _asymmetric_blob(),
        "rough_sphere": _rough_sphere(),
    }
    return {name: compute_attributes(mesh) for name, mesh in meshes.items()}


def test_sphere(known):
    a = known["sphere"]
    assert a.no_planarity and not a.has_planarity
    assert not a.has_hole and a.measurements["genus"] == 0
    assert a.mirror_symmetry and a.cubic_aspect_ratio
    assert not a.mainly_empty and not a.has_roughness and not a.has_cylindrical and not a.thin_structures


def test_box(known):
    a = known["box"]
    assert a.has_planarity and not a.no_planarity and a.measurements["planar_fraction"] > 0.9
    assert a.cubic_aspect_ratio and a.measurements["aspect_ratio"] == pytest.approx(0.8, abs=1e-6)
    assert not a.has_cylindrical  # its edges have one direction of no normal change but are no circle
    assert not a.has_hole and not a.mainly_empty and a.mirror_symmetry


def test_torus(known):
    a = known["torus"]
    assert a.has_hole and a.measurements["genus"] == 1
    assert a.has_cylindrical  # locally a bent tube
    assert a.no_planarity and not a.cubic_aspect_ratio


def test_cup(known):
    a = known["cup"]
    assert a.mainly_empty and a.measurements["solidity"] < 0.3
    assert a.has_cylindrical and a.measurements["cylindrical_fraction"] > 0.5
    assert not a.has_hole  # a cup's opening is no through-hole


def test_mug_handle_is_a_hole(known):
    a = known["mug"]
    assert a.has_hole and a.measurements["genus"] == 1
    assert a.mainly_empty and a.has_cylindrical


def test_chair(known):
    a = known["chair"]
    assert a.thin_structures and a.measurements["thin_rod_fraction"] > 0.1
    assert a.has_planarity and a.mainly_empty and a.mirror_symmetry and not a.cubic_aspect_ratio


def test_asymmetric_blob(known):
    a = known["blob"]
    assert not a.mirror_symmetry
    assert a.measurements["symmetry_distance"] > 3 * attr.MIRROR_SYMMETRY_MAX_DISTANCE
    assert a.no_planarity and not a.has_roughness


def test_rough_sphere(known):
    rough, smooth = known["rough_sphere"], known["sphere"]
    assert rough.has_roughness and rough.measurements["rough_fraction"] > 0.6
    assert not smooth.has_roughness and smooth.measurements["rough_fraction"] < 0.05
    assert rough.no_planarity and not rough.has_hole


def test_genus_counts_handles():
    double = _from_manifold(
        Manifold.revolve(__import__("manifold3d").CrossSection.circle(0.2, 16).translate((1.0, 0.0)), 32)
        + Manifold.revolve(__import__("manifold3d").CrossSection.circle(0.2, 16).translate((1.0, 0.0)), 32)
        .translate((1.7, 0.0, 0.0))
    )
    assert attr.genus(double) == 2
    # an open tube (no caps): chi = 0 with two boundary loops -> genus 0
    tube = trimesh.creation.cylinder(radius=0.3, height=1.0, sections=24)
    sides = np.abs(tube.face_normals[:, 2]) < 0.5
    assert attr.genus(trimesh.Trimesh(tube.vertices, tube.faces[sides])) == 0
    assert attr.genus(trimesh.creation.box()) == 0


def test_faceted_cylinder_sides_are_not_planar():
    # a 40-gon prism of radius 0.33 diag: its strips are narrower than twice the neighbourhood
    cylinder = trimesh.creation.cylinder(radius=1.0, height=2.0, sections=40)
    classes = attr.surface_classes(cylinder)
    caps = 2 * np.pi / (2 * np.pi + 2 * np.pi * 2.0)  # cap area / total area = 1/3
    assert classes["planar_fraction"] <= caps + 0.02
    assert classes["cylindrical_fraction"] >= 0.5


def test_attributes_do_not_depend_on_pose_or_units():
    mug = get_shape("mug_tall").mesh
    moved = mug.copy()
    rotation = trimesh.transformations.rotation_matrix(0.7, [0.3, 1.0, 0.2])
    moved.apply_transform(rotation)
    moved.apply_scale(0.23)
    moved.apply_translation([5.0, -2.0, 1.0])
    assert compute_attributes(moved).as_dict() == compute_attributes(mug).as_dict()


def test_hammer_handle_is_not_thin_by_definition():
    # The hammer category once declared thin_structures; the geometry said otherwise, and it is
    # right: a cut through the handle, measured independently of the attribute code, is wider
    # than THIN_THICKNESS (5 % of the diagonal) in both directions.
    hammer = make_shape("hammer", seed=0)
    mesh = hammer.mesh
    low, high = mesh.bounds
    section = mesh.section(plane_origin=[0.0, 0.0, low[2] + 0.3 * (high[2] - low[2])], plane_normal=[0, 0, 1])
    planar, _ = section.to_2D()
    assert min(planar.extents) > attr.THIN_THICKNESS
    assert not hammer.attributes.thin_structures


def test_result_api(known):
    a = known["mug"]
    assert list(a.as_dict()) == list(ATTRIBUTE_NAMES)
    vector = a.as_vector()
    assert vector.shape == (9,) and set(np.unique(vector)) <= {0.0, 1.0}
    assert vector[ATTRIBUTE_NAMES.index("has_hole")] == 1.0
    assert "genus 1" in a.explain("has_hole")
    with pytest.raises(KeyError, match="unknown attribute"):
        a.explain("is_red")


def test_open_or_empty_meshes_are_refused():
    box = trimesh.creation.box()
    with pytest.raises(MeshError, match="watertight"):
        compute_attributes(trimesh.Trimesh(box.vertices, box.faces[1:]))
    with pytest.raises(MeshError, match="at least one face"):
        compute_attributes(trimesh.Trimesh())


def test_reproducible():
    mesh = get_shape("bell_loop").mesh
    assert compute_attributes(mesh).measurements == compute_attributes(mesh).measurements


def test_measurements_are_cached_on_disk(tmp_path, monkeypatch):
    """A later process reads the measurements back (the thresholds are applied afresh); a damaged entry is
    measured again; cache=False writes nothing."""
    mesh = get_shape("mug_classic").mesh
    fresh = compute_attributes(mesh, cache=False)
    assert not (tmp_path / "attributes").exists()
    first = compute_attributes(mesh, cache_dir=tmp_path)
    # one entry keyed by the unit surface, and its alias keyed by the mesh as given
    (alias,) = (tmp_path / "attributes").glob("given-*.json")
    (entry,) = set((tmp_path / "attributes").iterdir()) - {alias}
    assert first == fresh and dict(first.measurements) == dict(fresh.measurements)

    def refuse(*args, **kwargs):
        raise AssertionError("measured again although the measurements are cached")

    with monkeypatch.context() as patch:
        patch.setattr(attr, "_surface_classes", refuse)
        patch.setattr(attr, "_unit", refuse)  # the alias is read before the surface is even normalized
        again = compute_attributes(mesh, cache_dir=tmp_path)
        assert again == first and dict(again.measurements) == dict(first.measurements)
        patch.setattr(attr, "HAS_PLANARITY_MIN_FRACTION", 2.0)  # a threshold change needs no new measurement
        assert compute_attributes(mesh, cache_dir=tmp_path).has_planarity is False
    with monkeypatch.context() as patch:  # without the alias, the unit surface's entry serves
        alias.unlink()
        patch.setattr(attr, "_surface_classes", refuse)
        assert compute_attributes(mesh, cache_dir=tmp_path) == first and alias.is_file()
    entry.write_text("{not json")
    alias.write_text("{not json")
    assert compute_attributes(mesh, cache_dir=tmp_path) == first
    assert compute_attributes(mesh, cache_dir=tmp_path, seed=1) is not None
    assert len(list((tmp_path / "attributes").iterdir())) == 4  # another seed is another entry (and alias)
