"""The Simulation facade: a scene's initial state on a backend, stepped from Python.

Arrays returned by the accessors are float32 numpy arrays of the fluid particles still in
the run, ordered by particle id (stable across steps and backends); `ids()` gives the ids
(equal to the row index until a particle leaves the domain and is removed).
"""

from __future__ import annotations

import math
import numbers
import os
import warnings
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from vesph.errors import BackendError, VesphError, VesphWarning
from vesph.initial import InitialState, build_initial_state
from vesph.scene import Scene, load_scene

BACKENDS = ("auto", "cpu", "cuda")
# save_state()'s arrays and their dtypes ("prev": the Verlet integrator's only).
_STATE_ARRAYS = {"ids": np.uint32, "pos": np.float32, "velrho": np.float32,
                 "conn_partner": np.uint32, "conn_rest": np.float32, "conn_count": np.uint8,
                 "bpartner": np.uint32, "brest": np.float32, "bcount": np.uint8,
                 "bbest": np.uint16, "prev": np.float32}


def _core():
    from vesph.cpu_check import check

    check()  # before the module loads: its code may use extensions this CPU lacks
    try:
        from vesph import _core as core
    except ImportError as exc:  # pragma: no cover - only on a broken install
        raise BackendError(f"the vesph extension module is not built: {exc}") from exc
    return core


def cuda_unavailable() -> str | None:
    """Why the CUDA backend can't run here, in a few words (the runtime's own error where it
    gave one: an old driver, a missing device); None when it can."""
    core = _core()
    if not core.cuda_compiled():
        return "vesph was built without CUDA"
    err = core.cuda_device_error()
    return f"no usable CUDA GPU ({err})" if err else None


# CUDA's answers that mean "no GPU here" (none, none visible, no driver at all): the CPU is
# then the expected backend. Any other error has a driver that fails (too old, a mismatch
# with the kernel module, an initialisation error): a GPU the user likely meant to use.
_NO_GPU_ERRORS = ("cudaErrorNoDevice", "no NVIDIA driver found", "no CUDA device")
_warned_fallback = False


def available_backends() -> list[str]:
    """Backends that can run here: "cpu" always, "cuda" when compiled in and a GPU is usable."""
    return ["cpu"] + (["cuda"] if cuda_unavailable() is None else [])


def grid_reach(init: InitialState, backend: str) -> int:
    """Cells searched on each side of a particle's cell (cells 2h / reach wide):
    VESPH_GRID_REACH if set, else what measured fastest. On the H100 (docs/PERFORMANCE.md)
    cells of 2h/3 (reach 3) beat h-wide ones (reach 2) by 16-19% on the Table 1 sphere
    (h = 1.5 dp: cells of dp) but lost 4% on the peer dam break (h = 2 dp); the CPU's
    vector row test favours the longer rows of reach 2. The neighbours found are the same."""
    return _grid_reach(init.h, init.dp, backend)


def _grid_reach(h: float, dp: float, backend: str) -> int:
    env = os.environ.get("VESPH_GRID_REACH")
    if env:
        return int(env)
    return 3 if backend == "cuda" and h <= 1.6 * dp else 2


def solver_parameters(init: InitialState, backend: str, threads: int | None,
                      device: int) -> dict:
    """The Solver's physics and executor arguments from an initial state (everything but
    the particle arrays): one mapping for the single-rank and the distributed runs."""
    return dict(
        materials=[m.as_tuple() for m in init.materials], dp=init.dp, h=init.h,
        rho0=init.rho0, c0=init.c0, gravity=[float(g) for g in init.gravity],
        alpha=init.artificial_viscosity, delta=init.density_diffusion,
        connection_radius=init.connection_radius, dt_ref=init.correction_dt_ref,
        stick=bool(init.stick), box_min=[float(v) for v in init.box_min],
        box_max=[float(v) for v in init.box_max], dt_fixed=init.dt_fixed, cfl=init.cfl,
        backend=backend, threads=int(threads or 0), device=int(device),
        grid_reach=grid_reach(init, backend),
        symplectic_density=bool(init.symplectic_density), verlet_steps=int(init.verlet_steps),
        viscosity=float(init.viscosity), wall_extrapolated=bool(init.wall_extrapolated),
        **({"boundary_body": np.ascontiguousarray(init.boundary_body, np.int32),
            "bodies": [list(map(float, b)) for b in init.bodies]} if init.bodies else {}))


def resolve_backend(backend: str) -> str:
    """ "auto" picks CUDA when a GPU is usable, else the CPU; explicit names are checked."""
    if backend not in BACKENDS:
        raise BackendError(f"unknown backend '{backend}' (expected one of {', '.join(BACKENDS)})")
    if backend == "cpu":
        return backend
    why = cuda_unavailable()
    if backend == "auto":
        if why is None:
            return "cuda"
        global _warned_fallback  # noqa: PLW0603  (one warning a process)
        from vesph.distributed import launched_rank  # (distributed imports this module)

        failing = _core().cuda_compiled() and not any(e in why for e in _NO_GPU_ERRORS)
        if failing and not _warned_fallback and launched_rank() == 0:  # once, by rank 0
            _warned_fallback = True
            warnings.warn(f"running on the CPU: {why}", VesphWarning, stacklevel=2)
        return "cpu"
    if why is not None:
        raise BackendError(f"backend 'cuda' is not available: {why}")
    return backend


# The explicit viscous step is unstable above about VISCOUS_LIMIT h^2 / nu (h = 1.5 dp: the
# lattice operator's largest eigenvalue); the adaptive step keeps under CFL f h^2 / nu, f the
# core's viscous_step_factor (time_step.h: 0.1 h^2 / nu at the default CFL 0.2).
VISCOUS_LIMIT = 0.115


def adaptive_step_bound(initial) -> tuple[float, str]:
    """The longest adaptive step (s) and the bound that sets it: CFL h / c0 or, with a
    viscosity nu and when shorter, CFL 0.5 h^2 / nu (the core's time_step.h)."""
    dt = initial.cfl * initial.h / initial.c0
    if initial.viscosity > 0.0:
        dt_nu = initial.cfl * _core().viscous_step_factor * initial.h**2 / initial.viscosity
        if dt_nu < dt:
            return dt_nu, "CFL 0.5 h^2 / nu"
    return dt, "CFL h / c0"


def adaptive_step_limit(initial) -> float:
    """The longest adaptive step (s): adaptive_step_bound's."""
    return adaptive_step_bound(initial)[0]


def time_step_collapse(initial, dt: float) -> str | None:
    """A one-line reason when the adaptive step has fallen under 1% of the acoustic step
    CFL h / c0 (or the viscous bound, when shorter) — which needs accelerations above
    10^4 c0^2 / h: a local blow-up, after which a run would crawl on forever — else None.
    Fixed steps are never reported."""
    if initial.dt_fixed > 0.0:
        return None
    floor = 0.01 * adaptive_step_limit(initial)
    if dt >= floor:
        return None
    return (f"the time step collapsed to {dt:.3g} s, under 1% of the longest adaptive step "
            f"{100.0 * floor:.3g} s (CFL h / c0{', CFL 0.5 h^2 / nu' * (initial.viscosity > 0)}):"
            f" a local blow-up")


def fixed_step_warning(initial) -> str | None:
    """A one-line warning when a fixed time step exceeds the acoustic limit h / c0 (CFL
    number 1), where an explicit WCSPH step cannot be stable, or, with a viscosity, the
    explicit viscous limit VISCOUS_LIMIT h^2 / nu; else None."""
    limit = initial.h / initial.c0
    if initial.dt_fixed > limit:
        return (f"simulation.dt = {initial.dt_fixed:.3g} s is {initial.dt_fixed / limit:.3g}x "
                f"the acoustic limit h / c0 = {limit:.3g} s: an explicit WCSPH step that long "
                f"is unstable (set simulation.dt = 0 for the adaptive CFL step)")
    if initial.viscosity > 0.0 and initial.dt_fixed > 0.0:
        limit = VISCOUS_LIMIT * initial.h**2 / initial.viscosity
        if initial.dt_fixed > limit:
            return (f"simulation.dt = {initial.dt_fixed:.3g} s is {initial.dt_fixed / limit:.3g}x "
                    f"the explicit viscous limit {VISCOUS_LIMIT} h^2 / nu = {limit:.3g} s "
                    f"(fluid.viscosity): the viscous term grows instead of damping (set "
                    f"simulation.dt = 0 for the adaptive step, which keeps under it)")
    return None


def precision_warning(initial) -> str | None:
    """A one-line warning when positions (float32) far from the origin are coarser than
    dp / 1000: a step moves a particle by a few hundredths of dp, and at dp / 2 lattice
    points coincide; else None."""
    far = float(max(np.abs(initial.box_min).max(), np.abs(initial.box_max).max()))
    ulp = float(np.spacing(np.float32(far)))
    if ulp <= 1e-3 * initial.dp:
        return None
    return (f"positions are float32: at {far:.6g} m from the origin they are {ulp:.3g} m "
            f"apart, {ulp / initial.dp:.3g} dp; a step moves a particle a few hundredths of "
            f"dp, so the motion is rounded off (centre the domain and the shapes on the "
            f"origin, or a larger simulation.dp)")


def stick_warning(initial) -> str | None:
    """A one-line warning when domain.stick is on but the scene has no boundary particles
    (domain.walls = []): nothing for the fluid to stick to; else None."""
    if not initial.stick or initial.boundary_count > 0:
        return None
    return ("domain.stick is on but the scene has no walls (domain.walls = []): nothing for "
            "the fluid to stick to, so the run is the same as without it")


def thin_obstacle_warning(scene: Scene) -> str | None:
    """A one-line warning when, on Adami's walls (simulation.boundary = "adami"), a box
    obstacle is thinner than the kernel's support 2h along an axis, or a sphere obstacle's
    diameter is: a wall's pressure then mixes the fluid's on both its sides and the fluid
    can pass through it (the dynamic walls' continuity pushes back from either side);
    else None."""
    if scene.simulation.boundary != "adami":
        return None
    support = 2.0 * scene.simulation.h_factor * scene.simulation.dp
    for k, ob in enumerate(scene.domain.obstacles):
        if ob.type == "box":
            thin = min(hi - lo for lo, hi in zip(ob.min, ob.max))
        elif ob.type == "sphere":
            thin = 2.0 * ob.radius
        else:
            continue
        if thin < support * (1.0 - 1e-6):
            return (f"domain.obstacles.{k} is {thin:.3g} m thick, under the kernel's support "
                    f"2h = {support:.3g} m: on Adami's walls (simulation.boundary = \"adami\") "
                    f"fluid can pass through it (make it at least 2h thick, or use the "
                    f"dynamic walls)")
    return None


MANY_STEPS = 1e8  # ~a day at 1 ms per step


def step_count_warning(initial, start: float, end_time: float) -> str | None:
    """A one-line warning when a run from `start` to `end_time` needs more than MANY_STEPS
    steps: (end - start) / dt for a fixed step, at least that over CFL h / c0 for the
    adaptive one; else None (`vesph run` warns before it starts)."""
    span = end_time - start
    if initial.dt_fixed > 0:
        steps, why = span / initial.dt_fixed, (
            f"{span:g} s of simulated time at simulation.dt = {initial.dt_fixed:.3g} s")
    else:
        dt, bound = adaptive_step_bound(initial)
        if bound != "CFL h / c0":
            bound += " (fluid.viscosity)"
        steps, why = span / dt, (
            f"{span:g} s of simulated time at an adaptive step of at most {bound} = "
            f"{dt:.3g} s (c0 = {initial.c0:.3g} m/s)")
    if not steps > MANY_STEPS:
        return None
    return f"the run takes {'at least ' * (initial.dt_fixed <= 0)}{steps:.3g} steps: {why}"


def is_floating(numbers) -> bool:
    """Whether a body's core numbers (InitialState.bodies) are a floating body's."""
    return len(numbers) > 16 and numbers[16] == -1.0


# A floating body's state in the core's numbers (Solver.floating_states' rows).
FLOATING_STATE_SIZE = 19


def floating_record(body: int, numbers, state) -> dict:
    """A floating body's pose now from its core numbers (its centre of mass at t = 0
    first) and its state row (translation 3, quaternion 4, velocity 3, angular velocity 3,
    accelerations 6)."""
    state = [float(x) for x in state]
    return {"body": body, "center": [float(numbers[a]) + state[a] for a in range(3)],
            "rotation": state[3:7], "velocity": state[7:10], "angular_velocity": state[10:13]}


def fastest_body_speeds(initial) -> list[float]:
    """The largest speed (m/s) of any particle of each moving body over its path: the
    closed form's bound |u| + 2 pi f |A| + |omega| r_max (a floating body's at the start,
    |v| + |omega| r_max: the fluid moves it later), or a keyframed path's speed
    sampled (the core's placement) 32 times in each segment at the 8 corners of the body's
    box (a rigid body's speed d' + w x r is largest at an extreme point, and the corners'
    hull holds the body: an upper bound)."""
    if not initial.bodies:
        return []
    ref = np.ascontiguousarray(initial.boundary_positions, np.float32)
    body = np.asarray(initial.boundary_body, np.int32)
    out = []
    for k, m in enumerate(initial.bodies, start=1):
        mine = body == k
        if len(m) == 16 or is_floating(m):  # (a floating body: its speed at the start)
            r = float(np.linalg.norm(ref[mine].astype(np.float64) - m[0:3], axis=1).max())
            u, omega, amplitude = (np.linalg.norm(m[a:a + 3]) for a in (
                (25, 28, 9) if is_floating(m) else (3, 6, 9)))
            out.append(float(u + 2 * math.pi * m[12] * amplitude + omega * r))
            continue
        keys = np.asarray(m[18:], np.float64).reshape(-1, 13)
        times = keys[:, 0]
        samples = (np.concatenate([np.linspace(a, b, 33)[:-1] for a, b in
                                   zip(times[:-1], times[1:])]) if len(times) > 1 else times)
        lo, hi = ref[mine].min(axis=0), ref[mine].max(axis=0)
        corners = np.array([[(hi if c >> a & 1 else lo)[a] for a in range(3)]
                            for c in range(8)], np.float32)
        _, v = _core().body_points_at(corners, np.full(8, k, np.int32), initial.bodies,
                                      [float(t) for t in samples])
        out.append(float(np.sqrt((np.asarray(v, np.float64) ** 2).sum(axis=2)).max()))
    return out


# A moving obstacle may push the fluid to (v / c0)^2 of density change, at most this.
BODY_COMPRESSION_LIMIT = 0.03


def body_speed_warning(initial, scene: Scene | None) -> str | None:
    """A one-line warning when a moving obstacle is fast enough to compress the fluid it
    pushes (which moves at its speed) by more than 3%, (v / c0)^2: c0 is set from the
    fluid's height and speeds (fluid.coef_sound), not the obstacles'; else None."""
    if scene is None or not initial.bodies:
        return None
    speeds = fastest_body_speeds(initial)
    k = int(np.argmax(speeds))
    squeeze = (speeds[k] / initial.c0) ** 2
    if squeeze <= BODY_COMPRESSION_LIMIT:
        return None
    index = [i for i, o in enumerate(scene.domain.obstacles) if o.moves][k]
    return (f"domain.obstacles.{index} moves at up to {speeds[k]:.3g} m/s against c0 = "
            f"{initial.c0:.3g} m/s: the fluid it pushes is compressed by about (v / c0)^2 = "
            f"{squeeze:.1%}; set fluid.c0 >= {scene.fluid.coef_sound * speeds[k]:.3g} m/s "
            f"(coef_sound x its speed) to keep it near 1%")


def warn_initial_state(initial, scene: Scene | None = None) -> None:
    """Warns of a fixed step over the acoustic limit, of coarse float32 positions, of
    stick without walls and (with the scene) of obstacles too thin for Adami's walls or
    moving too fast for c0."""
    for msg in (fixed_step_warning(initial), precision_warning(initial),
                stick_warning(initial), scene and thin_obstacle_warning(scene),
                body_speed_warning(initial, scene)):
        if msg is not None:
            warnings.warn(msg, VesphWarning, stacklevel=3)


def scene_and_threads(scene, threads, who: str) -> Scene:
    """The scene argument of `Simulation` / `DistributedSimulation` (a Scene, or a path to
    load) after checking it and the thread count, which must be None or an integer >= 0."""
    if isinstance(scene, (str, os.PathLike)):
        scene = load_scene(Path(scene))
    if not isinstance(scene, Scene):
        raise VesphError(f"{who}: expected a Scene (vesph.load_scene) or the path of a scene "
                         f"file, got {type(scene).__name__}")
    if threads is not None and not _is_int32(threads):
        raise VesphError(f"{who}: threads must be an integer >= 0 (0 or None: all cores), got "
                         f"{threads!r}")
    return scene


def _is_int32(n) -> bool:
    """n is an integer in [0, 2^31): what the core's int arguments take (past it, a
    TypeError listing the core's whole signature)."""
    return not isinstance(n, bool) and isinstance(n, numbers.Integral) and 0 <= n < 2**31


def grid_cells(scene: Scene, backend: str) -> tuple[int, int]:
    """Cells of the neighbour grid the core builds over the box (the domain and its walls),
    2h / reach wide as for `backend` ("cpu" or "cuda"), and of the grid it bins the fluid in
    to find the initial connections (cells of the connection radius, at least h; 0 without
    connections):
    per axis ceil(extent / cell) + 2, as make_grid (cpp/src/common.cpp) counts them."""
    from vesph.initial import estimate_connection_slots, wall_layers

    sim, dp = scene.simulation, scene.simulation.dp
    h = sim.h_factor * dp
    pad = wall_layers(sim.h_factor) * dp
    extent = [b - a + pad * ((f"{x}-" in scene.domain.walls) + (f"{x}+" in scene.domain.walls))
              for x, a, b in zip("xyz", scene.domain.min, scene.domain.max)]

    def cells(width: float) -> int:
        return math.prod(math.ceil(e / width) + 2 for e in extent)

    connected = estimate_connection_slots(scene) > 0
    radius = scene.fluid.connection_radius or h
    return cells(2.0 * h / _grid_reach(h, dp, backend)), cells(max(radius, h)) if connected else 0


def check_memory(scene: Scene, backend: str) -> None:
    """Refuses, before allocating, a CPU run that would not fit in the available RAM
    (`Simulation()`, `vesph run` and `vesph bench` call it), or of more particles than the
    core takes (2^31 - 1). `backend` may be "auto".
    A CUDA run is checked for its initial state only, built in RAM: the CUDA backend
    checks the GPU's free memory itself before allocating."""
    why = memory_refusal(scene, *memory_need(scene, resolve_backend(backend)),
                         _available_ram())
    if why is not None:
        raise VesphError(why)


def memory_refusal(scene: Scene, need: int, counts: tuple[int, int], cells: int,
                   avail: int | None) -> str | None:
    """Why check_memory refuses a run of memory_need's (need, counts, cells) on a host with
    `avail` bytes free (None: unknown), or None."""
    n = sum(counts)
    if avail is not None and need > avail:
        return (f"{scene.source}: about {n:,} particles and {cells:,} grid cells need "
                f"{need / 2**30:.1f} GiB of memory; {avail / 2**30:.1f} GiB available")
    # Where the RAM would hold more, the core would refuse them once built.
    if n > 1.001 * 2**31:  # (past the estimate's rounding of spheres)
        return (f"{scene.source}: about {n:,} particles; the core indexes particles in "
                f"int32, at most 2,147,483,647 (a larger simulation.dp)")
    return None


def memory_need(scene: Scene, name: str) -> tuple[int, tuple[int, int], int]:
    """(bytes of host memory a run on backend `name` ("cpu" or "cuda") needs, (fluid,
    boundary) particles, grid cells), estimated before anything is allocated."""
    from vesph.initial import estimate_connection_slots, estimate_counts

    cuda = name == "cuda"
    n_fluid, n_boundary = estimate_counts(scene)
    # Solver arrays (~180 B per fluid particle without connections, measured) + the initial
    # state. Connections: 16 B a slot (partner and rest length, held twice on the host, by
    # the solver and its backend, whichever the backend) and ~32 B more per fluid particle
    # (measured: 597, 815 and 2255 B in all at 18, 32 and 122 slots, 278 B without).
    need = 0 if cuda else 180 * n_fluid + 120 * n_boundary
    need += 100 * (n_fluid + n_boundary)
    if not cuda and scene.simulation.boundary == "adami" and scene.fluid.viscosity > 0:
        need += 16 * n_boundary  # the walls' no-slip velocities
    slots = estimate_connection_slots(scene)
    if slots:
        need += (16 * slots + 32) * n_fluid
    # Grid cells, which a huge domain holds even with few particles (measured 9 B a cell on
    # the CPU): its fluid and wall offsets (4 + 4 B) and wall flags (1 B); on the host of a
    # CUDA run the walls' offsets and their sort's counts (4 + 4 B; the GPU checks its own).
    # Before those, the grid of the initial connections: 4 B a cell (offsets). A grid of
    # more than max_grid_cells the core refuses itself, with the domain and dp named.
    cells, connection_cells = grid_cells(scene, name)
    if max(cells, connection_cells) <= _core().max_grid_cells:
        need += max((8 if cuda else 9) * cells, 4 * connection_cells)
    return need, (n_fluid, n_boundary), cells


def _available_ram() -> int | None:
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024
    except OSError:
        pass
    return None


def step_count_argument(n, what: str = "step count") -> int:
    """`n` steps as the core's int64, VesphError unless an integer in [0, 2^63)."""
    # A float was truncated (1.7: one step), a negative or True taken as 0 or 1, and a
    # count past int64 raised a TypeError listing the core's whole signature.
    if (isinstance(n, bool) or not isinstance(n, numbers.Integral) or not
            0 <= n < 2**63):
        raise VesphError(f"{what} must be an integer in [0, 2**63), got {n!r}")
    return int(n)


def advance_to_arguments(t, max_steps) -> tuple[float, int]:
    """advance_to's (t, max_steps) checked (`Simulation` and `DistributedSimulation`)."""
    # A string ("0.1") was parsed and None or a complex number raised TypeError.
    if isinstance(t, bool) or not isinstance(t, numbers.Real) or not math.isfinite(t):
        raise VesphError(f"advance_to needs a finite time, got {t!r}")
    return float(t), step_count_argument(max_steps, "advance_to: max_steps")


def speed_limit_argument(speed_limit, c0: float) -> tuple[float, bool]:
    """health()'s limit (m/s): the caller's, checked, else c0; and whether it is c0."""
    # (A NaN limit passed every particle; a string raised ValueError.)
    if speed_limit is None:
        return float(c0), True
    if (isinstance(speed_limit, bool) or not isinstance(speed_limit, numbers.Real)
            or not speed_limit > 0 or math.isinf(speed_limit)):
        raise VesphError(f"health: speed_limit must be a finite number > 0 (m/s), got "
                         f"{speed_limit!r}")
    return float(speed_limit), False


def too_fast(pid: int, speed: float, limit: float, is_c0: bool) -> str:
    """health()'s line for the fastest particle over the limit."""
    return (f"particle {pid} moves at {speed:.3g} m/s, faster than {limit:.3g} m/s"
            + (" (the speed of sound c0)" if is_c0 else ""))


class Simulation:
    """A running simulation of one scene.

    Parameters
    ----------
    scene: a `Scene` (from `load_scene`) or a path to a scene file.
    backend: "auto" (CUDA when a GPU is found, else CPU), "cpu" or "cuda".
    threads: CPU threads (None or 0, the default: OMP_NUM_THREADS or all cores).
    device: CUDA device index.
    """

    def __init__(
        self,
        scene: Scene | str | os.PathLike,
        backend: str = "auto",
        threads: int | None = None,
        device: int = 0,
    ):
        scene = scene_and_threads(scene, threads, "Simulation")
        if not _is_int32(device):  # (-1, 1.5, "0" passed unseen on the CPU; None: TypeError)
            raise VesphError(f"Simulation: device must be a CUDA device index >= 0, got "
                             f"{device!r}")
        self.scene: Scene = scene
        name = resolve_backend(backend)
        check_memory(scene, name)
        self.initial: InitialState = build_initial_state(scene)
        init = self.initial
        try:
            self._solver = _core().Solver(
                fluid_pos=np.ascontiguousarray(init.fluid_positions, dtype=np.float32),
                fluid_vel=np.ascontiguousarray(init.fluid_velocities, dtype=np.float32),
                fluid_rho=np.ascontiguousarray(init.fluid_densities, dtype=np.float32),
                fluid_material=np.ascontiguousarray(init.fluid_material, dtype=np.int32),
                boundary_pos=np.ascontiguousarray(
                    init.boundary_positions, dtype=np.float32
                ).reshape(-1, 3),
                boundary_rho=np.ascontiguousarray(init.boundary_densities, dtype=np.float32),
                **solver_parameters(init, name, threads, device),
            )
        except ValueError as exc:
            raise VesphError(f"{scene.source}: {exc}") from exc
        except RuntimeError as exc:
            raise BackendError(str(exc)) from exc
        warn_initial_state(init, scene)  # (a run the Solver refuses says only why)
        self._snap = None
        self._snap_step = -1

    # --- stepping -----------------------------------------------------------------------
    def step(self, n: int = 1) -> None:
        """Advance exactly n steps."""
        self._run(float("inf"), step_count_argument(n))

    def advance_to(self, t: float, max_steps: int = 2**62) -> None:
        """Step until the simulated time reaches t (the last step ends at or just past t),
        at most `max_steps` steps; a time already reached takes none."""
        self._run(*advance_to_arguments(t, max_steps))

    def _run(self, t_stop: float, max_steps: int) -> None:
        try:
            self._solver.advance(t_stop, max_steps)
        except RuntimeError as exc:
            raise BackendError(str(exc)) from exc

    # --- state --------------------------------------------------------------------------
    @property
    def time(self) -> float:
        """Simulated time (s)."""
        return float(self._solver.state()["time"])

    @property
    def dt(self) -> float:
        """The time step the next step will take (s)."""
        return float(self._solver.state()["dt"])

    @property
    def step_count(self) -> int:
        return int(self._solver.state()["step"])

    @property
    def backend(self) -> str:
        """ "cpu" or "cuda"."""
        return self._solver.backend

    @property
    def device(self) -> str:
        return self._solver.device

    @property
    def fluid_count(self) -> int:
        """Fluid particles still in the run."""
        return int(self._snapshot()["fluid_active"].sum())

    @property
    def initial_fluid_count(self) -> int:
        return int(self._solver.n_fluid)

    @property
    def removed_count(self) -> int:
        """Fluid particles that left the domain and were taken out of the run."""
        return self.initial_fluid_count - self.fluid_count

    @property
    def boundary_count(self) -> int:
        return int(self._solver.n_boundary)

    @property
    def bytes_allocated(self) -> int:
        return int(self._solver.bytes_allocated)

    def save_state(self) -> dict:
        """The run's full mutable state (numpy arrays in the backend's order), for
        checkpoints; `load_state` on a Simulation of the same scene continues from it."""
        return dict(self._solver.save_state())

    def load_state(self, state: dict) -> None:
        """Continues from `state` (a `save_state()` of a Simulation of the same scene, or a
        checkpoint's); VesphError, and the run left as it was, when it does not fit."""
        if not isinstance(state, Mapping):
            raise VesphError(f"state does not fit this scene: expected the dict of save_state(),"
                             f" got {type(state).__name__}")
        try:
            checked = self._checked_state(state)
            self._solver.load_state(checked)
        except KeyError as exc:
            raise VesphError(f"state does not fit this scene: missing key {exc.args[0]!r}"
                             ) from exc
        except (ValueError, TypeError) as exc:
            raise VesphError(f"state does not fit this scene: {exc}") from exc
        except RuntimeError as exc:  # the backend failed (a CUDA upload), not the state
            raise BackendError(str(exc)) from exc
        self._snap = None

    def _checked_state(self, state: Mapping) -> dict:
        """`state` with every array of its save_state() dtype, after the checks the core
        leaves out: indices it follows unchecked (connection partners and counts, materials)
        crashed the process, and a non-finite or non-positive time step made advance_to
        step backwards or forever. The walls and materials must be this scene's."""
        nf, nb = self.initial_fluid_count, self.boundary_count
        n = nf + nb
        out: dict = {}
        for key, integral in (("time", False), ("dt", False), ("step", True),
                              ("n_active", True)):
            v = np.asarray(state[key])
            if v.ndim != 0 or v.dtype.kind not in ("iu" if integral else "iuf"):
                raise ValueError(f"'{key}' must be {'an integer' if integral else 'a number'}, "
                                 f"got {state[key]!r:.40}")
            out[key] = int(v) if integral else float(v)
        if not math.isfinite(out["time"]):
            raise ValueError(f"time {out['time']} is not finite")
        if not (math.isfinite(out["dt"]) and out["dt"] > 0.0):
            raise ValueError(f"the time step dt = {out['dt']} is not a finite number > 0")
        if not 0 <= out["step"] < 2**63:
            raise ValueError(f"step {out['step']} is not in [0, 2**63)")
        if not nb <= out["n_active"] <= n:
            raise ValueError(f"n_active = {out['n_active']} particles in the run, not {nb}..{n}")
        rows = [len(np.asarray(state[k]).reshape(-1, 4 if k != "ids" else 1))
                for k in ("ids", "pos", "velrho")]
        if rows != [n, n, n]:
            raise ValueError(f"it holds {rows[0]} ids, {rows[1]} positions and {rows[2]} "
                             f"velocities; the scene has {n} particles")
        shapes = {"ids": (n,), "pos": (n, 4), "velrho": (n, 4), "prev": (n, 4)}
        for key, dtype in _STATE_ARRAYS.items():
            if key == "prev" and key not in state:
                continue
            a = np.asarray(state[key])
            if a.dtype.kind not in ("iu" if np.dtype(dtype).kind in "iu" else "iuf"):
                raise ValueError(f"'{key}' holds {a.dtype}, expected {np.dtype(dtype)}")
            want = shapes.get(key, (a.size,))
            if a.shape != want:
                raise ValueError(f"'{key}' has shape {a.shape}, expected {want}")
            if a.dtype.kind in "iu" and a.size and not (
                    0 <= a.min() and a.max() <= np.iinfo(dtype).max):
                raise ValueError(f"'{key}' holds values outside {np.dtype(dtype)}'s range")
            out[key] = np.ascontiguousarray(a, dtype=dtype)
        if "floating" in state:  # (the core checks its size against the scene's bodies)
            floating = np.asarray(state["floating"])
            if floating.dtype.kind not in "iuf" or floating.ndim != 2:
                raise ValueError(f"'floating' holds {floating.dtype} {floating.shape}, expected "
                                 f"float64 (bodies, {FLOATING_STATE_SIZE})")
            out["floating"] = np.ascontiguousarray(floating, np.float64)
        ids, pos = out["ids"], out["pos"]
        if not (ids < n).all():
            raise ValueError(f"ids must be below {n}")
        # Walls never move and every particle keeps its material (pos[:, 3]; -1: a wall):
        # what tells a state of another scene with the same counts.
        fluid = ids < nf
        material = np.full(n, -1.0, np.float32)
        material[:nf] = self.initial.fluid_material
        walls = np.asarray(self.initial.boundary_positions, np.float32).reshape(-1, 3)
        body = self.boundary_bodies()
        material[nf:] = -1.0 - body  # a moving body's particles: -1 - its index
        fixed = ~fluid  # (a moving body's particles are where its motion had them)
        fixed[~fluid] = body[ids[~fluid] - nf] == 0
        if not (np.array_equal(pos[:, 3], material[ids]) and np.array_equal(
                pos[fixed, :3], walls[ids[fixed] - nf])):
            raise ValueError("its walls or materials are not this scene's")
        # Connection counts, partners and rest lengths: the core's check (in place, no
        # n x stride temporaries: a 10M-particle state is GBs of them).
        return out

    def health(self, speed_limit: float | None = None) -> str | None:
        """None if every fluid particle is finite and slower than `speed_limit` (default
        c0: WCSPH flows stay far below Mach 1) and the adaptive time step has not collapsed;
        else a one-line description of the first offending particle by id."""
        limit, named = speed_limit_argument(speed_limit, self.initial.c0)
        if (problem := time_step_collapse(self.initial, self.dt)) is not None:
            return problem
        snap = self._snapshot()  # shared with the frame written at the same step
        nf = self.initial_fluid_count
        x, v = snap["position"][:nf], snap["velocity"][:nf]
        bad = ~(np.isfinite(x).all(axis=1) & np.isfinite(v).all(axis=1))
        if bad.any():
            pid = int(np.argmax(bad))
            return f"particle {pid} has a non-finite position or velocity"
        speed = np.linalg.norm(v.astype(np.float64), axis=1)  # |v|^2 of a float32 may overflow
        speed[~snap["fluid_active"]] = 0.0
        pid = int(np.argmax(speed))
        if speed[pid] > limit:
            return too_fast(pid, float(speed[pid]), limit, named)
        return None

    def connection_stats(self) -> dict:
        """Connections in use: `fluid_connections` (fluid-fluid, counted in both particles'
        rows), `boundary_connections` (fluid-wall), `stuck_particles`; and
        `connections_per_particle`, the slots each particle's row has (the table's stride,
        not a mean of those in use)."""
        # The core leaves out the fluid this step moved out of the box, as fluid_count and
        # the accessors do (it leaves the run at the next step's sort).
        return dict(self._solver.connection_stats())

    def _snapshot(self) -> dict:
        step = self.step_count
        if self._snap is None or self._snap_step != step:
            snap = self._solver.snapshot()
            nf = self.initial_fluid_count
            active = snap["active"][:nf].astype(bool)
            self._snap = {
                "fluid_active": active,
                "ids": np.nonzero(active)[0].astype(np.int32),
                **{k: snap[k] for k in ("position", "velocity", "density", "pressure")},
            }
            self._snap["boundary_pressure"] = snap["pressure"][nf:]
            if self.initial.bodies:
                self._snap["boundary_position"] = snap["position"][nf:]
            self._snap_step = step
        return self._snap

    def _fluid(self, key: str) -> np.ndarray:
        s = self._snapshot()
        nf = self.initial_fluid_count
        return np.ascontiguousarray(s[key][:nf][s["fluid_active"]])

    def positions(self) -> np.ndarray:
        """Fluid positions (N, 3) float32 (m), by particle id."""
        return self._fluid("position")

    def velocities(self) -> np.ndarray:
        """Fluid velocities (N, 3) float32 (m/s), by particle id."""
        return self._fluid("velocity")

    def densities(self) -> np.ndarray:
        """Fluid densities (N,) float32 (kg/m^3), by particle id."""
        return self._fluid("density")

    def pressures(self) -> np.ndarray:
        """Fluid pressures (N,) float32 (Pa), from the Tait equation, by particle id."""
        return self._fluid("pressure")

    def ids(self) -> np.ndarray:
        """Ids (N,) int32 of the fluid particles the other accessors return."""
        return self._snapshot()["ids"].copy()

    def boundary_positions(self) -> np.ndarray:
        """Boundary particle positions (M, 3) float32 (m), by boundary index (id - the
        initial fluid count): where they are now (only moving obstacles' move)."""
        if self.initial.bodies:
            return np.array(self._snapshot()["boundary_position"], dtype=np.float32)
        # A copy: ascontiguousarray returned the initial state's own array, so writing to
        # it moved the walls of later calls, of the frames and of load_state's check.
        return np.array(self.initial.boundary_positions, dtype=np.float32).reshape(-1, 3)

    def boundary_pressures(self) -> np.ndarray:
        """Boundary particle pressures (M,) float32 (Pa), from the Tait equation, by
        boundary index (as boundary_positions)."""
        return np.array(self._snapshot()["boundary_pressure"], dtype=np.float32)

    def floating_bodies(self) -> list[dict]:
        """The floating obstacles now, a dict each ([[domain.obstacles]] tables with
        `floating`, in order): "body" (its index in boundary_bodies()), "center" (its centre
        of mass, m), "rotation" (unit quaternion w, x, y, z from the scene's pose), "velocity"
        (m/s), "angular_velocity" (rad/s); [] when none floats."""
        if not any(is_floating(m) for m in self.initial.bodies):
            return []
        states = np.asarray(self._solver.floating_states(), np.float64)
        return [floating_record(k, m, states[k - 1])
                for k, m in enumerate(self.initial.bodies, start=1) if is_floating(m)]

    def boundary_bodies(self) -> np.ndarray:
        """Each boundary particle's body (M,) int32: 0 fixed, k the k-th moving obstacle
        (the [[domain.obstacles]] tables with a motion or floating, in order)."""
        body = self.initial.boundary_body
        return (np.zeros(self.boundary_count, np.int32) if body is None
                else np.asarray(body, np.int32).copy())

    def __repr__(self) -> str:
        return (
            f"Simulation({self.scene.name!r}, backend={self.backend!r}, "
            f"fluid={self.fluid_count}, boundary={self.boundary_count}, t={self.time:.4g})"
        )
