"""Collision shapes: VHACD's pieces, their merging and vertex limit, convex scenery tiles."""

import dataclasses

import numpy as np
import pytest
import trimesh

from synth.physics import simulation as physics
from synth.physics.simulation import (
    BodySpec,
    build_framework,
    collision_parts,
    limit_hull_vertices,
    merge_convex_parts,
    simulate,
)


def _frame_mesh(outer=0.3, inner=0.16, thickness=0.2):
    """A square frame lying flat: a 0.16 m window through a 0.3 m block (VHACD takes 1-2 s on it;
    a thin plate takes a minute)."""
    plate = trimesh.creation.box(extents=(outer, outer, thickness))
    window = trimesh.creation.box(extents=(inner, inner, 2 * thickness))
    return plate.difference(window)


def test_vhacd_output_is_split_into_its_objects():
    text = "o a\nv 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 2 3\no b\nv 5 0 0\nv 6 0 0\nv 5 1 0\nv 5 0 1\nf 5 6 7\n"
    parts = physics._obj_objects(text)
    assert [len(p) for p in parts] == [4, 4]
    assert parts[1][:, 0].min() == 5


def test_a_frame_collides_as_pieces_and_a_ball_falls_through_its_window(tmp_path, monkeypatch):
    monkeypatch.setenv("AUDIBLE_SHAPES_CACHE", str(tmp_path))
    frame = _frame_mesh()
    parts, method = collision_parts(frame, method="vhacd", cache=False)
    assert method == "vhacd" and 2 <= len(parts) <= physics.MAX_CONVEX_PARTS
    # the frame hangs 0.5 m up as static scenery made of its pieces; a small ball above the window's centre
    # drops through it (with the frame's hull it would land on top)
    p = physics.import_pybullet()
    client = physics._empty_world(p)
    p.setGravity(0, 0, -9.81, physicsClientId=client)
    shape = physics._compound_shape(p, client, [part + (0, 0, 0.5) for part in parts])
    p.createMultiBody(0.0, shape, -1, [0, 0, 0], physicsClientId=client)
    ball = p.createMultiBody(0.1, p.createCollisionShape(p.GEOM_SPHERE, radius=0.03, physicsClientId=client), -1,
                             [0, 0, 0.8], physicsClientId=client)
    for _ in range(300):
        p.stepSimulation(physicsClientId=client)
    assert p.getBasePositionAndOrientation(ball, physicsClientId=client)[0][2] < 0.3


def test_merging_keeps_every_piece_inside_a_merged_hull():
    rng = np.random.default_rng(0)
    pieces = [rng.normal(size=(12, 3)) * 0.05 + (i % 4, i // 4, 0) for i in range(12)]
    merged = merge_convex_parts(pieces, max_parts=5)
    assert len(merged) == 5
    hulls = [trimesh.convex.convex_hull(m) for m in merged]
    for piece in pieces:  # every piece's points lie inside (or on) one merged hull
        assert any((hull.face_normals @ piece.T - np.sum(hull.face_normals * hull.triangles[:, 0], 1)[:, None]
                    <= 1e-9).all() for hull in hulls)
    # the cheapest merges join neighbours: no merged part spans more than one row of the 4 x 3 grid
    assert all(np.ptp(m[:, 1]) < 1.0 for m in merged)
    assert len(merge_convex_parts(pieces, max_parts=12)) == 12


def test_vertex_limit_keeps_a_sphere_round_and_is_deterministic():
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=1.0)
    limited = limit_hull_vertices(sphere.vertices, 64)
    assert len(limited) == 64
    np.testing.assert_array_equal(limited, limit_hull_vertices(sphere.vertices, 64))
    hull = trimesh.convex.convex_hull(limited)
    # the inscribed hull's faces stay close to the unit sphere: every face plane within 2 % of the diagonal
    plane_distance = np.sum(hull.face_normals * hull.triangles[:, 0], 1)
    assert (1.0 - plane_distance).max() < 0.02 * np.linalg.norm(sphere.extents)
    small = trimesh.creation.box(extents=(1, 2, 3)).vertices
    assert len(limit_hull_vertices(small, 64)) == 8


def test_frameworks_are_built_once_and_read_only():
    shell = build_framework("hemispherical_shell")
    assert build_framework("hemispherical_shell") is shell
    assert build_framework("ramp", angle_deg=25) is not build_framework("ramp", angle_deg=30)
    with pytest.raises(ValueError):
        shell.parts[1].vertices[0, 0] = 1.0


def test_shell_tiles_lie_in_the_shell_and_hold_a_ball_at_its_bottom():
    radius, thickness = 0.6, 0.03
    tiles = physics._bowl_tiles(radius, thickness, 24, 6)
    r = np.linalg.norm(np.concatenate(tiles), axis=1)
    assert r.min() >= radius - thickness - 1e-9 and r.max() <= radius + 1e-9
    assert np.concatenate(tiles)[:, 2].max() <= 1e-9  # the lower half only
    ball = trimesh.creation.icosphere(subdivisions=3, radius=0.05)
    spec = BodySpec("ball", (limit_hull_vertices(ball.vertices),), 0.5, (5e-4,) * 3, 0.5, 0.3, (0.3, 0.0, 0.6))
    sim = simulate(build_framework("hemispherical_shell"), [spec], duration_s=4.0)
    final = sim.positions_m[-1, 0]
    # rolled down to the bottom: centre one ball radius above the inner surface at z = thickness
    assert np.hypot(final[0], final[1]) < 0.1
    assert final[2] == pytest.approx(thickness + 0.05, abs=0.01)


@pytest.mark.parametrize("value", [7, -1, True, 12.0, None])
def test_hull_max_vertices_is_validated(value):
    from synth.errors import ConfigError
    from synth.physics.scenes import load_scene

    scene = load_scene("steel_ball_drop")
    with pytest.raises(ConfigError, match="hull_max_vertices"):
        dataclasses.replace(scene, hull_max_vertices=value)


def test_hull_max_vertices_reaches_the_collision_shapes(monkeypatch):
    from synth.dataset import clip as clip_module
    from synth.physics.scenes import load_scene

    seen = []
    original = clip_module.simulate

    def spy(framework, bodies, **kwargs):
        seen.append(max(len(part) for body in bodies for part in body.convex_parts))
        return original(framework, bodies, **kwargs)

    monkeypatch.setattr(clip_module, "simulate", spy)
    scene = dataclasses.replace(load_scene("steel_ball_drop"), duration_s=0.3)
    for value in (16, 0):
        clip_module.synthesize_clip(dataclasses.replace(scene, hull_max_vertices=value), seed=0)
    assert seen[0] == 16 and seen[1] > 64  # the ball's full hull has hundreds of vertices


def test_the_final_parts_are_stored_and_read_back_unchanged(tmp_path, monkeypatch):
    """A fresh process reads the merged, vertex-limited parts from the disk cache instead of merging again."""
    monkeypatch.setenv("AUDIBLE_SHAPES_CACHE", str(tmp_path))
    frame = _frame_mesh()
    monkeypatch.setattr(physics, "_COLLISION_MEMO", {})
    first, method = collision_parts(frame, method="vhacd", max_vertices=16)
    (entry,) = (tmp_path / "collision_parts").glob("*.npz")

    def no_merging(*args, **kwargs):
        raise AssertionError("merged again")

    monkeypatch.setattr(physics, "_COLLISION_MEMO", {})  # as a new process
    monkeypatch.setattr(physics, "merge_convex_parts", no_merging)
    again, method_again = collision_parts(frame, method="vhacd", max_vertices=16)
    assert method_again == method == "vhacd" and len(again) == len(first)
    assert all(np.array_equal(a, b) for a, b in zip(first, again))
    # another vertex limit is another entry; a damaged entry is computed again
    monkeypatch.undo()
    monkeypatch.setenv("AUDIBLE_SHAPES_CACHE", str(tmp_path))
    monkeypatch.setattr(physics, "_COLLISION_MEMO", {})
    collision_parts(frame, method="vhacd", max_vertices=32)
    assert len(list((tmp_path / "collision_parts").glob("*.npz"))) == 2
    entry.write_bytes(b"not a zip")
    monkeypatch.setattr(physics, "_COLLISION_MEMO", {})
    repaired, _ = collision_parts(frame, method="vhacd", max_vertices=16)
    assert all(np.array_equal(a, b) for a, b in zip(first, repaired))


def test_a_resting_body_sleeps_and_a_falling_one_wakes_it():
    """A box rests on the floor; a ball dropped on it later wakes it: the box moves again and the impacts are
    those of the simulation without sleeping."""
    from synth.physics.events import detect_impacts

    box = trimesh.creation.box(extents=(0.2, 0.2, 0.1)).vertices
    ball = limit_hull_vertices(trimesh.creation.icosphere(subdivisions=3, radius=0.05).vertices)
    resting = BodySpec("box", (np.asarray(box),), 1.0, (4e-3, 4e-3, 7e-3), 0.5, 0.3, (0.0, 0.0, 0.0501))
    # the ball starts 1.4 m up and hits the box's edge after about 0.5 s, once the box has slept
    falling = BodySpec("ball", (ball,), 0.5, (5e-4,) * 3, 0.5, 0.3, (0.08, 0.02, 1.45))
    ground = build_framework("flat_ground")
    runs = {flag: simulate(ground, [resting, falling], duration_s=2.0, sleep_resting=flag) for flag in (False, True)}
    slept = runs[True]
    hit_step = int(np.flatnonzero((slept.contacts.body_a == 0) & (slept.contacts.body_b == 1)
                                  | (slept.contacts.body_a == 1) & (slept.contacts.body_b == 0))[0])
    hit = int(slept.contacts.step[hit_step])
    assert hit * slept.time_step_s > physics.REST_HOLD_S + 0.05  # the box was asleep by then
    asleep = slept.positions_m[hit - 40: hit - 20, 0]  # frozen while it slept; awake, it creeps by 1e-11 m a step
    assert np.ptp(asleep, axis=0).max() == 0.0 and np.ptp(runs[False].positions_m[hit - 40: hit - 20, 0], axis=0).max() > 0
    before = slept.positions_m[hit - 1, 0]
    assert np.linalg.norm(slept.positions_m[-1, 0] - before) > 1e-3  # woken: the ball pushed it
    from synth.materials import get_material

    steel, wood = get_material("steel"), get_material("wood")
    impacts = {flag: [(e.body, e.other, e.time_s) for e in detect_impacts(
        run, masses_kg=[1.0, 0.5], sizes_m=[0.24, 0.1], materials=[wood, steel], static_material=wood)]
        for flag, run in runs.items()}
    assert impacts[True][:3] == impacts[False][:3] and len(impacts[True]) >= 2


def test_a_bodys_hulls_are_computed_once_per_shape_and_collide_as_at_every_size(tmp_path, monkeypatch):
    """hull_topology of the unscaled parts gives each size's hull vertices; where a scaled part's own hull is
    triangulated otherwise (coplanar faces), Bullet still builds the same body: the trajectories are equal
    bit for bit. And no per-size OBJ is left in the cache."""
    monkeypatch.setenv("AUDIBLE_SHAPES_CACHE", str(tmp_path))
    from scipy.spatial.transform import Rotation

    # a tilted slab and a post: parts with coplanar faces, whose triangulation qhull picks by rounding
    slab = np.asarray(trimesh.creation.box(extents=(0.2, 0.12, 0.04)).vertices)
    slab = slab @ Rotation.from_euler("xyz", [0.3, 0.2, 0.1]).as_matrix().T
    post = np.asarray(trimesh.creation.cylinder(radius=0.03, height=0.15, sections=12).vertices) + (0.1, 0.0, 0.05)
    parts = (slab, post)
    hulls = physics.hull_topologies(parts)
    assert len(list((tmp_path / "hulls").glob("*.npz"))) == 1
    monkeypatch.setattr(physics, "_HULL_MEMO", {})  # as a fresh process: read from the disk, not computed

    def no_hulls(part):
        raise AssertionError("computed again")

    with monkeypatch.context() as patched:
        patched.setattr(physics, "hull_topology", no_hulls)
        again = physics.hull_topologies(parts)
    assert all(np.array_equal(a, b) for hull, hull_again in zip(hulls, again) for a, b in zip(hull, hull_again))
    for part, (vertex_ids, triangles) in zip(parts, hulls):
        own = trimesh.convex.convex_hull(part)
        assert np.array_equal(part[vertex_ids], own.vertices) and np.array_equal(triangles, own.faces)
    retriangulated = None
    for size in np.linspace(0.3, 3.0, 28):
        scaled = tuple(part * size for part in parts)
        for part, (vertex_ids, triangles) in zip(scaled, hulls):
            own = trimesh.convex.convex_hull(part)
            assert np.array_equal(np.sort(part[vertex_ids], axis=0), np.sort(own.vertices, axis=0))
            if not np.array_equal(triangles, own.faces) and retriangulated is None:
                retriangulated = size, scaled
    assert retriangulated is not None, "no size retriangulates a part: the test checks nothing"
    size, scaled = retriangulated
    ground = build_framework("flat_ground")
    runs = []
    for body_hulls in (None, hulls):
        body = BodySpec("frame", scaled, 2.0 * size**3, (0.02 * size**5,) * 3, 0.5, 0.3, (0.0, 0.0, 0.4 * size),
                        (0.3, 0.1, 0.0, 0.95), (0.2, 0.0, 0.0), (1.0, 2.0, 0.5), convex_hulls=body_hulls)
        runs.append(simulate(ground, [body], duration_s=0.6))
    assert np.array_equal(runs[0].positions_m, runs[1].positions_m)
    assert np.array_equal(runs[0].contacts.impulse_ns, runs[1].contacts.impulse_ns) and len(runs[0].contacts) > 0
    cached = list((tmp_path / "collision").glob("*.obj"))
    assert len(cached) == 1  # the run without hulls cached its OBJ; the one with hulls left none
    with pytest.raises(physics.ConfigError, match="hulls"):
        body = BodySpec("frame", scaled, 1.0, (0.01,) * 3, 0.5, 0.3, (0, 0, 1.0), convex_hulls=hulls[:1])
        simulate(ground, [body], duration_s=0.01)
