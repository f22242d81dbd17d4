"""Initial particles and derived parameters of a scene (SPEC §1 and §3).

Every particle sits on the lattice ``domain.min + (i + 1/2) dp`` (i an integer per
axis, negative for walls below the minimum). Fluid: one particle at each lattice
point strictly inside a shape; a later shape adds none where an earlier one put
one. Walls: every lattice point of the domain box expanded by ``wall_layers * dp``
on each walled face that is outside the domain box, so edges and corners between
walled faces are filled and open faces stay open.

Particle ids are row order: shapes in order, within a shape x fastest, then y,
then z. Boundary rows: the walls' (z-major, then y, then x), then the obstacles'
(``domain.obstacles``: the lattice points inside them within ``wall_layers`` steps of
the fluid's side of their surface; z-major, then y, then x).
"""

import math
import warnings
from dataclasses import dataclass, field

import numpy as np

from .errors import SceneError, VesphWarning, show_value
from .meshfill import fill_mesh
from .scene import Box, Mesh, Scene, Sphere, Tetrahedron

GAMMA = 7.0  # Tait exponent (seed Eq. 3)
_CHUNK = 1 << 22  # lattice points tested per slab while filling a shape
_FACE_TOL = 1e-7  # points within this fraction of dp of a shape's surface are outside
_AXES = "xyz"
MAX_MATERIALS = 16  # the core's kMaxMaterials (cpp/include/vesph/physics/sph_params.h)


@dataclass(frozen=True)
class Material:
    """Per-particle material parameters (one entry per distinct pair, by first appearance)."""

    correction: float  # correction coefficient c of seed Eq. 9 (1)
    xsph_eps: float  # XSPH epsilon of seed Eq. 6 (1)
    break_stretch: float = 0.0  # connections break beyond this multiple of r0; 0 = never
    yield_ratio: float = 0.0  # plastic yield strain (1); 0 = elastic
    plasticity_rate: float = 0.0  # plastic creep rate (1/s)
    merge: bool = False  # form connections on contact

    def as_tuple(self) -> tuple:
        """The order the C++ core takes."""
        return (self.correction, self.xsph_eps, self.break_stretch, self.yield_ratio,
                self.plasticity_rate, self.merge)


@dataclass(eq=False)
class InitialState:
    """Everything a backend needs to start a run. SI units; arrays by particle id."""

    dp: float  # particle spacing (m)
    h: float  # smoothing length h_factor * dp (m)
    rho0: float  # rest density (kg/m^3)
    gamma: float  # Tait exponent (1)
    mass: float  # particle mass rho0 * dp^3 (kg)
    gravity: np.ndarray  # (3,) float64 (m/s^2)
    cfl: float  # CFL number of the adaptive step (1)
    dt_fixed: float  # fixed time step (s); 0 = adaptive
    end_time: float  # (s)
    output_interval: float  # time between frames (s); 0 = none
    c0: float  # speed of sound (m/s)
    B: float  # Tait stiffness c0^2 rho0 / gamma (Pa)
    connection_radius: float  # initial connection radius, 0 resolved to h (m)
    artificial_viscosity: float  # Monaghan alpha (1)
    viscosity: float  # kinematic viscosity nu (m^2/s); 0 = off
    density_diffusion: float  # delta-SPH coefficient (1)
    symplectic_density: bool  # drho/dt from v* in the second sweep (simulation.density_update)
    wall_extrapolated: bool  # walls from the fluid each step (simulation.boundary = "adami")
    correction_dt_ref: float  # reference step of c (s); 0 = c per step as is
    stick: bool  # one-way solid-fluid coupling (seed Eq. 10)
    domain_min: np.ndarray  # (3,) float64 (m)
    domain_max: np.ndarray  # (3,) float64 (m)
    walls: list[str]  # walled faces, e.g. ["z-", "x-"]
    wall_layers: int  # boundary layers per walled face, ceil(2h/dp)
    box_min: np.ndarray  # (3,) float64: domain expanded by the walls (m); fluid outside is removed
    box_max: np.ndarray  # (3,) float64 (m)
    fluid_positions: np.ndarray  # (N, 3) float32 (m)
    fluid_velocities: np.ndarray  # (N, 3) float32 (m/s)
    fluid_densities: np.ndarray  # (N,) float32 (kg/m^3)
    boundary_densities: np.ndarray  # (M,) float32 (kg/m^3): rho0, or hydrostatic under water
    fluid_material: np.ndarray  # (N,) int32, index into materials
    materials: list[Material]
    boundary_positions: np.ndarray  # (M, 3) float32 (m)
    verlet_steps: int = 0  # simulation.integrator = "verlet": Euler step every N; 0 = Euler
    # Moving obstacles: each boundary particle's body (M,) int32 (0: fixed, k: bodies[k - 1])
    # and each body's motion, the core's numbers (scene._ObstacleBase.body_numbers).
    boundary_body: np.ndarray | None = None
    bodies: list[list[float]] = field(default_factory=list)

    @property
    def fluid_count(self) -> int:
        """Number of fluid particles N."""
        return len(self.fluid_positions)

    @property
    def boundary_count(self) -> int:
        """Number of boundary particles M."""
        return len(self.boundary_positions)


def wall_layers(h_factor: float) -> int:
    """Boundary layers for full kernel support at a wall: ceil(2h / dp)."""
    return math.ceil(2.0 * h_factor - 1e-9)


class _Lattice:
    """Integer lattice of a scene: point i of an axis is at domain_min + (i + 1/2) dp."""

    def __init__(self, scene: Scene):
        self.dp = scene.simulation.dp
        self.lo = np.array(scene.domain.min, dtype=np.float64)
        self.hi = np.array(scene.domain.max, dtype=np.float64)
        # n[a]: lattice points strictly inside the domain on axis a (indices 0 .. n-1).
        self.n = np.ceil((self.hi - self.lo) / self.dp - 0.5 - _FACE_TOL).astype(np.int64)
        self.n = np.maximum(self.n, 0)
        layers = wall_layers(scene.simulation.h_factor)
        walls = scene.domain.walls
        # Index range (inclusive) of the domain expanded by the wall layers.
        self.ext_lo = np.array([-layers if f"{a}-" in walls else 0 for a in _AXES])
        self.ext_hi = np.array(
            [n - 1 + (layers if f"{a}+" in walls else 0) for a, n in zip(_AXES, self.n)]
        )

    def coords(self, axis: int, first: int, last: int) -> np.ndarray:
        """Coordinates (m, float64) of lattice indices first..last on one axis."""
        return self.lo[axis] + (np.arange(first, last + 1) + 0.5) * self.dp

    def index_range(self, lo: float, hi: float, axis: int) -> tuple[int, int]:
        """Inclusive range of domain lattice indices whose coordinates lie in [lo, hi]."""
        first = math.ceil((lo - self.lo[axis]) / self.dp - 0.5)
        last = math.floor((hi - self.lo[axis]) / self.dp - 0.5)
        return max(first, 0), min(last, int(self.n[axis]) - 1)

    def positions(self, ijk: np.ndarray) -> np.ndarray:
        """float32 positions (m) of integer lattice points (K, 3)."""
        return (self.lo + (ijk + 0.5) * self.dp).astype(np.float32)


def _inside(shape, x: np.ndarray, y: np.ndarray, z: np.ndarray, eps: float) -> np.ndarray:
    """Mask (nz, ny, nx) of points strictly inside the shape (surface points within eps: out).

    x, y, z are broadcastable coordinate arrays of shapes (1, 1, nx), (1, ny, 1), (nz, 1, 1).
    """
    if isinstance(shape, Sphere):
        cx, cy, cz = shape.center
        r = max(shape.radius - eps, 0.0)
        return (x - cx) ** 2 + (y - cy) ** 2 + (z - cz) ** 2 < r * r
    if isinstance(shape, Box):
        (ax, ay, az), (bx, by, bz) = shape.min, shape.max
        return (
            ((x > ax + eps) & (x < bx - eps))
            & ((y > ay + eps) & (y < by - eps))
            & ((z > az + eps) & (z < bz - eps))
        )
    if isinstance(shape, Tetrahedron):
        # Barycentric coordinates l = T^-1 (p - v0), l0 = 1 - sum(l); inside if all > tol.
        v = np.asarray(shape.vertices, dtype=np.float64)
        t_inv = np.linalg.inv((v[1:] - v[0]).T)
        d = (x - v[0, 0], y - v[0, 1], z - v[0, 2])
        lam = [t_inv[m, 0] * d[0] + t_inv[m, 1] * d[1] + t_inv[m, 2] * d[2] for m in range(3)]
        tol = 1e-9
        mask = (lam[0] > tol) & (lam[1] > tol) & (lam[2] > tol)
        return mask & (1.0 - lam[0] - lam[1] - lam[2] > tol)
    raise TypeError(f"unknown shape {type(shape).__name__}")  # pragma: no cover


def _fill_shape(shape, lattice: _Lattice, where: str = "") -> np.ndarray:
    """Integer lattice points (K, 3) strictly inside a shape, x fastest, then y, then z;
    a mesh's doubts are warnings on `where`."""
    if isinstance(shape, Mesh):
        data = shape.data
        ijk, bad = fill_mesh(shape.triangles, lattice.lo, lattice.dp, lattice.n,
                             _FACE_TOL * lattice.dp, oriented=data.oriented)
        if not data.oriented:
            warnings.warn(f"{where}: the mesh's triangles are not consistently oriented, so "
                          f"its inside is where a ray from below has crossed its surface an "
                          f"odd number of times (overlapping parts cancel out)", VesphWarning,
                          stacklevel=4)
        if bad:
            warnings.warn(f"{where}: {bad} lattice columns cross the mesh's surface in a way "
                          f"that does not close (a gap or a seam in it): they hold no "
                          f"particles", VesphWarning, stacklevel=4)
        return ijk
    lo, hi = shape.bounds()
    (i0, i1), (j0, j1), (k0, k1) = (lattice.index_range(lo[a], hi[a], a) for a in range(3))
    if i1 < i0 or j1 < j0 or k1 < k0:
        return np.zeros((0, 3), dtype=np.int64)
    x = lattice.coords(0, i0, i1)[None, None, :]
    y = lattice.coords(1, j0, j1)[None, :, None]
    eps = _FACE_TOL * lattice.dp
    slab = max(1, _CHUNK // (x.size * y.size))  # z layers per chunk, to bound memory
    parts = []
    for k_start in range(k0, k1 + 1, slab):
        k_stop = min(k_start + slab - 1, k1)
        z = lattice.coords(2, k_start, k_stop)[:, None, None]
        kk, jj, ii = np.nonzero(_inside(shape, x, y, z, eps))
        parts.append(np.stack([ii + i0, jj + j0, kk + k_start], axis=1))
    return np.concatenate(parts).astype(np.int64)


def _xy_points(js: np.ndarray, is_: np.ndarray) -> np.ndarray:
    """(i, j) pairs (len(js) * len(is_), 2), j-major: the rows js, each over the columns is_."""
    return np.stack([np.tile(is_, len(js)), np.repeat(js, len(is_))], axis=1).astype(np.int64)


def _boundary_points(lattice: _Lattice) -> np.ndarray:
    """Integer lattice points (M, 3) of the walls: expanded box minus the domain box, in
    z-major, then j, then i order. Built from the walls' own rows and strips, never a lattice
    of the whole floor where no wall spans it (a wide domain with side walls only)."""
    (i0, j0, k0), (i1, j1, k1), n = lattice.ext_lo, lattice.ext_hi, lattice.n
    every_i = np.arange(i0, i1 + 1)
    beside_i = np.concatenate([np.arange(i0, 0), np.arange(n[0], i1 + 1)])
    # A z layer beside the domain: only its walls (rows outside the domain in j, and the
    # columns outside it in i of the rows within).
    frame = np.concatenate([_xy_points(np.arange(j0, 0), every_i),
                            _xy_points(np.arange(0, n[1]), beside_i),
                            _xy_points(np.arange(n[1], j1 + 1), every_i)])
    # A z layer below or above the domain: the whole expanded rectangle.
    full = _xy_points(np.arange(j0, j1 + 1), every_i) if k0 < 0 or k1 >= n[2] else frame[:0]
    layers = []
    for ks, xy in ((range(k0, 0), full), (range(n[2]), frame), (range(n[2], k1 + 1), full)):
        if len(ks) and len(xy):
            k = np.repeat(np.asarray(ks, dtype=np.int64), len(xy))
            layers.append(np.column_stack([np.tile(xy, (len(ks), 1)), k]))
    return np.concatenate(layers) if layers else np.zeros((0, 3), dtype=np.int64)


def _initial_velocities(shape, x: np.ndarray) -> np.ndarray:
    """velocity + angular_velocity x (x - centre) of a shape's particles at x (K, 3), the
    centre their mean (so the spin adds no linear momentum)."""
    v = np.broadcast_to(np.asarray(shape.velocity, np.float64), x.shape)
    if not any(shape.angular_velocity):
        return v
    return v + np.cross(np.asarray(shape.angular_velocity, np.float64), x - x.mean(axis=0))


def _materials(scene: Scene) -> tuple[list[Material], list[int]]:
    """Material table (distinct materials by first appearance) and each shape's index."""
    table: dict[Material, int] = {}
    of_shape = []
    for shape in scene.fluid.shapes:
        def pick(key):
            value = getattr(shape, key)
            return getattr(scene.fluid, key) if value is None else value

        mat = Material(float(pick("correction")), float(pick("xsph_eps")),
                       float(pick("break_stretch")), float(pick("yield_ratio")),
                       float(pick("plasticity_rate")), bool(pick("merge")))
        of_shape.append(table.setdefault(mat, len(table)))
    if len(table) > MAX_MATERIALS:
        raise SceneError(
            f"{scene.source}: fluid.shapes: expected at most {MAX_MATERIALS} distinct materials "
            f"(per-shape correction, xsph_eps, break_stretch, yield_ratio, plasticity_rate, "
            f"merge), got {len(table)}")
    return list(table), of_shape


def _keys(ijk: np.ndarray, lattice: _Lattice) -> np.ndarray:
    """Flat lattice index i + nx (j + ny k) of domain lattice points (K, 3)."""
    nx, ny = int(lattice.n[0]), int(lattice.n[1])
    return ijk[:, 0] + nx * (ijk[:, 1] + ny * ijk[:, 2])


def _filled(shape, lattice: _Lattice, where: str, what: str) -> np.ndarray:
    """_fill_shape, refusing a shape that holds no lattice point."""
    ijk = _fill_shape(shape, lattice, where)
    if len(ijk) == 0:
        raise SceneError(
            f"{where}: the {shape.type} holds no lattice point{what} at dp = {lattice.dp:g} m;"
            " expected a shape larger than dp (enlarge it or lower simulation.dp)")
    return ijk


def _obstacle_points(scene: Scene, lattice: _Lattice, layers: int
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(the lattice points (K, 3) inside any obstacle, unique; the boundary points (M, 3) of
    the obstacles: those within `layers` lattice steps of a domain point outside the
    obstacle, the fixed obstacles' first (z-major, then j, then i), then each moving
    obstacle's own; the body of each (M,): 0 fixed, k the k-th moving obstacle). Deeper
    points are left out: no fluid particle reaches them (a moving obstacle's too: it moves
    as a whole; its faces on the domain's edge are kept, since it may leave them)."""
    inside, shells, moving = [], [], []
    for index, obstacle in enumerate(scene.domain.obstacles):
        ijk = _filled(obstacle, lattice, f"{scene.source}: domain.obstacles.{index}",
                      " inside the domain")
        inside.append(ijk)
        if not obstacle.moves:
            shells.append(_shell(ijk, lattice.n, layers))
        else:
            moving.append(_shell(ijk, lattice.n, layers, edge_inside=False))
    empty = np.zeros((0, 3), dtype=np.int64)
    if not inside:
        return empty, empty, np.zeros(0, np.int32)
    # The union of the fixed shells: a point deep in one obstacle but near another's
    # surface is kept (the union's own shell is a part of it).
    inside_ijk = _unique_points(np.concatenate(inside), lattice)
    shell = _unique_points(np.concatenate(shells), lattice) if shells else empty
    shell = shell[np.lexsort((shell[:, 0], shell[:, 1], shell[:, 2]))]
    body = np.concatenate([np.zeros(len(shell), np.int32),
                           *(np.full(len(m), k + 1, np.int32) for k, m in enumerate(moving))])
    return inside_ijk, np.concatenate([shell, *moving]), body


def _unique_points(ijk: np.ndarray, lattice: _Lattice) -> np.ndarray:
    _, first = np.unique(_keys(ijk, lattice), return_index=True)
    return ijk[np.sort(first)]


def _shell(ijk: np.ndarray, n: np.ndarray, layers: int, edge_inside: bool = True
           ) -> np.ndarray:
    """The points of a body (its lattice points ijk, in the domain 0 <= index < n) within
    `layers` steps, along each axis in turn (the cube around them), of a domain point
    outside it; beyond the domain counts as inside (no fluid there; `edge_inside` False:
    as outside), on a grid of the body's own box."""
    lo = np.maximum(ijk.min(axis=0) - layers, 0)
    hi = np.minimum(ijk.max(axis=0) + layers, n - 1)
    size = hi - lo + 1
    pad = layers  # (points beyond the domain: inside)
    body = np.zeros(tuple(size[::-1] + 2 * pad), dtype=bool)  # [k, j, i]
    local = ijk - lo + pad
    body[local[:, 2], local[:, 1], local[:, 0]] = True
    for axis, (a, b, m) in enumerate(zip(lo, hi, n)):  # [k, j, i]: axis 2 - axis
        view = [slice(None)] * 3
        if not edge_inside:
            continue
        if a == 0:
            view[2 - axis] = slice(0, pad)
            body[tuple(view)] = True
        if b == m - 1:
            view[2 - axis] = slice(pad + size[axis], None)
            body[tuple(view)] = True
    deep = body
    for axis in range(3):
        shifted = deep.copy()
        for step in range(1, layers + 1):
            ahead = [slice(None)] * 3
            behind = [slice(None)] * 3
            ahead[axis], behind[axis] = slice(step, None), slice(None, -step)
            shifted[tuple(ahead)] &= deep[tuple(behind)]
            shifted[tuple(behind)] &= deep[tuple(ahead)]
        deep = shifted
    return ijk[~deep[local[:, 2], local[:, 1], local[:, 0]]]


def _fluid_points(scene: Scene, lattice: _Lattice, blocked: np.ndarray) -> list[np.ndarray]:
    """Lattice points of each shape, without points an earlier shape already holds or an
    obstacle covers (``blocked``: their keys, unique)."""
    keys_taken = np.zeros(0, dtype=np.int64)  # flat lattice index i + nx (j + ny k)
    per_shape = []
    for index, shape in enumerate(scene.fluid.shapes):
        where = f"{scene.source}: fluid.shapes.{index}"
        ijk = _filled(shape, lattice, where, "")
        keys = _keys(ijk, lattice)
        free = ~np.isin(keys, keys_taken, assume_unique=True)
        if not free.any():
            raise SceneError(f"{where}: the {shape.type} adds no particles, it lies inside "
                             f"earlier shapes (list it first to give it priority)")
        clear = free & ~np.isin(keys, blocked, assume_unique=True)
        if not clear.any():
            raise SceneError(f"{where}: the {shape.type} adds no particles, it lies inside "
                             + ("the obstacles (domain.obstacles)" if free.all() else
                                "earlier shapes and the obstacles (domain.obstacles)"))
        ijk, keys = ijk[clear], keys[clear]
        keys_taken = np.concatenate([keys_taken, keys])
        per_shape.append(ijk)
    return per_shape


def sound_speed(scene: Scene, fluid_top: float, v_max: float) -> float:
    """c0 (m/s): fluid.c0 if set, else coef_sound * max(sqrt(|g| H), v_max), v_max the
    fastest particle's initial speed.

    H = fluid_top - domain.min z is the largest fluid height or drop above the floor.
    """
    if scene.fluid.c0 > 0:
        return scene.fluid.c0
    g = float(np.linalg.norm(scene.simulation.gravity))
    height = max(fluid_top - scene.domain.min[2], 0.0)
    c0 = scene.fluid.coef_sound * max(math.sqrt(g * height), v_max)
    if c0 <= 0:
        raise SceneError(
            f"{scene.source}: fluid.c0: expected a speed of sound > 0 (m/s) for a scene without"
            " gravity whose fluid starts at rest, got 0"
        )
    return c0


def _slower_than_c0(scene: Scene, speeds: list[float]) -> None:
    """A spun shape's particles below a fixed c0 (the scene checks the shapes' velocity)."""
    c0 = scene.fluid.c0
    for index, (shape, speed) in enumerate(zip(scene.fluid.shapes, speeds)):
        if c0 > 0 and speed >= c0:
            raise SceneError(
                f"{scene.source}: fluid.shapes.{index}.angular_velocity: expected particles "
                f"slower than fluid.c0 = {c0:g} m/s (raise fluid.c0, or set it to 0 for "
                f"coef_sound x the fastest particle), got "
                f"{show_value(shape.angular_velocity)}: its fastest particle starts at "
                f"{speed:g} m/s")


def build_initial_state(scene: Scene) -> InitialState:
    """Fill the shapes and walls of a validated scene and derive c0, B, mass and the box."""
    sim, fluid, domain = scene.simulation, scene.fluid, scene.domain
    lattice = _Lattice(scene)
    dp, h = sim.dp, sim.h_factor * sim.dp
    materials, material_of_shape = _materials(scene)

    layers = wall_layers(sim.h_factor)
    in_obstacles, obstacle_ijk, obstacle_body = _obstacle_points(scene, lattice, layers)
    per_shape = _fluid_points(scene, lattice, np.sort(_keys(in_obstacles, lattice)))
    counts = [len(p) for p in per_shape]
    ijk = np.concatenate(per_shape)
    positions = lattice.positions(ijk)
    velocities = [_initial_velocities(s, lattice.positions(p).astype(np.float64))
                  for s, p in zip(fluid.shapes, per_shape)]
    speeds = [float(np.sqrt((v**2).sum(axis=1)).max()) for v in velocities]
    _slower_than_c0(scene, speeds)
    velocities = np.concatenate(velocities).astype(np.float32)
    material = np.repeat(np.array(material_of_shape, np.int32), counts)

    # Top of the fluid (m): highest particle centre + dp/2 = domain_min z + (k_max + 1) dp.
    fluid_top = float(lattice.lo[2] + (max(p[:, 2].max() for p in per_shape) + 1) * dp)
    c0 = sound_speed(scene, fluid_top, max(speeds))
    B = c0 * c0 * fluid.rho0 / GAMMA
    gravity = np.array(sim.gravity, dtype=np.float64)
    densities = np.full(len(positions), fluid.rho0, dtype=np.float64)
    if fluid.hydrostatic_init:
        # rho(z) = rho0 (1 + rho0 |g| (H - z) / B)^(1/gamma): P(z) = rho0 |g| (H - z), H the
        # free surface of the particle's own column of fluid (a drop above a pool, or a lower
        # column beside a higher one, does not press on it).
        tops = _column_tops(ijk, in_obstacles)
        surface = lattice.lo[2] + (tops + 1) * dp
        depth = np.maximum(surface - positions[:, 2].astype(np.float64), 0.0)
        g = float(np.linalg.norm(gravity))
        densities = fluid.rho0 * (1.0 + fluid.rho0 * g * depth / B) ** (1.0 / GAMMA)

    walled = [[f"{a}-" in domain.walls for a in _AXES], [f"{a}+" in domain.walls for a in _AXES]]
    boundary_ijk = np.concatenate([_boundary_points(lattice), obstacle_ijk])
    boundary = lattice.positions(boundary_ijk)
    boundary_rho = np.full(len(boundary), fluid.rho0, dtype=np.float64)
    if fluid.hydrostatic_init and len(boundary):
        # Walls under the water start at the water's hydrostatic density (else they start
        # at zero pressure and the column sinks into them, then rings): those within the
        # kernel reach (horizontally) of fluid at their height (the floor: of the bottom
        # layer's), from that fluid's free surface; an obstacle's, of fluid within the reach
        # above or below too (the water over a wide obstacle's top).
        walls_ijk = boundary_ijk[:len(boundary_ijk) - len(obstacle_ijk)]
        wall_tops = np.concatenate([
            _wall_tops(ijk, tops, walls_ijk, lattice.n, layers),
            _wall_tops(ijk, tops, obstacle_ijk, lattice.n, layers, vertical=layers)])
        surface = np.where(wall_tops >= 0, lattice.lo[2] + (wall_tops + 1) * dp, -np.inf)
        depth = np.maximum(surface - boundary[:, 2].astype(np.float64), 0.0)
        g = float(np.linalg.norm(gravity))
        boundary_rho = fluid.rho0 * (1.0 + fluid.rho0 * g * depth / B) ** (1.0 / GAMMA)
    moving = [o for o in domain.obstacles if o.moves]
    return InitialState(
        dp=dp,
        h=h,
        rho0=fluid.rho0,
        gamma=GAMMA,
        mass=fluid.rho0 * dp**3,
        gravity=gravity,
        cfl=sim.cfl,
        dt_fixed=sim.dt,
        end_time=sim.end_time,
        output_interval=sim.output_interval,
        c0=c0,
        B=B,
        connection_radius=fluid.connection_radius or h,
        artificial_viscosity=fluid.artificial_viscosity,
        viscosity=fluid.viscosity,
        density_diffusion=fluid.density_diffusion,
        symplectic_density=sim.density_update == "symplectic",
        wall_extrapolated=sim.boundary == "adami",
        verlet_steps=sim.verlet_steps if sim.integrator == "verlet" else 0,
        correction_dt_ref=fluid.correction_dt_ref,
        stick=domain.stick,
        domain_min=lattice.lo.copy(),
        domain_max=lattice.hi.copy(),
        walls=list(domain.walls),
        wall_layers=layers,
        box_min=lattice.lo - layers * dp * np.array(walled[0], dtype=np.float64),
        box_max=lattice.hi + layers * dp * np.array(walled[1], dtype=np.float64),
        fluid_positions=positions,
        fluid_velocities=velocities,
        fluid_densities=densities.astype(np.float32),
        fluid_material=material,
        materials=materials,
        boundary_positions=boundary,
        boundary_densities=boundary_rho.astype(np.float32),
        boundary_body=np.concatenate([np.zeros(len(boundary) - len(obstacle_ijk), np.int32),
                                      obstacle_body]),
        bodies=[o.body_numbers() for o in moving],
    )


def _column_tops(ijk: np.ndarray, solid: np.ndarray | None = None) -> np.ndarray:
    """For each fluid lattice point (K, 3), the index k of its free surface: the highest
    fluid point of the unbroken run of points in its (i, j) column that holds it, a run
    going on through the points of `solid` (obstacles: the water over a submerged one
    presses on the water under it)."""
    solid = np.zeros((0, 3), dtype=np.int64) if solid is None else solid
    points = np.concatenate([ijk, solid])
    fluid_k = np.concatenate([ijk[:, 2], np.full(len(solid), -1, dtype=np.int64)])
    order = np.lexsort((points[:, 2], points[:, 1], points[:, 0]))
    s = points[order]
    starts = np.ones(len(s), dtype=bool)  # a run starts at a new column or after a gap in k
    starts[1:] = (s[1:, 0] != s[:-1, 0]) | (s[1:, 1] != s[:-1, 1]) | (s[1:, 2] != s[:-1, 2] + 1)
    first = np.nonzero(starts)[0]
    run_top = np.maximum.reduceat(fluid_k[order], first)  # each run's highest fluid point
    tops = np.empty(len(s), dtype=np.int64)
    tops[order] = run_top[np.cumsum(starts) - 1]
    return tops[:len(ijk)]


def _wall_tops(ijk: np.ndarray, tops: np.ndarray, walls: np.ndarray, n: np.ndarray,
               reach: int, vertical: int = 0) -> np.ndarray:
    """For each wall lattice point, the highest free surface (index k, _column_tops) of the
    fluid points within `reach` columns of it at its height k (below the floor: the bottom
    layer's, above a lid: the top layer's), or within `vertical` layers of that height
    (an obstacle: the fluid over its top); -1 where there are none."""
    nx, ny, nz = int(n[0]), int(n[1]), int(n[2])
    key = ijk[:, 0] + nx * (ijk[:, 1] + ny * ijk[:, 2])
    order = np.argsort(key)
    key, tops = key[order], tops[order]
    k = np.clip(walls[:, 2], 0, nz - 1)
    lo, hi = ijk.min(axis=0), ijk.max(axis=0)  # only walls beside the fluid's bounds look
    near = np.nonzero((walls[:, 0] >= lo[0] - reach) & (walls[:, 0] <= hi[0] + reach)
                      & (walls[:, 1] >= lo[1] - reach) & (walls[:, 1] <= hi[1] + reach)
                      & (k >= lo[2] - vertical) & (k <= hi[2] + vertical))[0]
    best = np.full(len(walls), -1, dtype=np.int64)
    near_best = best[near]
    for di in range(-reach, reach + 1):
        i = walls[near, 0] + di
        for dj in range(-reach, reach + 1):
            j = walls[near, 1] + dj
            for dk in range(-vertical, vertical + 1):
                kk = k[near] + dk
                q = i + nx * (j + ny * kk)
                at = np.minimum(np.searchsorted(key, q), len(key) - 1)
                hit = ((i >= 0) & (i < nx) & (j >= 0) & (j < ny) & (kk >= 0) & (kk < nz)
                       & (key[at] == q))
                near_best = np.where(hit, np.maximum(near_best, tops[at]), near_best)
    best[near] = near_best
    return best


def _points_in(shape, lattice: _Lattice) -> float:
    """Lattice points inside a shape, without filling it: exact for a box, the volume over
    dp^3 for the others."""
    dp, eps = lattice.dp, _FACE_TOL * lattice.dp
    if isinstance(shape, Box):
        count = 1
        for a in range(3):
            # Points between the first and last of the range are inside; the two ends
            # may lie on a face (no arange over the axis: a tiny dp has ~1e9 points).
            first, last = lattice.index_range(shape.min[a], shape.max[a], a)
            ends = lattice.coords(a, first, last) if last - first < 2 else np.array(
                [lattice.coords(a, first, first)[0], lattice.coords(a, last, last)[0]])
            inside = (ends > shape.min[a] + eps) & (ends < shape.max[a] - eps)
            count *= max(last - first - 1, 0) + int(np.count_nonzero(inside))
        return float(count)
    if isinstance(shape, Sphere):
        return 4.0 / 3.0 * math.pi * (shape.radius / dp) ** 3  # (dp^3 may underflow)
    if isinstance(shape, Mesh):  # (the volume is the file's times the scales')
        volume = shape.data.volume_bound * abs(math.prod(shape.scale))
        return (volume ** (1.0 / 3.0) / dp) ** 3  # (dp^3 may underflow)
    v = np.asarray(shape.vertices, dtype=np.float64) / dp
    return abs(np.linalg.det(v[1:] - v[0])) / 6.0


def _box_points(shape, lattice: _Lattice) -> float:
    """Lattice points of the domain in a shape's bounding box (what is cut off beyond the
    domain holds none)."""
    lo, hi = shape.bounds()
    count = 1.0
    for a in range(3):
        first, last = lattice.index_range(lo[a], hi[a], a)
        count *= max(last - first + 1, 0)
    return count


def _surface_points(shape, dp: float) -> float:
    """A shape's surface area over dp^2."""
    if isinstance(shape, Box):
        a, b, c = (hi - lo for lo, hi in zip(shape.min, shape.max))
        return 2.0 * (a * b + b * c + c * a) / dp**2
    if isinstance(shape, Sphere):
        return 4.0 * math.pi * (shape.radius / dp) ** 2
    tri = shape.triangles if isinstance(shape, Mesh) else np.asarray(shape.vertices)[
        [[0, 1, 2], [0, 1, 3], [0, 2, 3], [1, 2, 3]]]
    tri = tri / dp
    return 0.5 * float(np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]),
                                      axis=1).sum())


def estimate_counts(scene: Scene) -> tuple[int, int]:
    """(fluid, boundary) particle counts without allocating particles.

    The walls' count is exact; the fluid count is exact for boxes and the shape volume over
    dp^3 for spheres, tetrahedra and meshes (overlaps between shapes, and with obstacles,
    are not subtracted); an obstacle's, its surface area times the wall layers over dp^2
    (at most its volume over dp^3, or the domain's points in its bounding box).
    """
    lattice = _Lattice(scene)
    n_fluid = sum(_points_in(shape, lattice) for shape in scene.fluid.shapes)
    layers = wall_layers(scene.simulation.h_factor)
    n_obstacles = sum(min(_points_in(o, lattice), layers * _surface_points(o, lattice.dp),
                          _box_points(o, lattice)) for o in scene.domain.obstacles)
    return round(n_fluid), wall_count(scene) + round(n_obstacles)


def wall_count(scene: Scene) -> int:
    """The walls' boundary particles (the first of the boundary particles; exact)."""
    lattice = _Lattice(scene)
    extent = lattice.ext_hi - lattice.ext_lo + 1
    return math.prod(map(int, extent)) - math.prod(map(int, lattice.n))  # (no overflow)


def estimate_connection_slots(scene: Scene) -> int:
    """Connection slots per fluid particle (the core's stride) without building them: the
    lattice neighbours of an inside particle within the connection radius (those at the
    radius too, as the core connects them), plus merging's spare slots;
    0 when no material has connections."""
    from vesph.simulation import _core  # (simulation imports this module)

    materials, _ = _materials(scene)
    if not any(m.correction > 0 or m.merge for m in materials):
        return 0
    core = _core()
    dp = scene.simulation.dp
    q = (scene.fluid.connection_radius or scene.simulation.h_factor * dp) / dp
    i = np.arange(-math.floor(q), math.floor(q) + 1)
    d2 = i[:, None, None] ** 2 + i[None, :, None] ** 2 + i[None, None, :] ** 2
    reach2 = (q * (1.0 + core.connection_radius_slack)) ** 2  # a shell at the radius whole
    slots = int(np.count_nonzero(d2 <= reach2)) - 1  # (not itself)
    return slots + (core.merge_spare_slots if any(m.merge for m in materials) else 0)
