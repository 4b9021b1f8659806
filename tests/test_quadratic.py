"""Quadratic (10-node) tets: quadrature, the curved mesh, element matrices, modes, surface look-ups, knobs."""

import dataclasses
import itertools
import json
import math
import warnings

import numpy as np
import pytest
import scipy.linalg
import trimesh

import synth.sound.modal as modal_module
from experiments.cli import main
from synth.errors import ConfigError
from synth.geometry.quadratic import (
    P2_EDGES,
    as_order,
    p2_shape_functions,
    p2_triangle_weights,
    quadratic_tetmesh,
    tet_quadrature,
)
from synth.geometry.tetmesh import tetrahedralize
from synth.materials import get_material
from synth.presets import SCENE_KNOBS, FidelityPreset, load_preset
from synth.sound.audio import modal_impulses, surface_point_weights, Impact
from synth.sound.modal import assemble_mass, assemble_stiffness, lame_parameters, modal_model, reference_modes

STEEL = get_material("steel")


@pytest.fixture(scope="module")
def box_mesh():
    mesh = tetrahedralize(trimesh.creation.box(extents=(1.0, 0.7, 0.45)), resolution=0.2, cache=False)
    return mesh


@pytest.fixture(scope="module")
def sphere_mesh():
    return tetrahedralize(trimesh.creation.icosphere(subdivisions=2, radius=0.1), resolution=0.15, cache=False)


@pytest.fixture(scope="module")
def tiny_sphere():
    """80 tets, 615 quadratic DOFs: small enough for dense solves."""
    return tetrahedralize(trimesh.creation.icosphere(subdivisions=1, radius=0.1), resolution=0.3, cache=False)


@pytest.mark.parametrize("degree", [2, 3, 5, 7])
def test_quadrature_is_exact_for_its_degree(degree):
    points, weights = tet_quadrature(degree)
    assert np.all(weights > 0) and weights.sum() == pytest.approx(1 / 6, rel=1e-14)
    for a, b, c in itertools.product(range(degree + 1), repeat=3):
        if a + b + c <= degree:
            exact = math.factorial(a) * math.factorial(b) * math.factorial(c) / math.factorial(a + b + c + 3)
            got = (points[:, 0] ** a * points[:, 1] ** b * points[:, 2] ** c) @ weights
            assert got == pytest.approx(exact, rel=1e-12), (a, b, c)


def test_shape_functions_are_a_partition_of_unity_and_nodal():
    corners = np.eye(4)[:, 1:]
    mids = (corners[P2_EDGES[:, 0]] + corners[P2_EDGES[:, 1]]) / 2
    values, grads = p2_shape_functions(np.concatenate([corners, mids]))
    np.testing.assert_allclose(values, np.eye(10), atol=1e-15)
    values, grads = p2_shape_functions(np.random.default_rng(0).dirichlet(np.ones(4), 7)[:, 1:])
    np.testing.assert_allclose(values.sum(axis=1), 1.0, rtol=1e-14)
    np.testing.assert_allclose(grads.sum(axis=1), 0.0, atol=1e-14)
    np.testing.assert_allclose(p2_triangle_weights(np.array([[0.2, 0.3, 0.5]])).sum(), 1.0, rtol=1e-14)


def test_mesh_keeps_the_corners_and_curves_only_smooth_boundaries(box_mesh, sphere_mesh):
    box = quadratic_tetmesh(box_mesh)
    assert box.n_corners == box_mesh.n_vertices and box.tets.shape == (box_mesh.n_tets, 10)
    np.testing.assert_array_equal(box.vertices[: box_mesh.n_vertices], box_mesh.vertices)
    np.testing.assert_array_equal(box.tets[:, :4], box_mesh.tets)
    np.testing.assert_array_equal(box.boundary_face_nodes[:, :3], box_mesh.boundary_faces)
    assert box.n_curved_nodes == 0  # flat faces and sharp edges stay straight
    mids = box.vertices[box.tets[:, 4:]]
    ends = box.vertices[box.tets[:, P2_EDGES]]
    np.testing.assert_allclose(mids, ends.mean(axis=2), atol=1e-15)
    assert box.volume == pytest.approx(box_mesh.volume, rel=1e-12)
    assert quadratic_tetmesh(box_mesh) is box  # kept in memory
    assert as_order(box_mesh, 2) is box and as_order(box, 1) is box_mesh and as_order(box_mesh, None) is box_mesh

    sphere = quadratic_tetmesh(sphere_mesh)
    straight = quadratic_tetmesh(sphere_mesh, curved=False)
    assert sphere.n_curved_nodes > 0 and sphere.content_hash != straight.content_hash
    surface = np.unique(sphere.boundary_face_nodes[:, 3:])
    r_curved = np.linalg.norm(sphere.vertices[surface], axis=1)
    r_straight = np.linalg.norm(straight.vertices[surface], axis=1)
    assert np.max(np.abs(r_curved - 0.1)) < 0.1 * np.max(np.abs(r_straight - 0.1))
    exact = 4 / 3 * math.pi * 0.1**3
    assert abs(sphere.volume / exact - 1) < 0.1 * abs(straight.volume / exact - 1)
    with pytest.raises(ConfigError, match="tet order must be 1 or 2"):
        as_order(box_mesh, 3)


@pytest.mark.parametrize("curved", [False, True])
def test_rigid_motions_patch_test_and_total_mass(sphere_mesh, curved):
    mesh = quadratic_tetmesh(sphere_mesh, curved=curved)
    v, t = mesh.vertices, mesh.tets
    E, nu, rho, eps = 7e10, 0.33, 2700.0, 1e-4
    k = assemble_stiffness(v, t, youngs_modulus_pa=E, poisson_ratio=nu)
    m = assemble_mass(v, t, density_kg_m3=rho)
    assert k.shape == (3 * len(v), 3 * len(v))
    assert abs(k - k.T).max() < 1e-12 * abs(k).max() and abs(m - m.T).max() < 1e-12 * abs(m).max()
    for motion in (np.tile([1.0, 0.0, 0.0], len(v)), np.cross([0.3, -0.2, 1.0], v).ravel()):
        assert np.abs(k @ motion).max() < 1e-9 * abs(k).max()
    translation = np.tile([0.0, 1.0, 0.0], len(v))
    assert translation @ (m @ translation) == pytest.approx(rho * mesh.volume, rel=1e-12)
    # patch test: a uniform strain is reproduced exactly (no force on interior nodes, exact energy)
    lam, mu = lame_parameters(E, nu)
    u = np.zeros_like(v)
    u[:, 0] = eps * v[:, 0]
    u[:, 2] = -0.5 * eps * v[:, 1]
    force = (k @ u.ravel()).reshape(-1, 3)
    interior = np.setdiff1d(np.arange(len(v)), np.unique(mesh.boundary_face_nodes))
    assert len(interior) and np.abs(force[interior]).max() < 1e-10 * np.abs(force).max()
    strain = np.zeros((3, 3))
    strain[0, 0] = eps
    strain[1, 2] = strain[2, 1] = -0.25 * eps
    density = 0.5 * (lam * np.trace(strain) ** 2) + mu * np.sum(strain * strain)
    assert 0.5 * u.ravel() @ (k @ u.ravel()) == pytest.approx(density * mesh.volume, rel=1e-10)


def test_dense_solve_has_six_rigid_modes_and_modes_are_mass_orthonormal(tiny_sphere):
    mesh = quadratic_tetmesh(tiny_sphere)
    assert mesh.n_curved_nodes > 0
    k = assemble_stiffness(mesh.vertices, mesh.tets, youngs_modulus_pa=1.0, poisson_ratio=0.3)
    m = assemble_mass(mesh.vertices, mesh.tets, density_kg_m3=1.0)
    values = scipy.linalg.eigh(k.toarray(), m.toarray(), eigvals_only=True, subset_by_index=[0, 7])
    assert np.all(np.abs(values[:6]) < 1e-9 * values[6])
    model = modal_model(tiny_sphere, STEEL, size_m=0.3, mode_budget=30, cache=False, order=2)
    assert model.tet_order == 2 and model.rigid_modes_dropped == 6 and model.tets.shape[1] == 10
    assert model.mode_shapes.shape[0] == 3 * mesh.n_vertices
    mass = assemble_mass(model.vertices, model.tets, density_kg_m3=STEEL.density_kg_m3)
    gram = model.mode_shapes.T @ (mass @ model.mode_shapes)
    np.testing.assert_allclose(gram, np.eye(model.n_modes), atol=1e-8, rtol=0)


def test_rescaling_is_exact_and_cache_keys_differ_by_order(sphere_mesh, tiny_sphere, tmp_path):
    first, _ = reference_modes(sphere_mesh, poisson_ratio=0.3, max_modes=12, cache_dir=tmp_path, order=2)
    linear, _ = reference_modes(sphere_mesh, poisson_ratio=0.3, max_modes=12, cache_dir=tmp_path, order=1)
    assert len(list((tmp_path / "modal").glob("*.npz"))) == 2
    assert first.mode_shapes.shape[0] == 3 * quadratic_tetmesh(sphere_mesh).n_vertices
    assert linear.mode_shapes.shape[0] == 3 * sphere_mesh.n_vertices
    modal_module._MEMORY.clear()
    again, _ = reference_modes(sphere_mesh, poisson_ratio=0.3, max_modes=12, cache_dir=tmp_path, order=2)
    np.testing.assert_array_equal(again.eigenvalues, first.eigenvalues)
    # the same object in SI units: fresh solve against the rescaled reference
    size = 0.37
    model = modal_model(tiny_sphere, STEEL, size_m=size, mode_budget=8, min_freq_hz=0.0, cache=False, order=2)
    mesh = quadratic_tetmesh(tiny_sphere)
    k = assemble_stiffness(model.vertices, model.tets, youngs_modulus_pa=STEEL.youngs_modulus_pa,
                           poisson_ratio=STEEL.poisson_ratio)
    m = assemble_mass(model.vertices, model.tets, density_kg_m3=STEEL.density_kg_m3)
    values = scipy.linalg.eigh(k.toarray(), m.toarray(), eigvals_only=True, subset_by_index=[6, 6 + model.n_modes - 1])
    assert model.n_modes >= 4
    np.testing.assert_allclose(model.frequencies_hz, np.sqrt(values) / (2 * np.pi), rtol=1e-6)
    corners = model.vertices[: mesh.n_corners]
    assert np.linalg.norm(corners.max(axis=0) - corners.min(axis=0)) == pytest.approx(size, rel=1e-12)


def test_quadratic_tets_beat_linear_ones_on_the_bar_and_the_sphere():
    """Same tetgen meshes: the bar at the default resolution (one tet across its 20 mm) and a coarse sphere."""
    import experiments.validation as validation

    quiet = lambda message: None  # noqa: E731
    errors = {}
    for order in (1, 2):
        bar = validation._bar_case(validation.BarCase(resolutions=(0.06, 0.035)), STEEL, "tetgen", quiet, order)
        sphere = validation._sphere_case(validation.SphereCase(resolutions=(0.14,), n_multiplets=3), STEEL, "tetgen",
                                         quiet, order)
        errors[order] = {"bar": [[abs(m["error_pct"]) for m in run["modes"]] for run in bar["runs"]],
                         "sphere": [abs(m["error_pct"]) for m in sphere["runs"][0]["modes"]]}
    # Timoshenko: order 2 within 1 % at the default resolution and converging; order 1 is far off
    assert max(errors[2]["bar"][0]) < 1.0 and max(errors[2]["bar"][1]) < max(errors[2]["bar"][0])
    assert min(errors[1]["bar"][1]) > 10 * max(errors[2]["bar"][1])
    # Lamb's T2, S2, S1 within 1 % at 682 tets (order 1: 7-10 %)
    assert max(errors[2]["sphere"]) < 1.0 and min(errors[1]["sphere"]) > 5 * max(errors[2]["sphere"])


def test_surface_look_ups_interpolate_quadratically(box_mesh):
    model = modal_model(box_mesh, STEEL, size_m=1.0, mode_budget=6, cache=False, order=2)
    faces6 = model.boundary_face_nodes
    assert faces6.shape == (len(model.boundary_faces), 6)
    rng = np.random.default_rng(1)
    which = rng.integers(0, len(faces6), 25)
    bary = rng.dirichlet(np.ones(3), 25)
    corners = model.vertices[model.boundary_faces[which]]
    points = np.einsum("kc,kcd->kd", bary, corners)
    nodes, weights, normals = surface_point_weights(model, points)
    assert nodes.shape == weights.shape == (25, 6)
    np.testing.assert_allclose(weights.sum(axis=1), 1.0, rtol=1e-12)
    np.testing.assert_allclose(np.einsum("kc,kcd->kd", weights, model.vertices[nodes]), points, atol=1e-9)
    # a quadratic field sampled at the nodes is reproduced exactly on the (straight) faces
    def field(x):
        return np.stack([x[:, 0] * x[:, 1], x[:, 2] ** 2 - x[:, 0], 3 * x[:, 1] * x[:, 2] + 1.0], axis=1)

    fake = dataclasses.replace(model, mode_shapes=field(model.vertices).reshape(-1, 1),
                               frequencies_hz=model.frequencies_hz[:1], damping_ratios=model.damping_ratios[:1])
    for axis in range(3):
        direction = np.eye(3)[axis]
        impacts = [Impact(time_s=0.0, impulse_ns=1.0, point=tuple(p), direction=tuple(direction)) for p in points]
        np.testing.assert_allclose(modal_impulses(fake, impacts)[:, 0], field(points)[:, axis], atol=1e-9)
    # a point at a boundary node (corner or mid-edge) takes that node's shape; mid-nodes have normals
    face = faces6[which[0]]
    mid = (model.vertices[face[0]] + model.vertices[face[1]]) / 2
    at_mid = modal_impulses(model, [Impact(time_s=0.0, impulse_ns=1.0, point=tuple(mid), direction=(0, 0, 1))])
    at_node = modal_impulses(model, [Impact(time_s=0.0, impulse_ns=1.0, vertex=int(face[3]), direction=(0, 0, 1))])
    np.testing.assert_allclose(at_mid, at_node, atol=1e-12 * np.abs(at_node).max())
    assert np.linalg.norm(model.vertex_normals[face[3]]) == pytest.approx(1.0)
    modal_impulses(model, [Impact(time_s=0.0, impulse_ns=1.0, vertex=int(face[3]))])  # into the surface


def test_cli_modes_and_strike_take_the_order(capsys, tmp_path):
    args = ["modes", "cube", "--material", "aluminum", "--size", "0.3", "--resolution", "0.2", "--json"]
    assert main(args + ["--order", "2"]) == 0
    quadratic = json.loads(capsys.readouterr().out)
    assert main(args + ["--order", "1"]) == 0
    linear = json.loads(capsys.readouterr().out)
    assert quadratic["tet_order"] == 2 and linear["tet_order"] == 1
    assert quadratic["rigid_modes_dropped"] == linear["rigid_modes_dropped"] == 6
    assert quadratic["n_tets"] == linear["n_tets"] and quadratic["n_nodes"] > linear["n_nodes"] == linear["n_vertices"]
    # linear tets are stiffer: the quadratic first mode is lower
    assert quadratic["frequencies_hz"][0] < linear["frequencies_hz"][0]
    out = tmp_path / "q.wav"
    assert main(["strike", "cube", "--material", "glass", "--size", "1.0", "--resolution", "0.2", "--order", "2",
                 "--duration", "0.2", "--sample-rate", "22050", "-o", str(out)]) == 0
    assert out.stat().st_size > 0
    with pytest.raises(SystemExit):
        main(["modes", "cube", "--material", "steel", "--order", "3"])


def test_tet_order_knob_round_trips_through_presets_scenes_and_datasets(tmp_path):
    from synth.dataset.generate import DatasetConfig, load_dataset_config
    from synth.physics.scenes import load_scene

    # fast keeps linear tets; default and accurate solve quadratic ones (docs/modal.md#quadratic-tets)
    assert [load_preset(name).tet_order for name in ("fast", "default", "accurate")] == [1, 2, 2]
    assert "tet_order" in SCENE_KNOBS
    quadratic = load_preset("fast").replace(tet_order=2)
    assert quadratic.knobs()["tet_order"] == 2 and load_preset("default").replace(tet_order=1).tet_order == 1
    path = tmp_path / "quadratic.yaml"
    path.write_text("name: quadratic\ntet_order: 2\n")
    assert load_preset(path).tet_order == 2
    for bad in (3, 0, True, 2.0, "2"):
        with pytest.raises(ConfigError, match="tet_order"):
            FidelityPreset("x", tet_order=bad)
    scene = quadratic.apply(load_scene("steel_ball_drop"))
    assert scene.tet_order == 2 and scene.fidelity()["tet_order"] == 2
    dataset = DatasetConfig(name="d", tet_order=2)
    assert dataset.fidelity().tet_order == 2 and DatasetConfig(name="d").tet_order == 2  # the default preset's
    assert DatasetConfig(name="d", tet_order=1).fidelity().tet_order == 1
    assert load_dataset_config("tiny").tet_order == 1 and load_dataset_config("tiny", tet_order=2).tet_order == 2


def test_clip_labels_record_the_tet_order(monkeypatch, tiny_sphere):
    """A clip of order 2 end to end; the object's tet mesh is swapped for a coarse sphere (the tiny dataset's first
    clip is a ball whose fine surface gives 10k tets, 56k quadratic DOFs: minutes)."""
    import synth.dataset.clip as clip_module
    from synth.dataset.generate import generate_clip, load_dataset_config

    orders = []
    real_modal_model = clip_module.modal_model

    def recording_modal_model(*args, **kwargs):
        model = real_modal_model(*args, **kwargs)
        orders.append(model.tet_order)
        return model

    monkeypatch.setattr(clip_module, "tetrahedralize", lambda *args, **kwargs: tiny_sphere)
    monkeypatch.setattr(clip_module, "modal_model", recording_modal_model)
    config = load_dataset_config("tiny", preset="fast", tet_order=2)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        clip = generate_clip(config, 0, 0, video=False)
    fidelity = clip.labels()["fidelity"]
    assert fidelity["tet_order"] == 2 and fidelity["differs_from_preset"] == ["tet_order"]
    assert orders and set(orders) == {2}
    assert np.all(np.isfinite(clip.audio)) and np.abs(clip.audio).max() > 0
    default = load_dataset_config("tiny", preset="fast")
    assert default.tet_order == 1
