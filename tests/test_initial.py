"""Initial particles: lattice fill of shapes, wall layers, densities, c0 and the material table."""

import math
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from vesph.errors import SceneError
from vesph.initial import InitialState, Material, build_initial_state, estimate_counts
from vesph.scene import load_scene, scene_from_dict

SCENES = Path(__file__).resolve().parents[1] / "scenes"
G = 9.81


def make(shapes, dp=0.01, lo=(0, 0, 0), hi=(0.6, 0.6, 0.6), walls=None, h_factor=1.5, **fluid):
    domain = {"min": list(lo), "max": list(hi)}
    if walls is not None:
        domain["walls"] = walls
    data = {
        "simulation": {"dp": dp, "h_factor": h_factor},
        "fluid": {"shapes": shapes, **fluid},
        "domain": domain,
    }
    return scene_from_dict(data, source="t.toml")


def box(lo, hi, **extra):
    return {"type": "box", "min": list(lo), "max": list(hi), **extra}


def sphere(center, radius, **extra):
    return {"type": "sphere", "center": list(center), "radius": radius, **extra}


def lattice_index(state: InitialState, x: np.ndarray) -> np.ndarray:
    """Integer lattice indices of positions, checking they sit on the lattice."""
    f = (x.astype(np.float64) - state.domain_min) / state.dp - 0.5
    idx = np.rint(f).astype(np.int64)
    assert np.abs(f - idx).max() < 1e-3
    return idx


def test_box_fill_exact_lattice():
    n, dp = 7, 0.01
    state = build_initial_state(make([box((0.1, 0.2, 0.3), (0.1 + n * dp, 0.2 + n * dp, 0.37))]))
    assert state.fluid_count == n**3
    z, y, x = np.meshgrid(*[np.arange(n)] * 3, indexing="ij")  # x fastest, then y, then z
    expected = np.stack([0.105 + x.ravel() * dp, 0.205 + y.ravel() * dp, 0.305 + z.ravel() * dp], 1)
    np.testing.assert_allclose(state.fluid_positions, expected, atol=1e-6)
    assert state.fluid_positions.dtype == np.float32 and state.fluid_positions.shape == (n**3, 3)
    assert state.fluid_velocities.dtype == np.float32 and state.fluid_densities.dtype == np.float32
    assert state.fluid_material.dtype == np.int32
    assert estimate_counts(make([box((0.1, 0.2, 0.3), (0.17, 0.27, 0.37))]))[0] == n**3


@settings(max_examples=40, deadline=None)
@given(
    st.lists(st.floats(0.0, 0.3), min_size=3, max_size=3),
    st.lists(st.floats(0.015, 0.3), min_size=3, max_size=3),
)
def test_box_fill_matches_brute_force(lo, size):
    dp = 0.02
    hi = [a + b for a, b in zip(lo, size)]
    scene = make([box(lo, hi)], dp=dp)
    grid = (np.arange(30) + 0.5) * dp  # the 0.6 m domain lattice
    tol = 1e-7 * dp  # points this close to a face count as on it, hence outside
    per_axis = [np.count_nonzero((grid > a + tol) & (grid < b - tol)) for a, b in zip(lo, hi)]
    if 0 in per_axis:
        with pytest.raises(SceneError, match="holds no lattice point"):
            build_initial_state(scene)
        return
    state = build_initial_state(scene)
    assert state.fluid_count == np.prod(per_axis) == estimate_counts(scene)[0]
    x = (lattice_index(state, state.fluid_positions) + 0.5) * dp  # float64 coordinates
    assert np.all(x > np.array(lo)) and np.all(x < np.array(hi))


def test_points_on_a_box_face_are_outside():
    # Faces on lattice planes (0.105 and 0.155): the points on them are not inside.
    state = build_initial_state(make([box((0.105, 0.105, 0.105), (0.155, 0.155, 0.155))]))
    assert state.fluid_count == 4**3


@pytest.mark.parametrize("radius, dp", [(0.2, 0.01), (0.2, 0.02), (0.15, 0.007)])
def test_sphere_count_and_inside(radius, dp):
    center = (0.3, 0.3, 0.3)
    scene = make([sphere(center, radius)], dp=dp)
    state = build_initial_state(scene)
    nominal = 4 / 3 * math.pi * radius**3 / dp**3
    assert abs(state.fluid_count / nominal - 1) < 0.02
    assert abs(estimate_counts(scene)[0] - nominal) <= 1
    r = np.linalg.norm(state.fluid_positions - np.array(center, np.float32), axis=1)
    assert r.max() < radius
    # Every lattice point strictly inside is there (brute force over the domain).
    grid = (np.arange(round(0.6 / dp)) + 0.5) * dp
    p = np.stack(np.meshgrid(grid, grid, grid, indexing="ij"), -1).reshape(-1, 3)
    assert state.fluid_count == np.count_nonzero(np.linalg.norm(p - center, axis=1) < radius)


def test_tetrahedron_fill():
    scene = load_scene(SCENES / "pyramid.toml")
    state = build_initial_state(scene)
    v = np.array(scene.fluid.shapes[0].vertices)
    lam = np.linalg.solve((v[1:] - v[0]).T, (state.fluid_positions - v[0]).T).T
    bary = np.column_stack([1 - lam.sum(1), lam])
    assert bary.min() > 0
    assert abs(state.fluid_count / (4.0 / 0.05**3) - 1) < 0.02
    np.testing.assert_array_equal(
        state.fluid_velocities, np.tile([10, 0, 0], (state.fluid_count, 1))
    )


def test_tetrahedron_exact_count_with_faces_on_lattice_points():
    # Corner at lattice point (0.105,)*3, legs of 40 dp: lattice offsets a, b, c >= 1 with
    # a + b + c < 40 are strictly inside; points on the faces (a = 0, a + b + c = 40) are not.
    o, leg = 0.105, 0.4
    verts = [[o, o, o], [o + leg, o, o], [o, o + leg, o], [o, o, o + leg]]
    state = build_initial_state(make([{"type": "tetrahedron", "vertices": verts}]))
    assert state.fluid_count == math.comb(39, 3)
    assert state.fluid_positions.min() > o + 0.005
    assert (state.fluid_positions.astype(np.float64) - o).sum(1).max() < leg - 0.005


def test_particle_order_is_shape_then_z_y_x():
    shapes = [sphere((0.2, 0.2, 0.2), 0.1), box((0.35, 0.35, 0.35), (0.5, 0.5, 0.5))]
    state = build_initial_state(make(shapes))
    n0 = build_initial_state(make(shapes[:1])).fluid_count
    for part in state.fluid_positions[:n0], state.fluid_positions[n0:]:
        idx = lattice_index(state, part)
        order = np.lexsort((idx[:, 0], idx[:, 1], idx[:, 2]))
        np.testing.assert_array_equal(order, np.arange(len(idx)))


def test_overlapping_shapes_do_not_duplicate():
    first = box((0.1, 0.1, 0.1), (0.3, 0.3, 0.3), correction=0.5)
    second = box((0.2, 0.2, 0.2), (0.4, 0.4, 0.4), correction=0.1)
    state = build_initial_state(make([first, second]))
    assert state.fluid_count == 2 * 20**3 - 10**3
    idx = lattice_index(state, state.fluid_positions)
    assert len(np.unique(idx, axis=0)) == state.fluid_count
    # The overlap belongs to the first shape.
    overlap = np.all((state.fluid_positions > 0.2) & (state.fluid_positions < 0.3), axis=1)
    assert np.all(state.fluid_material[overlap] == 0)
    assert state.materials == [Material(0.5, 0.5), Material(0.1, 0.5)]


def test_shape_inside_earlier_shape_is_an_error():
    shapes = [box((0.1, 0.1, 0.1), (0.3, 0.3, 0.3)), box((0.15, 0.15, 0.15), (0.2, 0.2, 0.2))]
    with pytest.raises(SceneError, match=r"t\.toml: fluid\.shapes\.1: .*inside earlier shapes"):
        build_initial_state(make(shapes))


def test_shape_smaller_than_dp_is_an_error():
    shapes = [box((0.1, 0.1, 0.1), (0.3, 0.3, 0.3)), sphere((0.5, 0.5, 0.5), 0.004)]
    with pytest.raises(SceneError, match=r"t\.toml: fluid\.shapes\.1: the sphere holds no"):
        build_initial_state(make(shapes))


@pytest.mark.parametrize("h_factor, layers", [(1.5, 3), (1.0, 2), (2.0, 4), (1.2, 3)])
def test_wall_layers(h_factor, layers):
    state = build_initial_state(make([sphere((0.3, 0.3, 0.3), 0.1)], h_factor=h_factor))
    assert state.wall_layers == layers
    assert state.h == pytest.approx(h_factor * 0.01)


@pytest.mark.parametrize(
    "walls, grow",
    [
        (["x-", "x+", "y-", "y+", "z-", "z+"], (2, 2, 2)),
        (["z-", "x-", "x+", "y-", "y+"], (2, 2, 1)),
        (["z-"], (0, 0, 1)),
        (["x+", "y-"], (1, 1, 0)),
        ([], (0, 0, 0)),
    ],
)
def test_boundary_count_and_box(walls, grow):
    dp, n = 0.02, np.array([10, 15, 20])
    scene = make([sphere((0.1, 0.15, 0.2), 0.08)], dp=dp, hi=tuple(n * dp), walls=walls)
    state = build_initial_state(scene)
    L = state.wall_layers
    expected = int(np.prod(n + L * np.array(grow)) - np.prod(n))
    assert state.boundary_count == expected == estimate_counts(scene)[1]
    for a, axis in enumerate("xyz"):
        assert state.box_min[a] == pytest.approx(-L * dp if f"{axis}-" in walls else 0)
        assert state.box_max[a] == pytest.approx(n[a] * dp + (L * dp if f"{axis}+" in walls else 0))
    b = state.boundary_positions
    if len(b):
        assert np.all(b >= state.box_min - 1e-6) and np.all(b <= state.box_max + 1e-6)
        inside = np.all((b > state.domain_min) & (b < state.domain_max), axis=1)
        assert not inside.any()


def test_no_boundary_in_domain_and_no_coincident_particles():
    state = build_initial_state(load_scene(SCENES / "sphere.toml"))
    b = state.boundary_positions
    inside = np.all((b > state.domain_min) & (b < state.domain_max), axis=1)
    assert not inside.any()
    idx = lattice_index(state, np.concatenate([state.fluid_positions, b]))
    assert len(np.unique(idx, axis=0)) == len(idx)
    # Boundary order: x fastest, then y, then z.
    bi = lattice_index(state, b)
    np.testing.assert_array_equal(np.lexsort((bi[:, 0], bi[:, 1], bi[:, 2])), np.arange(len(bi)))
    # Open top: nothing above the domain; the floor has exactly wall_layers layers.
    assert b[:, 2].max() < state.domain_max[2]
    assert len(np.unique(bi[:, 2][bi[:, 2] < 0])) == state.wall_layers == 3


def test_derived_parameters():
    state = build_initial_state(load_scene(SCENES / "sphere.toml"))
    assert state.mass == pytest.approx(1000 * 0.01**3) and state.gamma == 7
    assert state.B == pytest.approx(state.c0**2 * 1000 / 7)
    assert state.connection_radius == pytest.approx(state.h)
    assert state.gravity.dtype == np.float64 and state.gravity.shape == (3,)
    assert state.domain_min.shape == state.box_max.shape == (3,)
    assert state.walls == ["z-", "x-", "x+", "y-", "y+"] and state.stick is False
    assert (state.dt_fixed, state.cfl, state.end_time, state.output_interval) == (0, 0.2, 2, 0.02)
    explicit = make([sphere((0.3, 0.3, 0.3), 0.1)], connection_radius=0.02)
    assert build_initial_state(explicit).connection_radius == 0.02
    np.testing.assert_array_equal(state.fluid_densities, np.float32(1000))


def test_c0_from_gravity():
    state = build_initial_state(load_scene(SCENES / "sphere.toml"))
    top = state.fluid_positions[:, 2].max() + 0.005
    assert top == pytest.approx(0.5, abs=0.011)
    assert state.c0 == pytest.approx(10 * math.sqrt(G * top), rel=1e-5)
    doubled = make([sphere((0.3, 0.3, 0.3), 0.2)], coef_sound=20)
    assert build_initial_state(doubled).c0 == pytest.approx(2 * state.c0)


def test_c0_from_throw_speed_and_explicit():
    thrown = make([sphere((0.3, 0.3, 0.3), 0.1, velocity=[30, 0, 40])])  # |v| = 50 m/s
    assert build_initial_state(thrown).c0 == pytest.approx(500)
    assert build_initial_state(load_scene(SCENES / "pyramid.toml")).c0 == pytest.approx(100)
    explicit = make([sphere((0.3, 0.3, 0.3), 0.1, velocity=[3, 0, 0])], c0=7.5)
    assert build_initial_state(explicit).c0 == 7.5


def test_c0_zero_is_an_error():
    data = make([sphere((0.3, 0.3, 0.3), 0.1)]).to_dict()
    data["simulation"]["gravity"] = [0, 0, 0]
    with pytest.raises(SceneError, match=r"t\.toml: fluid\.c0: "):
        build_initial_state(scene_from_dict(data, source="t.toml"))


def test_hydrostatic_densities():
    scene = load_scene(SCENES / "still_water.toml")
    state = build_initial_state(scene)
    z = state.fluid_positions[:, 2].astype(np.float64)
    assert z.max() + 0.005 == pytest.approx(0.2)
    rho = 1000 * (1 + 1000 * G * (0.2 - z) / state.B) ** (1 / 7)
    np.testing.assert_allclose(state.fluid_densities, rho, rtol=1e-6)
    # Tait pressure of the initial densities is hydrostatic: P = rho0 g (H - z).
    pressure = state.B * ((state.fluid_densities / 1000.0) ** 7 - 1)
    np.testing.assert_allclose(pressure, 1000 * G * (0.2 - z), rtol=1e-3, atol=1.0)
    assert state.fluid_densities.max() > state.fluid_densities.min() > 1000


def test_hydrostatic_depth_is_from_each_columns_own_surface():
    """A drop above a pool, or a lower column beside a higher one, does not press on the
    pool: its depth was measured from the highest particle of the scene (the pool's top layer
    started at 3.5 kPa instead of rho0 g dp / 2 = 49 Pa under a drop 0.25 m higher)."""
    pool = box((0, 0, 0), (0.3, 0.3, 0.1))
    for other in sphere((0.15, 0.15, 0.4), 0.05), box((0.35, 0, 0), (0.6, 0.3, 0.2)):
        state = build_initial_state(make([pool, other], hi=(0.6, 0.3, 0.6), correction=0.0,
                                         hydrostatic_init=True))
        x, z = state.fluid_positions[:, 0], state.fluid_positions[:, 2].astype(np.float64)
        pressure = state.B * ((state.fluid_densities / 1000.0) ** 7 - 1)
        in_pool = (x < 0.3) & (z < 0.1)
        np.testing.assert_allclose(pressure[in_pool], 1000 * G * (0.1 - z[in_pool]), rtol=1e-3)
        if other["type"] == "box":  # the 0.2 m column from its own surface
            np.testing.assert_allclose(pressure[~in_pool], 1000 * G * (0.2 - z[~in_pool]),
                                       rtol=1e-3)
        # The floor's first layer under the pool: rho0 g (0.1 + dp / 2).
        b, rho_b = state.boundary_positions, state.boundary_densities
        under = (b[:, 2] < 0) & (b[:, 2] > -0.01) & (b[:, 0] > 0) & (b[:, 0] < 0.3)
        p_b = state.B * ((rho_b[under] / 1000.0) ** 7 - 1)
        np.testing.assert_allclose(p_b, 1000 * G * 0.105, rtol=1e-3)


def test_material_table_with_shape_overrides():
    shapes = [
        sphere((0.15, 0.15, 0.15), 0.1),
        sphere((0.45, 0.15, 0.15), 0.1, correction=0.001),
        sphere((0.15, 0.45, 0.15), 0.1, correction=0.01, xsph_eps=0.5),  # = the [fluid] values
        sphere((0.45, 0.45, 0.15), 0.1, xsph_eps=0.2),
        sphere((0.3, 0.3, 0.45), 0.1, correction=0.001),
    ]
    state = build_initial_state(make(shapes, correction=0.01, xsph_eps=0.5))
    assert state.materials == [Material(0.01, 0.5), Material(0.001, 0.5), Material(0.01, 0.2)]
    per_shape = [state.fluid_material[state.fluid_material == m].size for m in range(3)]
    assert sum(per_shape) == state.fluid_count
    n = state.fluid_count // 5  # equal spheres on the same lattice offsets
    expected = np.repeat([0, 1, 0, 2, 1], n)
    np.testing.assert_array_equal(state.fluid_material, expected)


def test_at_most_16_materials():
    """The core holds 16 materials: a 17th passed the scene check and the Solver refused it
    without naming a key ('between 1 and 16 materials')."""
    shapes = [box((0.03 * i, 0, 0), (0.03 * i + 0.03, 0.1, 0.1), correction=0.001 * (i + 1))
              for i in range(17)]
    with pytest.raises(SceneError, match="fluid.shapes: expected at most 16 distinct materials"):
        build_initial_state(make(shapes))
    assert len(build_initial_state(make(shapes[:16])).materials) == 16


def test_every_scene_builds():
    for path in sorted(SCENES.glob("*.toml")):
        scene = load_scene(path)
        state = build_initial_state(scene)
        assert state.fluid_count > 0
        assert (state.boundary_count > 0) == bool(scene.domain.walls)
        assert len(state.boundary_densities) == state.boundary_count
        assert np.all(state.boundary_densities >= state.rho0)
        assert np.all(state.fluid_positions > state.domain_min)
        assert np.all(state.fluid_positions < state.domain_max)


@pytest.mark.slow
def test_million_particles_fast():
    scene = load_scene(SCENES / "sphere.toml", overrides={"simulation.dp": 0.003224})
    start = time.perf_counter()
    state = build_initial_state(scene)
    elapsed = time.perf_counter() - start
    assert abs(state.fluid_count / 1_000_000 - 1) < 0.01
    assert elapsed < 5.0, f"building 1M particles took {elapsed:.1f} s"


@pytest.mark.parametrize("walls", [[], ["x-"], ["x-", "y+"]])
def test_a_wide_domain_without_a_floor_allocates_no_lattice_of_it(walls):
    import tracemalloc

    # 4000 x 4000 lattice points in x, y: the floor's index grid alone would be 256 MB.
    scene = make([sphere((0.3, 0.3, 0.3), 0.05)], lo=(0, 0, 0), hi=(40, 40, 0.6), walls=walls)
    tracemalloc.start()
    try:
        state = build_initial_state(scene)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert state.fluid_count > 0 and (state.boundary_count > 0) == bool(walls)
    # What the walls' own particles need (~70 B each at the peak, measured), not the floor's
    # grid (the old code: ~790 B per wall particle with side walls, 256 MB with none).
    limit = 16 * 2**20 + 200 * state.boundary_count
    assert peak < limit, f"{peak / 2**20:.0f} MiB for {state.boundary_count} wall particles"


def test_angular_velocity_spins_a_shape_about_its_centre():
    """A ball spun about z: each particle moves at angular_velocity x (x - centre), the
    centre the particles' mean, on top of the shape's velocity; c0 covers the fastest
    particle; a fixed c0 below it is refused on the key, one above it is taken."""
    ball = {"type": "sphere", "center": [0.3, 0.3, 0.3], "radius": 0.1,
            "velocity": [0.5, 0.0, 0.0], "angular_velocity": [0.0, 0.0, 20.0]}
    scene = scene_from_dict({"simulation": {"dp": 0.02, "gravity": [0.0, 0.0, 0.0]},
                             "fluid": {"shapes": [ball]}})
    state = build_initial_state(scene)
    x = state.fluid_positions.astype(np.float64)
    x -= x.mean(axis=0)
    v = state.fluid_velocities.astype(np.float64)
    expected = np.array(ball["velocity"]) + np.cross(ball["angular_velocity"], x)
    np.testing.assert_allclose(v, expected, atol=1e-6)
    fastest = float(np.linalg.norm(expected, axis=1).max())
    assert 0.5 + 20.0 * 0.08 < fastest < 0.5 + 20.0 * 0.1  # (the outermost particles)
    assert state.c0 == pytest.approx(10.0 * fastest, rel=1e-6)
    with pytest.raises(SceneError, match=r"fluid\.shapes\.0\.angular_velocity: expected "
                                         r"particles slower than fluid\.c0 = 2 m/s"):
        build_initial_state(scene.with_overrides({"fluid.c0": 2.0}))
    assert build_initial_state(scene.with_overrides({"fluid.c0": fastest * 1.01})).c0 > 0


def test_a_spin_adds_no_momentum():
    """A tetrahedron's particles' mean is not its bounding box's centre: spun about the
    mean, the shape gets no linear momentum from its spin."""
    tet = {"type": "tetrahedron", "vertices": [[0.1, 0.1, 0.1], [0.5, 0.1, 0.1],
                                               [0.1, 0.5, 0.1], [0.1, 0.1, 0.5]],
           "angular_velocity": [0.0, 0.0, 5.0]}
    state = build_initial_state(scene_from_dict({"simulation": {"dp": 0.02},
                                                 "fluid": {"shapes": [tet]}}))
    v = state.fluid_velocities.astype(np.float64)
    assert np.abs(v.mean(axis=0)).max() < 1e-6
    assert np.abs(v).max() > 0.5


def test_a_spinning_gel_keeps_spinning():
    """Without gravity or walls, a gel ball spun at 5 rad/s: without XSPH (density from v*,
    the stable step for it) it keeps its angular momentum (to 1% over 0.1 s) and has no
    linear momentum; with the seed's XSPH (eps = 0.5, applied to the velocity every step) the
    spin is smoothed away from the surface in: XSPH is not rotation invariant (docs/PHYSICS.md;
    measured 96% lost in 0.1 s)."""
    from vesph.simulation import Simulation

    ball = {"type": "sphere", "center": [0.3, 0.3, 0.3], "radius": 0.1,
            "angular_velocity": [0.0, 0.0, 5.0]}

    def spun(xsph_eps):
        scene = scene_from_dict({
            "simulation": {"dp": 0.02, "gravity": [0.0, 0.0, 0.0],
                           "density_update": "symplectic"},
            "fluid": {"shapes": [ball], "xsph_eps": xsph_eps}, "domain": {"walls": []}})
        sim = Simulation(scene, backend="cpu")
        spins = []
        for t in (0.0, 0.1):
            sim.advance_to(t)
            x, v = sim.positions().astype(np.float64), sim.velocities().astype(np.float64)
            spins.append(np.cross(x - x.mean(axis=0), v).sum(axis=0))
        return spins, v.sum(axis=0)

    (spin0, spin), push = spun(0.0)
    assert spin[2] == pytest.approx(spin0[2], rel=0.01)
    assert np.abs(push).max() < 1e-4 * abs(spin0[2]) / 0.1
    (spin0, spin), _ = spun(0.5)
    assert spin[2] < 0.2 * spin0[2]
