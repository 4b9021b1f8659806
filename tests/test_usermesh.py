"""Users' meshes: formats, validation, repair, and use as shapes."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh

from synth.geometry import usermesh
from synth.geometry.attributes import ATTRIBUTE_NAMES
from synth.errors import MeshError
from synth.geometry.shapes import Shape, get_shape
from synth.geometry.tetmesh import tetrahedralize

BOX = trimesh.creation.box(extents=(1.0, 1.0, 0.8))


def _box_variant(kind: str) -> trimesh.Trimesh:
    """The 1 x 1 x 0.8 box with one defect."""
    v, f = np.asarray(BOX.vertices), np.asarray(BOX.faces)
    if kind == "open":  # one triangle missing
        return trimesh.Trimesh(v, f[1:], process=False)
    if kind == "inverted":
        return trimesh.Trimesh(v, f[:, ::-1], process=False)
    if kind == "winding":  # one face wound the wrong way
        g = f.copy()
        g[0] = g[0][::-1]
        return trimesh.Trimesh(v, g, process=False)
    if kind == "degenerate":
        return trimesh.Trimesh(v, np.vstack([f, [[0, 0, 1]]]), process=False)
    if kind == "duplicate":
        return trimesh.Trimesh(v, np.vstack([f, f[:1]]), process=False)
    if kind == "seams":  # every face with its own vertices, as in STL
        return trimesh.Trimesh(v[f].reshape(-1, 3), np.arange(3 * len(f)).reshape(-1, 3), process=False)
    if kind == "non_finite":
        w = v.copy()
        w[3] = np.nan
        return trimesh.Trimesh(w, f, process=False)
    if kind == "two_disjoint":
        return trimesh.util.concatenate([BOX, BOX.copy().apply_translation((3.0, 0.0, 0.0))])
    if kind == "two_overlapping":
        return trimesh.util.concatenate([BOX, BOX.copy().apply_translation((0.5, 0.2, 0.1))])
    raise ValueError(kind)


def _flat_sheet() -> trimesh.Trimesh:
    return trimesh.Trimesh([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], [[0, 1, 2], [0, 2, 3]], process=False)


@pytest.mark.parametrize(
    "kind, code",
    [
        ("open", "open_edges"),
        ("inverted", "inverted"),
        ("winding", "inconsistent_winding"),
        ("degenerate", "degenerate_faces"),
        ("duplicate", "duplicate_faces"),
        ("seams", "seams"),
        ("non_finite", "non_finite"),
        ("two_disjoint", "several_bodies"),
        ("two_overlapping", "several_bodies"),
    ],
)
def test_validation_names_each_problem(kind, code):
    report = usermesh.validate_mesh(_box_variant(kind))
    assert code in report.codes, report.describe()
    assert not report.ok
    assert code in report.describe()
    with pytest.raises(MeshError, match=code):
        report.raise_if_invalid()


def test_a_clean_mesh_has_no_problems():
    report = usermesh.validate_mesh(BOX)
    assert report.ok and report.codes == ()
    assert report.volume == pytest.approx(0.8)
    assert report.n_bodies == 1 and "valid solid" in report.describe()


def test_flat_and_empty_meshes():
    assert "zero_volume" in usermesh.validate_mesh(_flat_sheet()).codes
    assert usermesh.validate_mesh(trimesh.Trimesh()).codes == ("empty",)


@pytest.mark.parametrize(
    "kind, expected_log",
    [
        ("open", "filled 1 small hole"),
        ("inverted", "flipped"),
        ("winding", "re-wound"),
        ("degenerate", "removed 1 degenerate"),
        ("duplicate", "removed 1 degenerate or duplicate"),
        ("seams", "merged 28 seam vertices"),
        ("two_overlapping", "united 2 overlapping bodies into 1"),
    ],
)
def test_repairs(kind, expected_log):
    repaired, log = usermesh.repair_mesh(_box_variant(kind))
    assert any(expected_log in line for line in log), log
    assert usermesh.validate_mesh(repaired).ok
    assert repaired.is_volume
    expected = 1.32 if kind == "two_overlapping" else 0.8  # union: 0.8 + 0.8 - 0.5 * 0.8 * 0.7
    assert repaired.volume == pytest.approx(expected, rel=1e-6)


def test_meshes_that_cannot_be_solids_are_refused():
    with pytest.raises(MeshError, match="non_finite"):
        usermesh.repair_mesh(_box_variant("non_finite"))
    with pytest.raises(MeshError, match="zero_volume"):
        usermesh.repair_mesh(_flat_sheet())
    with pytest.raises(MeshError, match="2 separate bodies"):
        usermesh.repair_mesh(_box_variant("two_disjoint"))
    kept, log = usermesh.repair_mesh(_box_variant("two_disjoint"), keep_largest_body=True)
    assert kept.body_count == 1 and "kept the largest of 2 bodies" in log


def test_big_hole_needs_the_robust_path():
    cylinder = trimesh.creation.cylinder(radius=0.3, height=1.0, sections=32)
    top = cylinder.face_normals[:, 2] > 0.9
    open_cup = trimesh.Trimesh(cylinder.vertices, cylinder.faces[~top], process=False)
    with pytest.raises(MeshError, match="robust=True"):
        usermesh.repair_mesh(open_cup, robust=False)
    closed, log = usermesh.repair_mesh(open_cup)
    assert "pytetwild" in log[-1]
    assert closed.is_volume and closed.body_count == 1
    assert closed.volume == pytest.approx(cylinder.volume, rel=0.03)


@pytest.mark.parametrize("extension", ["obj", "stl", "ply", "off", "glb"])
def test_every_format_becomes_a_usable_shape(tmp_path, extension):
    mug = get_shape("mug_classic").scaled_mesh(size_m=0.2)
    path = tmp_path / f"mug.{extension}"
    mug.export(path)
    shape = usermesh.load_user_shape(path, size_m=0.2, materials=["ceramic"])
    assert isinstance(shape, Shape)
    assert shape.name == "mug" and shape.category == "user" and shape.source == str(path)
    assert shape.size_range_m == (0.2, 0.2) and shape.size_class == "small" and shape.default_size_m == 0.2
    assert shape.materials == ("ceramic",)
    mesh = shape.mesh
    assert mesh.is_volume and np.linalg.norm(mesh.extents) == pytest.approx(1.0)
    assert shape.attributes.has_hole  # the handle survives the round trip
    # usable wherever a library shape is: in metres, tetrahedralized
    tets = tetrahedralize(shape.scaled_mesh(), resolution=0.1)
    assert tets.bbox_diagonal == pytest.approx(0.2, rel=1e-6)


def test_user_shape_without_repair_is_refused_when_broken(tmp_path):
    path = tmp_path / "box.stl"  # STL stores every face's vertices: seams
    BOX.export(path)
    with pytest.raises(MeshError, match="seams"):
        usermesh.load_user_shape(path, size_m=0.3, repair=False)
    shape = usermesh.load_user_shape(path, size_m=0.3)
    assert shape.mesh.is_volume and shape.size_class == "small"
    assert shape.materials[0] == "ceramic"  # default: the Sound-20K materials


def test_read_errors(tmp_path):
    with pytest.raises(MeshError, match="not found"):
        usermesh.read_mesh(tmp_path / "missing.obj")
    bad = tmp_path / "mesh.xyz"
    bad.write_text("1 2 3\n")
    with pytest.raises(MeshError, match="unsupported mesh format '.xyz'"):
        usermesh.read_mesh(bad)
    garbage = tmp_path / "broken.ply"
    garbage.write_bytes(b"ply\nformat nonsense\n")
    with pytest.raises(MeshError):
        usermesh.read_mesh(garbage)
    with pytest.raises(Exception, match="size_m"):
        usermesh.load_user_shape(BOX, size_m=-1.0)


def test_cli_attributes_and_check(tmp_path, capsys):
    from experiments.cli import main

    path = tmp_path / "box.stl"
    BOX.export(path)
    assert main(["shapes", "attributes", str(path), "--json"]) == 0
    captured = capsys.readouterr()
    values = json.loads(captured.out)
    assert list(values) == list(ATTRIBUTE_NAMES)
    assert all(isinstance(v, bool) for v in values.values())
    assert values["has_planarity"] and values["cubic_aspect_ratio"] and not values["has_hole"]
    assert "merged" in captured.err  # the repair log goes to stderr, the JSON stays clean
    assert main(["shapes", "attributes", str(path), "--no-repair"]) == 2
    assert "seams" in capsys.readouterr().err
    assert main(["shapes", "check", str(path)]) == 1
    fixed = tmp_path / "fixed.ply"
    assert main(["shapes", "check", str(path), "--repair", "-o", str(fixed)]) == 0
    assert usermesh.validate_mesh(usermesh.read_mesh(fixed)).ok
    assert main(["shapes", "show", str(path), "--size-m", "0.5"]) == 0
    assert "medium" in capsys.readouterr().out
