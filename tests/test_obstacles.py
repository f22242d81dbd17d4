"""Obstacles ([[domain.obstacles]]): solid bodies of boundary particles inside the domain.
Their lattice points against a brute-force construction, the fluid kept out of them,
gels resting on and sticking to them, still water around a submerged one, the errors."""

from pathlib import Path

import numpy as np
import pytest

from vesph.errors import SceneError
from vesph.initial import build_initial_state, estimate_counts, wall_layers
from vesph.scene import load_scene, scene_from_dict
from vesph.simulation import Simulation

SCENES = Path(__file__).resolve().parents[1] / "scenes"
BALL = {"type": "sphere", "center": [0.3, 0.3, 0.1], "radius": 0.15}


def scene(obstacles, shapes=None, dp=0.02, walls=None, **extra):
    data = {"simulation": {"dp": dp, "end_time": 1.0},
            "fluid": {"correction": 0.01, "shapes": shapes or [
                {"type": "box", "min": [0.15, 0.15, 0.35], "max": [0.45, 0.45, 0.5]}]},
            "domain": {"obstacles": obstacles, **({} if walls is None else {"walls": walls})}}
    for key, value in extra.items():
        table, name = key.split("__")
        data.setdefault(table, {})[name] = value
    return scene_from_dict(data)


def lattice_points(x, dp):
    """Integer lattice indices of positions (the domain starts at 0)."""
    return np.rint(x / dp - 0.5).astype(np.int64)


@pytest.mark.parametrize("h_factor", [1.5, 2.0])
def test_the_obstacle_points_against_brute_force(h_factor):
    """The boundary points of a sphere obstacle (cut by the floor) are exactly the lattice
    points inside it that lie within ceil(2h / dp) lattice steps (along each axis: the cube
    around them) of a domain point outside it (beyond the domain is no fluid); no fluid point
    is inside it."""
    dp = 0.02
    sc = scene([BALL], dp=dp, simulation__h_factor=h_factor)
    bare = build_initial_state(scene([], dp=dp, simulation__h_factor=h_factor))
    state = build_initial_state(sc)
    got = lattice_points(state.boundary_positions[bare.boundary_count:].astype(np.float64), dp)
    np.testing.assert_array_equal(state.boundary_positions[:bare.boundary_count],
                                  bare.boundary_positions)  # the walls as before, first
    layers = wall_layers(h_factor)
    n = 30  # 0.6 m / dp
    grid = np.stack(np.meshgrid(*[np.arange(-layers, n + layers)] * 3, indexing="ij"), -1)
    centre = (grid + 0.5) * dp - np.array(BALL["center"])
    in_domain = np.all((grid >= 0) & (grid < n), axis=-1)
    inside = (np.linalg.norm(centre, axis=-1) < BALL["radius"]) & in_domain
    solid = inside | ~in_domain
    deep = solid.copy()
    for di in range(-layers, layers + 1):  # (the rolls wrap within the padding: all solid)
        for dj in range(-layers, layers + 1):
            for dk in range(-layers, layers + 1):
                deep &= np.roll(solid, (di, dj, dk), axis=(0, 1, 2))
    expected = grid[inside & ~deep]
    assert len(got) == len(expected) > 500
    assert {tuple(p) for p in got} == {tuple(p) for p in expected}
    x = state.fluid_positions.astype(np.float64)
    assert np.all(np.linalg.norm(x - BALL["center"], axis=1) >= BALL["radius"])
    assert state.fluid_count == bare.fluid_count  # (the shape is above the ball)
    assert len(state.boundary_densities) == state.boundary_count


def test_fluid_is_not_placed_inside_an_obstacle():
    """A fluid box around a box obstacle keeps only the points outside it; shapes listed
    before or after the obstacles alike; a shape wholly inside one is refused."""
    obstacle = {"type": "box", "min": [0.2, 0.2, 0.0], "max": [0.4, 0.4, 0.2]}
    water = [{"type": "box", "min": [0.0, 0.0, 0.0], "max": [0.6, 0.6, 0.3]}]
    state = build_initial_state(scene([obstacle], water, dp=0.02))
    x = state.fluid_positions
    inside = np.all((x > [0.2, 0.2, 0.0]) & (x < [0.4, 0.4, 0.2]), axis=1)
    assert not inside.any()
    assert state.fluid_count == 30 * 30 * 15 - 10 * 10 * 10
    with pytest.raises(SceneError, match=r"fluid\.shapes\.0: the sphere adds no particles, it "
                                         r"lies inside the obstacles \(domain\.obstacles\)"):
        build_initial_state(scene([obstacle], [
            {"type": "sphere", "center": [0.3, 0.3, 0.1], "radius": 0.05}]))


def test_estimate_counts_with_obstacles():
    for obstacle in (BALL, {"type": "box", "min": [0.1, 0.1, 0.0], "max": [0.5, 0.5, 0.2]},
                     {"type": "tetrahedron", "vertices": [[0.1, 0.1, 0.0], [0.5, 0.1, 0.0],
                                                          [0.1, 0.5, 0.0], [0.2, 0.2, 0.3]]}):
        sc = scene([obstacle], dp=0.01)
        state = build_initial_state(sc)
        fluid, boundary = estimate_counts(sc)
        assert fluid == state.fluid_count
        assert boundary == pytest.approx(state.boundary_count, rel=0.15), obstacle["type"]


def test_a_gel_rests_on_a_sphere_obstacle():
    """A gel block dropped on a ball lands on it and stays on it: no particle gets inside,
    none falls through to the floor below the ball's top, and it comes to rest."""
    sim = Simulation(scene([BALL]), backend="cpu")
    sim.advance_to(0.5)
    x = sim.positions().astype(np.float64)
    r = np.linalg.norm(x - BALL["center"], axis=1)
    assert r.min() > BALL["radius"] + 0.25 * 0.02
    assert x[:, 2].min() > 0.15  # on the ball (its top: z = 0.25), not the floor
    assert np.abs(sim.velocities()).max() < 1.5
    assert sim.fluid_count == 1372


def test_a_stuck_gel_holds_on_to_an_obstacle():
    """With domain.stick, fluid landing on an obstacle connects to its particles (no walls
    in the scene: every boundary connection is to the obstacle)."""
    sc = scene([BALL], walls=[], domain__stick=True,
               simulation__gravity=[0.0, 0.0, -9.81])
    sim = Simulation(sc, backend="cpu")
    sim.advance_to(0.35)
    stats = sim.connection_stats()
    assert stats["boundary_connections"] > 0 and stats["stuck_particles"] > 0


def test_still_water_around_a_submerged_obstacle():
    """The still water column with a box obstacle on its floor, started hydrostatic (the
    obstacle's particles too, at their depth): it stays at rest."""
    base = load_scene(SCENES / "still_water.toml", overrides={"simulation.dp": 0.02})
    sc = base.with_overrides({"domain.obstacles": [
        {"type": "box", "min": [0.0, 0.0, 0.0], "max": [0.06, 0.1, 0.08]}]})
    state = build_initial_state(sc)
    bare = build_initial_state(base)
    obstacle_rho = state.boundary_densities[bare.boundary_count:]
    assert obstacle_rho.min() > sc.fluid.rho0  # under water: above rho0
    sim = Simulation(sc, backend="cpu")
    sim.advance_to(0.3)
    assert np.abs(sim.velocities()).max() < 0.01  # m/s (7e-4 measured; free fall: 2.9)


def test_a_wide_submerged_obstacle_starts_at_its_depth():
    """A block filling the still water's floor (no fluid beside its top at its height):
    its particles start at the hydrostatic density of their depth below the free surface,
    as the walls' do, and the water stays at rest on it."""
    base = load_scene(SCENES / "still_water.toml", overrides={"simulation.dp": 0.02})
    sc = base.with_overrides({"domain.obstacles": [
        {"type": "box", "min": [0.0, 0.0, 0.0], "max": [0.1, 0.1, 0.06]}]})
    state = build_initial_state(sc)
    n_walls = build_initial_state(base).boundary_count
    z = state.boundary_positions[n_walls:, 2].astype(np.float64)
    depth = 0.2 - z  # the free surface: the column's top, 0.2 m
    expected = state.rho0 * (1.0 + state.rho0 * 9.81 * depth / state.B) ** (1.0 / state.gamma)
    np.testing.assert_allclose(state.boundary_densities[n_walls:], expected, rtol=1e-6)
    sim = Simulation(sc, backend="cpu")
    sim.advance_to(0.3)
    assert np.abs(sim.velocities()).max() < 0.01  # m/s


def test_water_under_a_floating_obstacle_starts_at_its_depth():
    """A ball held in the middle of a water cube: the water under it and the ball's own
    particles start at the hydrostatic density of their depth below the free surface (the
    column of water goes on through the ball), not below the ball."""
    sc = scene([{"type": "sphere", "center": [0.2, 0.2, 0.2], "radius": 0.12}],
               [{"type": "box", "min": [0.0, 0.0, 0.0], "max": [0.4, 0.4, 0.4]}],
               fluid__hydrostatic_init=True, fluid__correction=0.0)
    state = build_initial_state(sc)

    def hydrostatic(z):
        return state.rho0 * (1.0 + state.rho0 * 9.81 * (0.4 - z) / state.B) ** (1 / state.gamma)

    x = state.fluid_positions.astype(np.float64)
    under = (np.hypot(x[:, 0] - 0.2, x[:, 1] - 0.2) < 0.05) & (x[:, 2] < 0.08)
    assert np.count_nonzero(under) > 10
    np.testing.assert_allclose(state.fluid_densities[under], hydrostatic(x[under, 2]),
                               rtol=1e-6)
    n_walls = build_initial_state(scene([], [{"type": "box", "min": [0, 0, 0],
                                              "max": [0.4, 0.4, 0.4]}])).boundary_count
    b = state.boundary_positions[n_walls:].astype(np.float64)
    np.testing.assert_allclose(state.boundary_densities[n_walls:], hydrostatic(b[:, 2]),
                               rtol=1e-6)


def test_a_cut_obstacle_keeps_no_shell_at_the_cut():
    """A dome: a ball centred on the floor, cut by the domain's face z = 0. No fluid is
    below the floor, so the cut face needs no shell: the obstacle's particles are those
    within the wall layers of the dome's surface only; and two obstacles far apart keep
    each its own shell."""
    dome = {"type": "sphere", "center": [0.3, 0.3, 0.0], "radius": 0.2}
    state = build_initial_state(scene([dome], dp=0.02))
    bare = build_initial_state(scene([], dp=0.02))
    b = state.boundary_positions[bare.boundary_count:].astype(np.float64)
    depth = dome["radius"] - np.linalg.norm(b - dome["center"], axis=1)
    layers = wall_layers(1.5)
    assert depth.min() >= 0 and depth.max() < layers * 0.02 * np.sqrt(3)
    far = [{"type": "sphere", "center": [0.1, 0.1, 0.1], "radius": 0.06},
           {"type": "sphere", "center": [0.5, 0.5, 0.5], "radius": 0.06}]
    both = build_initial_state(scene(far, [{"type": "box", "min": [0.25, 0.25, 0.25],
                                            "max": [0.35, 0.35, 0.35]}], dp=0.02))
    one = [build_initial_state(scene([o], [{"type": "box", "min": [0.25, 0.25, 0.25],
                                            "max": [0.35, 0.35, 0.35]}], dp=0.02))
           for o in far]
    n = bare.boundary_count
    assert both.boundary_count - n == sum(s.boundary_count - n for s in one)


def test_the_estimate_of_a_cut_obstacle():
    """A curved floor: a huge ball mostly below the domain. The memory check's estimate is
    the domain's part of it (it took the whole ball: 944M particles, refused)."""
    big = {"type": "sphere", "center": [0.3, 0.3, -50.0], "radius": 50.05}
    sc = scene([big], dp=0.01)
    state = build_initial_state(sc)
    assert estimate_counts(sc)[1] < 3 * state.boundary_count


def test_errors_name_the_obstacle(tmp_path):
    with pytest.raises(SceneError, match=r"domain\.obstacles\.0: the sphere holds no lattice "
                                         r"point inside the domain"):
        build_initial_state(scene([{"type": "sphere", "center": [2.0, 2.0, 2.0],
                                    "radius": 0.1}]))
    with pytest.raises(SceneError, match=r"domain\.obstacles\.0\.type: expected one of"):
        scene([{"type": "cone"}])
    with pytest.raises(SceneError, match=r"unknown key 'domain\.obstacles\.0\.velocity'"):
        scene([{**BALL, "velocity": [1.0, 0.0, 0.0]}])
    with pytest.raises(SceneError, match=r"no shape 1 in domain\.obstacles"):
        scene([BALL]).with_overrides({"domain.obstacles.1.radius": 0.1})
    moved = scene([BALL]).with_overrides({"domain.obstacles.0.radius": 0.1})
    assert moved.domain.obstacles[0].radius == 0.1


def test_a_mesh_obstacle_from_the_scene_folder(tmp_path):
    trimesh = pytest.importorskip("trimesh")
    (tmp_path / "m").mkdir()
    ramp = trimesh.creation.box(extents=(0.4, 0.4, 0.1))
    ramp.apply_transform(trimesh.transformations.rotation_matrix(0.3, [0, 1, 0]))
    ramp.apply_translation((0.3, 0.3, 0.15))
    ramp.export(tmp_path / "m" / "ramp.stl")
    (tmp_path / "s.toml").write_text(
        "[simulation]\ndp = 0.02\n[[fluid.shapes]]\ntype = \"sphere\"\n"
        "center = [0.3, 0.3, 0.45]\nradius = 0.1\n"
        "[[domain.obstacles]]\ntype = \"mesh\"\npath = \"m/ramp.stl\"\n")
    sc = load_scene(tmp_path / "s.toml")
    assert sc.domain.obstacles[0].path == str(tmp_path / "m" / "ramp.stl")
    state = build_initial_state(sc)
    bare = build_initial_state(sc.with_overrides({"domain.obstacles": []}))
    assert state.boundary_count - bare.boundary_count > 500
