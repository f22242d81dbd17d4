"""Domain decomposition over MPI ranks: one slab of the domain per rank (docs/DISTRIBUTED.md).

`mpirun -n K vesph run SCENE` steps a `DistributedSimulation`. The domain is cut into K slabs
along its longest axis, rebalanced at every step from a histogram of the fluid so that each
rank owns about N/K particles. Every step each rank sends its particles to their new owner
(migration) and to the ranks that need them as ghosts (within the halo width W of their
slab), builds a rank-local solver (`vesph._core.Solver(local=...)`) over its owned particles,
the ghosts and the boundary within W, steps it once and keeps only the owned particles'
results. Ghosts are stepped too (redundant computation), which makes one exchange per step
enough: an owned particle's step is the same arithmetic as in a single run, only the order
of its sums differs. Connections are rows of GLOBAL fluid ids; a partner on another rank is a
ghost here, so a connection across a slab border keeps pulling as long as it is shorter than
the halo allows (counted in `connection_stats()["connections_beyond_halo"]` otherwise).

mpi4py is imported only when a launcher says the world has more than one rank (or on
request, `make_ranks(force_mpi=True)`): `import vesph` and single-rank runs never need it.
"""

from __future__ import annotations

import math
import os
import time
import warnings
from typing import Any, Callable

import numpy as np

from vesph.errors import BackendError, VesphError, VesphWarning
from vesph.initial import InitialState, build_initial_state
from vesph.scene import Scene
from vesph.simulation import (Simulation, _core, advance_to_arguments, resolve_backend,
                              scene_and_threads, solver_parameters, speed_limit_argument,
                              step_count_argument, time_step_collapse, too_fast,
                              warn_initial_state)

# Boundary connection slots per fluid particle (the core's kMaxBoundaryConnections).
MAX_BOUNDARY_CONNECTIONS = int(_core().max_boundary_connections)
# Bins of the fluid histogram along the cut axis that places the slab cuts.
HISTOGRAM_BINS = 4096
# Environment variables by which launchers (MPICH/Hydra, Intel MPI, Open MPI, MVAPICH) give
# the number of ranks.
_LAUNCH_SIZE_VARS = ("PMI_SIZE", "OMPI_COMM_WORLD_SIZE", "MV2_COMM_WORLD_SIZE",
                     "MPI_LOCALNRANKS")
_LAUNCH_RANK_VARS = ("PMI_RANK", "OMPI_COMM_WORLD_RANK", "MV2_COMM_WORLD_RANK", "PMIX_RANK")


class DistributedError(VesphError):
    """A decomposed run cannot start or continue (MPI missing, state does not fit)."""


# ------------------------------------------------------------------------------- ranks


def launched_world_size() -> int:
    """The number of ranks an MPI launcher announced in the environment (1 if none).
    VESPH_MPI=0 says 1 whatever the environment: a program started by a rank (which
    inherits the launcher's variables) then runs on its own instead of joining MPI."""
    if os.environ.get("VESPH_MPI", "").strip() == "0":
        return 1
    size = 1
    for var in _LAUNCH_SIZE_VARS:
        try:
            size = max(size, int(os.environ.get(var, "1")))
        except ValueError:
            continue
    return size


def launched_rank() -> int:
    """This process's rank as the MPI launcher announced it (0 if none): who speaks for all
    ranks before MPI is up (mpi4py missing)."""
    for var in _LAUNCH_RANK_VARS:
        try:
            return int(os.environ[var])
        except (KeyError, ValueError):
            continue
    return 0


class SerialRanks:
    """One rank, no MPI: the collectives of `MpiRanks` as identities."""

    rank = 0
    size = 1
    local_rank = 0
    local_size = 1

    def allreduce(self, a: np.ndarray, op: str) -> np.ndarray:  # noqa: ARG002
        return np.array(a, copy=True)

    def alltoallv(self, buf: np.ndarray, counts: np.ndarray) -> np.ndarray:  # noqa: ARG002
        return buf.copy()

    def gatherv(self, buf: np.ndarray) -> np.ndarray | None:
        return buf.copy()

    def bcast(self, obj: Any) -> Any:
        return obj

    def allgather(self, obj: Any) -> list:
        return [obj]

    def agree_stop(self, signum: int | None, slice_steps: int) -> tuple[int | None, int]:
        """(signal seen on any rank, rank 0's slice length): the same on every rank."""
        return signum, slice_steps

    def root_call(self, fn: Callable[[], Any]) -> Any:
        """fn() on rank 0; an error it raises is raised on every rank."""
        return fn()

    def all_call(self, fn: Callable[[], Any]) -> Any:
        """fn() on every rank; an error any rank raises (the lowest such rank's) is raised
        on every rank, so they all stop alike instead of one aborting the others."""
        return fn()

    def abort(self, code: int) -> None:
        raise SystemExit(code)


class MpiRanks(SerialRanks):
    """The ranks of an MPI communicator (mpi4py), with numpy-buffer collectives."""

    def __init__(self, comm: Any = None):
        from mpi4py import MPI

        self._mpi = MPI
        self.comm = comm if comm is not None else MPI.COMM_WORLD
        self.rank = self.comm.Get_rank()
        self.size = self.comm.Get_size()
        node = self.comm.Split_type(MPI.COMM_TYPE_SHARED)
        self.local_rank, self.local_size = node.Get_rank(), node.Get_size()
        node.Free()
        self._ops = {"sum": MPI.SUM, "max": MPI.MAX, "min": MPI.MIN}

    def allreduce(self, a: np.ndarray, op: str) -> np.ndarray:
        a = np.ascontiguousarray(a)
        out = np.empty_like(a)
        self.comm.Allreduce(a, out, op=self._ops[op])
        return out

    def alltoallv(self, buf: np.ndarray, counts: np.ndarray) -> np.ndarray:
        """Records buf[displ[r]:displ[r] + counts[r]] go to rank r; returns what arrived,
        by source rank."""
        MPI = self._mpi
        send_n = np.ascontiguousarray(counts, dtype=np.int64)
        recv_n = np.empty_like(send_n)
        self.comm.Alltoall(send_n, recv_n)
        item = buf.dtype.itemsize
        recv = np.empty(int(recv_n.sum()), dtype=buf.dtype)
        sb, rb = send_n * item, recv_n * item
        sd = np.concatenate([[0], np.cumsum(sb)[:-1]])
        rd = np.concatenate([[0], np.cumsum(rb)[:-1]])
        self.comm.Alltoallv([np.ascontiguousarray(buf).view(np.uint8), (sb, sd), MPI.BYTE],
                            [recv.view(np.uint8), (rb, rd), MPI.BYTE])
        return recv

    def gatherv(self, buf: np.ndarray) -> np.ndarray | None:
        """Every rank's records concatenated on rank 0 (rank order); None elsewhere."""
        MPI = self._mpi
        counts = self.comm.gather(len(buf), root=0)
        buf = np.ascontiguousarray(buf)
        if self.rank != 0:
            self.comm.Gatherv([buf.view(np.uint8), MPI.BYTE], None, root=0)
            return None
        item = buf.dtype.itemsize
        nb = np.asarray(counts, dtype=np.int64) * item
        recv = np.empty(sum(counts), dtype=buf.dtype)
        displ = np.concatenate([[0], np.cumsum(nb)[:-1]])
        self.comm.Gatherv([buf.view(np.uint8), MPI.BYTE], [recv.view(np.uint8), (nb, displ),
                                                           MPI.BYTE], root=0)
        return recv

    def bcast(self, obj: Any) -> Any:
        return self.comm.bcast(obj, root=0)

    def allgather(self, obj: Any) -> list:
        return self.comm.allgather(obj)

    def agree_stop(self, signum: int | None, slice_steps: int) -> tuple[int | None, int]:
        v = np.array([signum or 0, slice_steps if self.rank == 0 else 0], dtype=np.int64)
        v = self.allreduce(v, "max")
        return (int(v[0]) or None), int(v[1])

    def root_call(self, fn: Callable[[], Any]) -> Any:
        result, error, own = None, None, None
        if self.rank == 0:
            try:
                result = fn()
            except Exception as exc:  # noqa: BLE001 (told to every rank, then raised)
                own, error = exc, _portable_error(exc)
        error = self.bcast(error)  # every rank gets here, whatever fn did: no hang
        if error is not None:
            _raise_everywhere(own, error)
        return result

    def all_call(self, fn: Callable[[], Any]) -> Any:
        result, error, own = None, None, None
        try:
            result = fn()
        except Exception as exc:  # noqa: BLE001 (told to every rank, then raised)
            own, error = exc, _portable_error(exc)
        failed = [(r, e) for r, e in enumerate(self.allgather(error)) if e is not None]
        if failed:
            rank, (cls, message) = failed[0]
            _raise_everywhere(own, (cls, message if rank == 0 else f"on rank {rank}: {message}"))
        return result

    def abort(self, code: int) -> None:
        self.comm.Abort(code)


def _portable_error(exc: Exception) -> tuple[type, str]:
    """What one rank tells the others of its error: a VesphError as itself, anything else
    (a bug) as a VesphError naming it."""
    if isinstance(exc, VesphError):
        return type(exc), str(exc)
    return VesphError, f"{type(exc).__name__}: {exc}"


def _raise_everywhere(own: Exception | None, error: tuple[type, str]) -> None:
    """Raise the error every rank now knows of: a rank whose own error is not a VesphError
    raises that, the others a VesphError; all marked all_ranks, so they stop alike without
    aborting one another (the CLI reports an OSError on rank 0 as one rank does)."""
    if own is not None and not isinstance(own, VesphError):
        own.all_ranks = True
        raise own
    cls, message = error
    try:
        exc = cls(message)
    except TypeError:
        exc = VesphError(message)
    exc.all_ranks = True
    raise exc


def make_ranks(force_mpi: bool = False) -> SerialRanks:
    """`MpiRanks` of COMM_WORLD when launched on several ranks (or `force_mpi`), else
    `SerialRanks`. mpi4py is imported only then."""
    if not force_mpi and launched_world_size() <= 1:
        return SerialRanks()
    try:
        ranks = MpiRanks()
    except ImportError as exc:
        error = DistributedError(
            f"launched on {launched_world_size()} MPI ranks but mpi4py is missing ({exc}); "
            "install it with: pip install 'vesph[mpi]'")
        error.rank = launched_rank()  # every rank finds it alike: rank 0 alone says why
        raise error from exc
    return ranks if ranks.size > 1 or force_mpi else SerialRanks()


# -------------------------------------------------------------------- global state by id


def record_dtype(stride: int, stick: bool, verlet: bool = False) -> np.dtype:
    """One fluid particle in flight between ranks: id, state, connection rows by global id
    (partner: fluid id; bpartner: boundary index), `own` = the receiver owns it; with the
    Verlet integrator also the previous step's v, rho (`prev`)."""
    fields: list[tuple] = [("gid", "<i8"), ("own", "u1"), ("count", "u1"),
                           ("pos", "<f4", (4,)), ("velrho", "<f4", (4,))]
    if verlet:
        fields += [("prev", "<f4", (4,))]
    if stride:
        fields += [("partner", "<u4", (stride,)), ("rest", "<f4", (stride,))]
    if stick:
        fields += [("bcount", "u1"), ("bbest", "<u2"),
                   ("bpartner", "<u4", (MAX_BOUNDARY_CONNECTIONS,)),
                   ("brest", "<f4", (MAX_BOUNDARY_CONNECTIONS,))]
    return np.dtype(fields)


_BOUNDARY_DTYPE = np.dtype([("bid", "<i8"), ("rho", "<f4")])
_BOUNDARY_VERLET_DTYPE = np.dtype([("bid", "<i8"), ("rho", "<f4"), ("prev_rho", "<f4")])
_FRAME_DTYPE = np.dtype([("gid", "<i8"), ("x", "<f4", (3,)), ("v", "<f4", (3,)),
                         ("rho", "<f4"), ("p", "<f4")])


def global_state_from_single(state: dict, n_fluid: int, n_boundary: int,
                             stick: bool) -> dict:
    """A single-rank backend state (`Simulation.save_state()`) as the global state by id
    that a decomposed run starts from (removed particles are dropped, flagged `removed`)."""
    nf, nb = n_fluid, n_boundary
    ids = np.asarray(state["ids"], dtype=np.int64)
    if len(ids) != nf + nb:
        raise DistributedError(f"the state does not fit this scene: it holds {len(ids)} "
                               f"particles, the scene {nf} fluid and {nb} boundary")
    n_active = int(state["n_active"])
    active = np.sort(ids[nb:n_active])
    if len(active) and (active.min() < 0 or active.max() >= nf):
        raise DistributedError("state layout does not match the scene (boundary first)")
    pos = np.empty((nf + nb, 4), np.float32)
    velrho = np.empty((nf + nb, 4), np.float32)
    pos[ids] = np.asarray(state["pos"], np.float32).reshape(-1, 4)
    velrho[ids] = np.asarray(state["velrho"], np.float32).reshape(-1, 4)
    partner = np.asarray(state["conn_partner"], np.uint32)
    stride = len(partner) // nf if nf else 0
    count = np.asarray(state["conn_count"], np.uint8)
    if len(count) == 0:
        count = np.zeros(nf, np.uint8)
    removed = np.ones(nf, bool)
    removed[active] = False
    if "prev" in state:  # the Verlet integrator's previous step
        prev = np.empty((nf + nb, 4), np.float32)
        prev[ids] = np.asarray(state["prev"], np.float32).reshape(-1, 4)
        extra = {"prev": prev[active], "boundary_prev_rho": prev[nf:, 3].copy()}
    else:
        extra = {}
    g = {"time": float(state["time"]), "dt": float(state["dt"]), "step": int(state["step"]),
         "n_fluid": nf, "stride": stride, "stick": bool(stick), "gid": active,
         "pos": pos[active], "velrho": velrho[active], "conn_count": count[active],
         "conn_partner": partner.reshape(nf, stride)[active],
         "conn_rest": np.asarray(state["conn_rest"], np.float32).reshape(nf, stride)[active],
         "boundary_rho": velrho[nf:, 3].copy(), "removed": removed, **extra}
    k = MAX_BOUNDARY_CONNECTIONS
    if stick:
        bp = np.asarray(state["bpartner"], np.int64).reshape(nf, k)[active] - nf
        bcount = np.asarray(state["bcount"], np.uint8)[active]
        used = np.arange(k)[None, :] < bcount[:, None]
        g.update(bpartner=np.where(used, bp, 0).astype(np.uint32),
                 brest=np.asarray(state["brest"], np.float32).reshape(nf, k)[active],
                 bcount=bcount, bbest=np.asarray(state["bbest"], np.uint16)[active])
    else:
        g.update(bpartner=np.zeros((len(active), k), np.uint32),
                 brest=np.zeros((len(active), k), np.float32),
                 bcount=np.zeros(len(active), np.uint8), bbest=np.zeros(len(active), np.uint16))
    return g


def _records_from_global(g: dict, dtype: np.dtype) -> np.ndarray:
    rec = np.zeros(len(g["gid"]), dtype)
    rec["gid"], rec["count"] = g["gid"], g["conn_count"]
    rec["pos"], rec["velrho"] = g["pos"], g["velrho"]
    if "prev" in dtype.names:
        rec["prev"] = g["prev"]
    if "partner" in dtype.names:
        rec["partner"], rec["rest"] = g["conn_partner"], g["conn_rest"]
    if "bpartner" in dtype.names:
        rec["bcount"], rec["bbest"] = g["bcount"], g["bbest"]
        rec["bpartner"], rec["brest"] = g["bpartner"], g["brest"]
    return rec


def _slot_mask(count: np.ndarray, width: int) -> np.ndarray:
    """(n, width) True where slot c < count[i]."""
    return np.arange(width)[None, :] < np.asarray(count)[:, None]


def _lookup(keys: np.ndarray, queries: np.ndarray, missing: int) -> np.ndarray:
    """Index of each query in `keys` (unique), `missing` where absent."""
    if len(keys) == 0:
        return np.full(queries.shape, missing, np.int64)
    order = np.argsort(keys, kind="stable")
    sk = keys[order]
    at = np.minimum(np.searchsorted(sk, queries), len(sk) - 1)
    return np.where(sk[at] == queries, order[at], missing)


def _lengths2(x: np.ndarray, y: np.ndarray, partner: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """|x_i - y_partner[i, c]|^2 per slot, 0 where not mask (float32, one axis at a time)."""
    d2 = np.zeros(partner.shape, np.float32)
    for k in range(3):
        t = np.ascontiguousarray(y[:, k])[partner]
        t -= np.ascontiguousarray(x[:, k])[:, None]
        t *= t
        d2 += t
    d2[~mask] = 0.0
    return d2


def _longest(x: np.ndarray, y: np.ndarray, partner: np.ndarray, mask: np.ndarray,
             cap: float = math.inf) -> tuple[float, int]:
    """The longest connection over the slots where mask, and how many are longer than cap."""
    if not mask.any():
        return 0.0, 0
    d2 = _lengths2(x, y, partner, mask)
    return math.sqrt(float(d2.max())), int((d2 > cap * cap).sum())


# ---------------------------------------------------------------------------- simulation


class DistributedSimulation:
    """A run of one scene decomposed over ranks, with the accessors of `Simulation`.

    Every method is collective (call it on every rank, in the same order). The array
    accessors return the whole run on rank 0, ordered by particle id exactly as a single
    rank's `Simulation` does, and empty arrays on the other ranks; scalars are the same on
    every rank.

    Parameters
    ----------
    scene: a `Scene` or a path to a scene file.
    backend: "auto", "cpu" or "cuda"; CUDA ranks take device local_rank % GPU count.
    threads: CPU threads per rank (default: OMP_NUM_THREADS, else the cores / local ranks).
    ranks: `make_ranks()` (default): `MpiRanks` under a launcher, else `SerialRanks`.
    state: a global state by id (`save_state()`) or a single-rank `Simulation.save_state()`
        to start from instead of the scene's initial state; rank 0's argument counts.
    """

    def __init__(self, scene: Scene | str | os.PathLike, backend: str = "auto",
                 threads: int | None = None, ranks: SerialRanks | None = None,
                 state: dict | None = None):
        self.ranks = ranks if ranks is not None else make_ranks()
        scene = scene_and_threads(scene, threads, "DistributedSimulation")
        floating = [i for i, o in enumerate(scene.domain.obstacles) if o.floating is not None]
        if floating:  # (every rank would need the whole body's load each step)
            raise DistributedError(
                f"{scene.source}: domain.obstacles.{floating[0]} floats; a decomposed run "
                "does not move floating obstacles yet (run it on one rank)")
        self.scene: Scene = scene
        # The Verlet integrator's previous-step state travels with the particles.
        self._verlet = scene.simulation.integrator == "verlet"
        self.initial: InitialState = build_initial_state(scene)
        if self.ranks.rank == 0:
            warn_initial_state(self.initial, scene)
        init = self.initial
        name = self.ranks.all_call(lambda: resolve_backend(backend))  # a rank without a GPU
        core = _core()
        self._device_index = (self.ranks.local_rank % core.cuda_device_count()
                              if name == "cuda" else 0)
        if threads is None and "OMP_NUM_THREADS" not in os.environ:
            threads = max(1, (os.cpu_count() or 1) // self.ranks.local_size)
        self._base = solver_parameters(init, name, threads, self._device_index)
        self.n_fluid = init.fluid_count
        self.n_boundary = init.boundary_count
        self._stick = bool(init.stick)
        self._merging = any(m.merge for m in init.materials)
        self._conn_radius = float(init.connection_radius or init.h)
        box_lo = np.asarray(init.box_min, np.float32)
        box_hi = np.asarray(init.box_max, np.float32)
        self._box = (box_lo, box_hi)
        self._axis = int(np.argmax(box_hi.astype(np.float64) - box_lo))
        # The walls' positions at t = 0 (a moving body's particles then move with it).
        self._bpos = np.ascontiguousarray(init.boundary_positions, np.float32).reshape(-1, 3)
        # The motions and each wall's body as the Solver takes them (solver_parameters).
        self._bodies = self._base.get("bodies", [])
        self._bbody = self._base.get("boundary_body", np.zeros(len(self._bpos), np.int32))
        self._moving = np.nonzero(self._bbody)[0]
        self._walls_key = None
        # The single run's grid box: the domain box and every boundary particle.
        pts = np.vstack([box_lo, box_hi, self._bpos])
        self._grid_box = (pts.min(axis=0), pts.max(axis=0))
        # A far point outside the box: the dummy fluid (removed at its first sort) that
        # stands for partners living on no nearby rank, and the dummy wall of stick rows.
        self._far = (box_hi + (box_hi - box_lo) + 1.0).astype(np.float32)
        self._solver = None
        self._to_local = np.full(self.n_fluid, -1, np.int32)
        self.timings = {"steps": 0, "exchange_s": 0.0, "build_s": 0.0, "step_s": 0.0,
                        "exchange_bytes": 0, "ghosts": 0, "owned": 0, "migrated": 0}
        if not self.ranks.bcast(state is not None):  # rank 0's state decides
            state = self.ranks.root_call(self._initial_global_state)
        self._start_from(state)
        self.timings.update(steps=0, exchange_s=0.0, build_s=0.0, step_s=0.0,
                            exchange_bytes=0, ghosts=0, owned=0, migrated=0)

    # --- start, exchange, step -------------------------------------------------------
    def _initial_global_state(self) -> dict:
        # A single-rank solver builds the initial connections (rank 0 only); its warnings
        # about the scene are the ones __init__ gave already.
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", VesphWarning)
            sim = Simulation(self.scene, backend="cpu", threads=self._base["threads"] or None)
        g = global_state_from_single(sim.save_state(), self.n_fluid, self.n_boundary,
                                     self._stick)
        g["stride"] = int(sim.connection_stats()["connections_per_particle"])
        return g

    def _start_from(self, g: dict | None) -> None:
        """Scatters a global state by id (held by rank 0) over the ranks."""
        # Rank 0 checks and packs its state; an error there is raised on every rank (the
        # others would wait for its records forever).
        packed = self.ranks.root_call(lambda: self._pack_state(g))
        head = self.ranks.bcast(packed[0] if self.ranks.rank == 0 else None)
        self.time, self.dt, self.step_count = float(head["time"]), float(head["dt"]), int(
            head["step"])
        self._stride = int(head["stride"])
        self._dtype = record_dtype(self._stride, self._stick, self._verlet)
        self._bdtype = _BOUNDARY_VERLET_DTYPE if self._verlet else _BOUNDARY_DTYPE
        self._removed = head["removed"].copy()
        self._blown = -1  # the lowest id of fluid removed as non-finite (-1: none)
        self._longest = float(head["longest"])
        self._vmax = float(head["vmax"])
        if self.ranks.rank == 0:
            rec, bd = packed[1:]
        else:
            rec, bd = np.zeros(0, self._dtype), np.zeros(0, self._bdtype)
        self._solver = None
        self._exchange(rec, bd)

    def _pack_state(self, g: dict) -> tuple[dict, np.ndarray, np.ndarray]:
        """(head, fluid records, wall records) of a state after checking that it fits."""
        try:
            if "boundary_rho" not in g:  # a single-rank checkpoint
                g = global_state_from_single(g, self.n_fluid, self.n_boundary, self._stick)
            ok = (int(g["n_fluid"]) == self.n_fluid and len(g["boundary_rho"]) == self.n_boundary
                  and len(g["removed"]) == self.n_fluid and bool(g["stick"]) == self._stick
                  and ("prev" in g) == self._verlet)
            if not ok:
                raise DistributedError("the state does not fit this scene (particle counts, "
                                       "stick setting or integrator differ)")
            head = {k: g[k] for k in ("time", "dt", "step", "stride")}
            self._check_indices(g)
            vr = np.asarray(g["velrho"], np.float64).reshape(-1, 4)
            # The fluid still in the run (the only rows kept) and the walls' densities.
            if not (np.isfinite(np.asarray(g["pos"], np.float64)).all() and np.isfinite(vr).all()
                    and np.isfinite(np.asarray(g["boundary_rho"], np.float64)).all()):
                raise DistributedError("the state holds a non-finite position, velocity or "
                                       "density")
            head.update(removed=np.asarray(g["removed"], bool), longest=self._longest_global(g),
                        vmax=float(np.sqrt((vr[:, :3] ** 2).sum(axis=1).max())) if len(vr) else 0.0)
            dtype = record_dtype(int(head["stride"]), self._stick, self._verlet)
            rec = _records_from_global(g, dtype)
            bd = np.zeros(self.n_boundary, _BOUNDARY_VERLET_DTYPE if self._verlet else
                          _BOUNDARY_DTYPE)
            bd["bid"], bd["rho"] = np.arange(self.n_boundary), g["boundary_rho"]
            if self._verlet:
                bd["prev_rho"] = g["boundary_prev_rho"]
        except KeyError as exc:
            raise DistributedError(f"the state does not fit this scene: missing key "
                                   f"{exc.args[0]!r}") from exc
        except (ValueError, TypeError, IndexError) as exc:
            raise DistributedError(f"the state does not fit this scene: {exc}") from exc
        return head, rec, bd

    def _check_indices(self, g: dict) -> None:
        """What Simulation.load_state and the core refuse, for a global state: its clock,
        and the indices the build follows (an out-of-range partner was an IndexError, a
        NaN time a run that never stepped)."""
        time, dt, step = float(g["time"]), float(g["dt"]), int(g["step"])
        if not (math.isfinite(time) and math.isfinite(dt) and dt > 0.0 and 0 <= step < 2**63):
            raise ValueError(f"time {time}, dt {dt} or step {step} is not a finite time, a "
                             f"finite step > 0 and a count in [0, 2**63)")
        nf, stride = self.n_fluid, int(g["stride"])
        gid = np.asarray(g["gid"], np.int64)
        if len(gid) and not (0 <= gid.min() and gid.max() < nf):
            raise ValueError("it holds fluid ids outside the scene's")
        material = np.asarray(g["pos"], np.float64).reshape(-1, 4)[:, 3]
        if not ((material >= 0) & (material < len(self.initial.materials))).all():
            raise ValueError("it holds a material that is not the scene's")
        for count, partner, width, hi in (
                ("conn_count", "conn_partner", stride, nf),
                ("bcount", "bpartner", MAX_BOUNDARY_CONNECTIONS if self._stick else 0,
                 self.n_boundary)):
            if not width or not len(gid):
                continue
            c = np.asarray(g[count], np.int64)
            if (c > width).any():
                raise ValueError(f"'{count}' holds counts above {width} slots")
            p = np.asarray(g[partner], np.int64).reshape(len(gid), width)[_slot_mask(c, width)]
            if p.size and not (0 <= p.min() and p.max() < hi):
                raise ValueError(f"'{partner}' holds ids outside 0..{hi - 1}")

    def _longest_global(self, g: dict) -> float:
        """Longest live connection (fluid or wall) of a global state (m)."""
        gid, pos = np.asarray(g["gid"]), np.asarray(g["pos"], np.float64)
        stride, out = int(g["stride"]), 0.0
        if stride and len(gid):
            j = _lookup(gid, np.asarray(g["conn_partner"], np.int64), -1)
            live = _slot_mask(g["conn_count"], stride) & (g["conn_rest"] >= 0) & (j >= 0)
            if live.any():
                d = np.linalg.norm(pos[:, None, :3] - pos[np.maximum(j, 0), :3], axis=2)
                out = max(out, float(d[live].max()))
        if self._stick and len(gid):
            live = _slot_mask(g["bcount"], MAX_BOUNDARY_CONNECTIONS)
            if live.any():
                walls = self._walls_at(float(g["time"]))[0]  # (before self.time is set)
                xb = walls.astype(np.float64)[np.asarray(g["bpartner"], np.int64)]
                d = np.linalg.norm(pos[:, None, :3] - xb, axis=2)
                out = max(out, float(d[live].max()))
        return out

    def _walls_now(self) -> tuple[np.ndarray, float]:
        """The walls' positions (M, 3) float32 at the run's time (the moving bodies' where
        their motion puts them, as the core does) and the fastest body particle's speed."""
        return self._walls_at(self.time)

    def _walls_at(self, t: float) -> tuple[np.ndarray, float]:
        """As _walls_now, at time t (cached for the last t)."""
        if self._walls_key != t:
            x, vmax = self._bpos, 0.0
            if len(self._moving):  # only the moving walls are placed (the others stay)
                m = self._moving
                xm, vm = _core().body_points(self._bpos[m], self._bbody[m], self._bodies, t)
                x = self._bpos.copy()
                x[m] = xm
                vmax = float(np.sqrt((np.asarray(vm, np.float64) ** 2).sum(axis=1).max()))
            self._walls_cache, self._walls_key = (x, vmax), t
        return self._walls_cache

    def halo_width(self) -> float:
        """W = 2h (interact) + max(2h, L) (correct: XSPH, connections) + 2 r_c (merging)
        + skin (one dp: a particle moves < 0.3 dp per step), with L the longest
        connection at the last exchange (capped at 8h)."""
        two_h = 2.0 * self.initial.h
        vmax = max(self._vmax, self._walls_now()[1])  # a body may have just started
        if self._verlet:  # one sweep (no XSPH, connections or merging): neighbours only
            return two_h + max(self.initial.dp, 2.0 * vmax * self.dt)
        longest = min(self._longest, self._longest_cap())
        merge = 2.0 * self._conn_radius if self._merging else 0.0
        # Skin: what a particle can move in the step (twice the fastest, at least dp).
        skin = max(self.initial.dp, 2.0 * vmax * self.dt)
        return two_h + max(two_h, longest) + merge + skin

    def _longest_cap(self) -> float:
        """Connections longer than this (8h) do not widen the halo; they are counted in
        connection_stats()["connections_beyond_halo"]."""
        return 8.0 * self.initial.h

    def _cuts(self, hist: np.ndarray) -> np.ndarray:
        """K-1 slab cuts along the axis so that each slab holds about N/K fluid particles."""
        k = self.ranks.size
        lo, hi = float(self._box[0][self._axis]), float(self._box[1][self._axis])
        edges = lo + (hi - lo) * np.arange(HISTOGRAM_BINS + 1) / HISTOGRAM_BINS
        cum = np.concatenate([[0], np.cumsum(hist)])
        if cum[-1] == 0:
            return lo + (hi - lo) * np.arange(1, k) / k
        return edges[np.searchsorted(cum, cum[-1] * np.arange(1, k) / k, side="left")]

    def _owned_records(self) -> tuple[np.ndarray, np.ndarray]:
        """This rank's owned fluid (global ids, connection rows by global id) and the
        densities of the walls it owns, from the local solver after its step."""
        st = self._solver.save_state()
        nfl, n_own = self._nf_local, self._n_own
        at = np.empty(len(st["ids"]), np.int64)
        at[np.asarray(st["ids"], np.int64)] = np.arange(len(st["ids"]))
        rec = np.zeros(n_own, self._dtype)
        rec["gid"] = self._gid[:n_own]
        rec["pos"] = st["pos"][at[:n_own]]
        rec["velrho"] = st["velrho"][at[:n_own]]
        if self._verlet:
            rec["prev"] = st["prev"][at[:n_own]]
        rec["count"] = np.asarray(st["conn_count"])[:n_own] if self._stride else 0
        if self._stride:
            lp = np.asarray(st["conn_partner"], np.int64).reshape(nfl, self._stride)[:n_own]
            # Slots whose partner was absent here kept the dummy: their global id comes back
            # from the pre-step row (a stage changes a slot in place, never its partner,
            # except a merge, which writes a present particle).
            g = np.where(lp == self._dummy, self._pre_partner, self._gid_ext[lp])
            rec["partner"] = g.astype(np.uint32)
            rec["rest"] = np.asarray(st["conn_rest"]).reshape(nfl, self._stride)[:n_own]
        if self._stick:
            k = MAX_BOUNDARY_CONNECTIONS
            bc = np.asarray(st["bcount"])[:n_own]
            lb = np.asarray(st["bpartner"], np.int64).reshape(nfl, k)[:n_own] - nfl
            lb = np.clip(lb, 0, len(self._bgid_ext) - 1)
            g = np.where(lb == len(self._bgid_ext) - 1, self._pre_bpartner, self._bgid_ext[lb])
            rec["bpartner"] = np.where(_slot_mask(bc, k), g, 0).astype(np.uint32)
            brest = np.asarray(st["brest"]).reshape(nfl, k)[:n_own]
            bbest = np.asarray(st["bbest"])[:n_own]
            kept = self._pre_bmissing & (bbest == self._pre_bbest)[:, None]
            rec["brest"] = np.where(kept, self._pre_brest, brest)
            rec["bcount"], rec["bbest"] = bc, bbest
        own_b = np.nonzero(self._bown)[0]
        bd = np.zeros(len(own_b), self._bdtype)
        bd["bid"] = self._bgid[own_b]
        bd["rho"] = st["velrho"][at[nfl + own_b], 3]
        if self._verlet:
            bd["prev_rho"] = st["prev"][at[nfl + own_b], 3]
        return rec, bd

    def _exchange(self, rec: np.ndarray, bd: np.ndarray) -> None:
        """Drops fluid that left the box, places the cuts, sends every particle to its
        owner and to the ranks that need it as a ghost, and builds the local solver."""
        t0 = time.perf_counter()
        ranks, axis = self.ranks, self._axis
        lo32, hi32 = self._box
        p = rec["pos"][:, :3]
        inside = np.all((p >= lo32) & (p <= hi32), axis=1)  # as the core: NaN is outside
        # Non-finite fluid leaves the run too, but it is a blow-up: health() reports it.
        blown = rec["gid"][~(inside | np.isfinite(p).all(axis=1)
                             & np.isfinite(rec["velrho"][:, :3]).all(axis=1))]
        gone, rec = rec["gid"][~inside], rec[inside]
        x = rec["pos"][:, axis].astype(np.float64)
        a_lo, a_hi = float(lo32[axis]), float(hi32[axis])
        scale = HISTOGRAM_BINS / max(a_hi - a_lo, 1e-30)
        bins = np.clip(((x - a_lo) * scale).astype(np.int64), 0, HISTOGRAM_BINS - 1)
        tally = np.concatenate([np.bincount(bins, minlength=HISTOGRAM_BINS), [len(gone)]])
        tally = ranks.allreduce(tally.astype(np.int64), "sum")
        self._n_active = int(tally[:-1].sum())
        cuts = self._cuts(tally[:-1])
        w = self.halo_width()
        lo = np.concatenate([[-np.inf], cuts])
        hi = np.concatenate([cuts, [np.inf]])
        owner = np.searchsorted(cuts, x, side="right")

        def near(values: np.ndarray, r: int) -> np.ndarray:
            return (values >= lo[r] - w) & (values < hi[r] + w)

        parts, counts = [], np.zeros(ranks.size, np.int64)
        for r in range(ranks.size):
            sel = near(x, r)
            part = rec[sel]
            part["own"] = owner[sel] == r
            parts.append(part)
            counts[r] = len(part)
        send = np.concatenate(parts) if parts else rec[:0]
        recv = ranks.alltoallv(send, counts)
        wall_x = self._walls_now()[0][:, axis].astype(np.float64)
        bx = wall_x[bd["bid"]]
        bparts = [bd[near(bx, r)] for r in range(ranks.size)]
        bsend = np.concatenate(bparts)
        brecv = ranks.alltoallv(bsend, np.array([len(b) for b in bparts]))
        if int(tally[-1]):
            every = ranks.allgather((gone, blown))
            self._removed[np.concatenate([g for g, _ in every])] = True
            blown = np.concatenate([b for _, b in every])
            if len(blown):
                self._blown = int(min(blown.min(), self._blown if self._blown >= 0 else 2**62))
        t1 = time.perf_counter()
        self.timings["exchange_bytes"] += int(send.nbytes + bsend.nbytes)

        me = ranks.rank
        own = recv[recv["own"] == 1]
        ghost = recv[recv["own"] == 0]
        own = own[np.argsort(own["gid"], kind="stable")]
        ghost = ghost[np.argsort(ghost["gid"], kind="stable")]
        self._build(own, ghost, brecv, near(wall_x, me),
                    np.searchsorted(cuts, wall_x, side="right") == me, (lo[me] - w, hi[me] + w))
        self.timings["exchange_s"] += t1 - t0
        self.timings["build_s"] += time.perf_counter() - t1

    def _build(self, own: np.ndarray, ghost: np.ndarray, bd: np.ndarray, bnear: np.ndarray,
               bown: np.ndarray, span: tuple[float, float]) -> None:
        """The rank-local solver: owned fluid (local ids [0, n_own)), ghosts, one dummy
        fluid particle, the walls within the halo (and a dummy wall with stick)."""
        n_own = len(own)
        fl = np.concatenate([own, ghost])
        nfl = len(fl) + 1
        dummy = nfl - 1
        self._n_own, self._nf_local, self._dummy = n_own, nfl, dummy
        self._gid = fl["gid"].astype(np.int64)
        self._gid_ext = np.concatenate([self._gid, [-1]])
        pos = np.concatenate([fl["pos"], [[*self._far, 0.0]]]).astype(np.float32)
        velrho = np.concatenate([fl["velrho"], [[0.0, 0.0, 0.0, self.initial.rho0]]])
        velrho = velrho.astype(np.float32)
        # Walls: those within the halo, by boundary index, with their owners' densities.
        bsel = np.nonzero(bnear)[0]
        self._bgid = bsel
        self._bown = bown[bsel]
        brho = np.full(len(bsel), np.nan, np.float32)
        at = np.searchsorted(bsel, bd["bid"])
        if len(bd) != len(bsel) or (len(bsel) and not np.array_equal(bsel[at], bd["bid"])):
            raise DistributedError("wall densities were lost in the exchange (a bug)")
        brho[at] = bd["rho"]
        if self._verlet:
            bprev = np.full(len(bsel), np.nan, np.float32)
            bprev[at] = bd["prev_rho"]
        # The local solver takes the walls' t = 0 positions and places its moving bodies'
        # at its start time; the longest wall connection is measured where they are now.
        bpos, bnow = self._bpos[bsel], self._walls_now()[0][bsel]
        bbody = self._bbody[bsel]
        if self._stick:  # the dummy wall, last, stands for walls beyond the halo
            bpos = np.vstack([bpos, self._far[None, :]])
            bnow = np.vstack([bnow, self._far[None, :]])
            bbody = np.concatenate([bbody, [0]]).astype(np.int32)
            brho = np.concatenate([brho, [self.initial.rho0]]).astype(np.float32)
        self._bgid_ext = np.concatenate([bsel, [-1]]) if self._stick else bsel

        # Connection rows by local id; partners absent here point at the dummy.
        stride = self._stride
        if stride:
            gp = fl["partner"].astype(np.int64)
            # A dense map global id -> local id (dummy elsewhere), reset after use.
            self._to_local[self._gid] = np.arange(len(fl), dtype=np.int32)
            lp = self._to_local[gp].astype(np.int64)
            self._to_local[self._gid] = -1
            lp[(lp < 0) | ~_slot_mask(fl["count"], stride)] = dummy
            partner = np.vstack([lp, np.full((1, stride), dummy)]).astype(np.uint32)
            rest = np.vstack([fl["rest"], np.zeros((1, stride), np.float32)])
            self._pre_partner = gp[:n_own]
        else:
            lp = np.zeros((len(fl), 0), np.int64)
            partner, rest = np.zeros((nfl, 0), np.uint32), np.zeros((nfl, 0), np.float32)
        count = np.concatenate([fl["count"], [0]]).astype(np.uint8)

        # Longest live connection of the owned particles and those reaching beyond the halo.
        longest, beyond = 0.0, 0
        if stride and n_own:
            live = _slot_mask(count[:n_own], stride) & (rest[:n_own] >= 0)
            present = lp[:n_own] != dummy
            longest, too_long = _longest(pos[:n_own, :3], pos[:, :3], lp[:n_own],
                                         live & present, self._longest_cap())
            beyond += too_long  # partner present, but its v* may lack part of its neighbours
            missing = live & ~present
            if missing.any():
                beyond += int((~self._removed[self._pre_partner[missing]]).sum())
        blocal = None
        if self._stick:
            k = MAX_BOUNDARY_CONNECTIONS
            gb = fl["bpartner"][:n_own].astype(np.int64)
            used = _slot_mask(own["bcount"], k)
            lb = _lookup(bsel, gb, len(bsel))
            longest = max(longest, _longest(pos[:n_own, :3], bnow, np.minimum(lb, len(bnow) - 1),
                                            used & (lb < len(bsel)))[0])
            missing_wall = used & (lb == len(bsel))
            beyond += int(missing_wall.sum())
            self._pre_bpartner = gb
            # A wall beyond the halo: the slot points at the dummy wall with an endless rest
            # length for this step (a connection pulls only when stretched), and gets its
            # rest length back afterwards unless the row was rebuilt in the step.
            self._pre_bmissing, self._pre_brest = missing_wall, own["brest"].copy()
            self._pre_bbest = own["bbest"].copy()
            blocal = lb + nfl
        self._longest_local, self._beyond_local = longest, beyond
        # The skin covers what the fluid and the bodies can move in a step.
        v_own = fl["velrho"][:n_own, :3].astype(np.float64)
        fastest = float(np.sqrt((v_own ** 2).sum(axis=1).max())) if n_own else 0.0
        self._vmax_local = max(fastest, self._walls_now()[1])
        self._gather_key = None  # a new local set: gathered frames are stale

        verlet = {}
        if self._verlet:  # the previous step by local id (walls after the fluid), the step count
            prev = np.zeros((nfl + len(bpos), 4), np.float32)
            prev[:len(fl)] = fl["prev"]
            prev[dummy] = velrho[dummy]
            prev[nfl:, 3] = np.maximum(bprev, self.initial.rho0)  # as the walls' rho
            verlet = dict(prev=prev, step=self.step_count)
        g_lo, g_hi = self._grid_box
        grid_lo, grid_hi = g_lo.astype(np.float64).copy(), g_hi.astype(np.float64).copy()
        grid_lo[self._axis] = min(max(grid_lo[self._axis], span[0]), grid_hi[self._axis])
        grid_hi[self._axis] = max(min(grid_hi[self._axis], span[1]), grid_lo[self._axis])
        base = dict(self._base)
        if self._bodies:  # the local walls' bodies
            base["boundary_body"] = np.ascontiguousarray(bbody, np.int32)
        try:
            solver = _core().Solver(
                fluid_pos=np.ascontiguousarray(pos[:, :3]),
                fluid_vel=np.ascontiguousarray(velrho[:, :3]),
                fluid_rho=np.ascontiguousarray(velrho[:, 3]),
                fluid_material=np.ascontiguousarray(pos[:, 3].astype(np.int32)),
                boundary_pos=np.ascontiguousarray(bpos, np.float32).reshape(-1, 3),
                boundary_rho=np.ascontiguousarray(brho, np.float32), **base,
                local=dict(n_owned=n_own, time=self.time, grid_min=[float(v) for v in grid_lo],
                           grid_max=[float(v) for v in grid_hi], conn_stride=stride,
                           conn_partner=np.ascontiguousarray(partner.reshape(-1)),
                           conn_rest=np.ascontiguousarray(rest.reshape(-1), np.float32),
                           conn_count=count, **verlet))
        except ValueError as exc:
            raise VesphError(f"{self.scene.source}: {exc}") from exc
        except RuntimeError as exc:
            raise BackendError(str(exc)) from exc
        if self._stick:  # wall connections go in through the backend state
            st = dict(solver.save_state())
            k = MAX_BOUNDARY_CONNECTIONS
            bp = np.zeros((nfl, k), np.uint32)
            bp[:n_own] = np.where(_slot_mask(own["bcount"], k), blocal, nfl)
            br = np.zeros((nfl, k), np.float32)
            br[:n_own] = np.where(self._pre_bmissing, np.float32(3.0e38), own["brest"])
            bc = np.zeros(nfl, np.uint8)
            bc[:n_own] = own["bcount"]
            bb = np.zeros(nfl, np.uint16)
            bb[:n_own] = own["bbest"]
            st.update(bpartner=bp.reshape(-1), brest=br.reshape(-1), bcount=bc, bbest=bb)
            solver.load_state(st)
        self._solver = solver
        self._snap, self._snap_step = None, -1
        self._stale = False
        prev = getattr(self, "_owned_before", None)
        if prev is not None:  # particles that came from another rank this exchange
            self.timings["migrated"] += int(n_own - np.isin(self._gid[:n_own], prev).sum())
        self._owned_before = self._gid[:n_own]
        self.timings["owned"] += n_own
        self.timings["ghosts"] += len(ghost)

    def step(self, n: int = 1) -> None:
        """Advance exactly n steps (collective)."""
        for _ in range(step_count_argument(n)):
            self._step_once()

    def advance_to(self, t: float, max_steps: int = 2**62) -> None:
        """Step until the simulated time reaches t (the last step ends at or just past t)."""
        t, max_steps = advance_to_arguments(t, max_steps)
        done = 0
        while self.time < t and done < max_steps:
            self._step_once()
            done += 1

    def _sync(self) -> None:
        """The exchange a step leaves for the next one, now (collective): it drops the fluid
        that left the box, so frames and `fluid_count` agree from the step that moved it
        out, as a single run's do. The next step then starts without one."""
        if self._stale:
            self._exchange(*self._owned_records())

    def _step_once(self) -> None:
        self._sync()
        t0 = time.perf_counter()
        self._solver.set_time_step(self.dt)
        try:
            self._solver.advance(math.inf, 1)
        except RuntimeError as exc:
            raise BackendError(str(exc)) from exc
        t1 = time.perf_counter()
        # The next step: the smallest of the ranks' CFL bounds (ghosts bound none).
        v = np.array([-float(self._solver.state()["dt"]), self._longest_local, self._vmax_local])
        v = self.ranks.allreduce(v, "max")
        self.time += self.dt
        self.step_count += 1
        self.dt, self._longest, self._vmax = -float(v[0]), float(v[1]), float(v[2])
        self._stale = True
        self.timings["steps"] += 1
        self.timings["step_s"] += t1 - t0
        self.timings["exchange_s"] += time.perf_counter() - t1

    # --- state --------------------------------------------------------------------------
    @property
    def backend(self) -> str:
        return self._solver.backend

    @property
    def device(self) -> str:
        return f"{self.ranks.size} rank{'s' if self.ranks.size > 1 else ''} x {self._solver.device}"

    @property
    def fluid_count(self) -> int:
        """Fluid particles still in the run (all ranks), as of the last exchange: a frame's
        gather, `health` and `connection_stats` bring it up to date (they are collective)."""
        return self._n_active

    @property
    def initial_fluid_count(self) -> int:
        return self.n_fluid

    @property
    def removed_count(self) -> int:
        return self.n_fluid - self._n_active

    @property
    def boundary_count(self) -> int:
        return self.n_boundary

    @property
    def bytes_allocated(self) -> int:
        """This rank's backend memory (bytes)."""
        return int(self._solver.bytes_allocated)

    def save_state(self) -> dict | None:
        """The global state by particle id (collective; the dict on rank 0, None elsewhere):
        what `load_state` and `DistributedSimulation(state=...)` start from on any number
        of ranks."""
        rec, bd = self._owned_records()
        rec, bd = self.ranks.gatherv(rec), self.ranks.gatherv(bd)
        if self.ranks.rank != 0:
            return None
        rec = rec[np.argsort(rec["gid"], kind="stable")]
        rho = np.zeros(self.n_boundary, np.float32)
        rho[bd["bid"]] = bd["rho"]
        k = MAX_BOUNDARY_CONNECTIONS
        g = {"time": self.time, "dt": self.dt, "step": self.step_count, "n_fluid": self.n_fluid,
             "stride": self._stride, "stick": self._stick, "gid": rec["gid"].copy(),
             "pos": rec["pos"].copy(), "velrho": rec["velrho"].copy(),
             "conn_count": rec["count"].copy(), "boundary_rho": rho,
             "removed": self._removed.copy()}
        if self._verlet:
            g["prev"] = rec["prev"].copy()
            g["boundary_prev_rho"] = np.zeros(self.n_boundary, np.float32)
            g["boundary_prev_rho"][bd["bid"]] = bd["prev_rho"]
        for key, field, shape, dt in (("conn_partner", "partner", self._stride, np.uint32),
                                      ("conn_rest", "rest", self._stride, np.float32),
                                      ("bpartner", "bpartner", k, np.uint32),
                                      ("brest", "brest", k, np.float32)):
            g[key] = rec[field].copy() if field in rec.dtype.names else np.zeros(
                (len(rec), shape), dt)
        for key, dt in (("bcount", np.uint8), ("bbest", np.uint16)):
            g[key] = rec[key].copy() if key in rec.dtype.names else np.zeros(len(rec), dt)
        return g

    def load_state(self, state: dict | None) -> None:
        """Continues from a global state by id or a single-rank state (rank 0's argument;
        the others pass anything)."""
        self._start_from(state)

    def _local(self) -> dict:
        self._sync()
        if self._snap is None or self._snap_step != self.step_count:
            s = self._solver.snapshot()
            n = self._n_own
            self._snap = {k: np.asarray(s[k])[:n] for k in
                          ("position", "velocity", "density", "pressure")}
            self._snap_step = self.step_count
        return self._snap

    def _gathered(self) -> np.ndarray:
        """The owned particles of every rank on rank 0, by id (cached for the step)."""
        key = ("gather", self.step_count)
        if getattr(self, "_gather_key", None) != key:
            s = self._local()
            rec = np.zeros(self._n_own, _FRAME_DTYPE)
            rec["gid"] = self._gid[:self._n_own]
            rec["x"], rec["v"] = s["position"], s["velocity"]
            rec["rho"], rec["p"] = s["density"], s["pressure"]
            out = self.ranks.gatherv(rec)
            if out is None:
                out = np.zeros(0, _FRAME_DTYPE)
            self._gather = out[np.argsort(out["gid"], kind="stable")]
            self._gather_key = key
        return self._gather

    def positions(self) -> np.ndarray:
        """Fluid positions (N, 3) float32 (m), by particle id, on rank 0."""
        return np.ascontiguousarray(self._gathered()["x"])

    def velocities(self) -> np.ndarray:
        return np.ascontiguousarray(self._gathered()["v"])

    def densities(self) -> np.ndarray:
        return np.ascontiguousarray(self._gathered()["rho"])

    def pressures(self) -> np.ndarray:
        return np.ascontiguousarray(self._gathered()["p"])

    def ids(self) -> np.ndarray:
        """Ids (N,) int32 of the particles the other accessors return, on rank 0."""
        return self._gathered()["gid"].astype(np.int32)

    def boundary_positions(self) -> np.ndarray:
        """The boundary particles where they are now (a moving obstacle's move), by index."""
        return self._walls_now()[0].copy()

    def boundary_bodies(self) -> np.ndarray:
        """Each boundary particle's body (M,) int32: 0 fixed, k the k-th moving obstacle."""
        return self._bbody.copy()

    def boundary_pressures(self) -> np.ndarray:
        """Boundary particle pressures (M,) float32 (Pa), by boundary index, on rank 0
        (collective; empty elsewhere): each wall's from the rank that owns it, whose halo
        holds all the fluid within 2h of it."""
        self._sync()
        own_b = np.nonzero(self._bown)[0]
        rec = np.zeros(len(own_b), [("bid", np.int64), ("p", np.float32)])
        rec["bid"] = self._bgid[own_b]
        # The local solver's walls follow its fluid (dummy included), in bsel order.
        rec["p"] = np.asarray(self._solver.snapshot()["pressure"])[self._nf_local + own_b]
        out = self.ranks.gatherv(rec)
        if out is None:
            return np.zeros(0, np.float32)
        if len(out) != self.n_boundary or not np.array_equal(np.sort(out["bid"]),
                                                             np.arange(self.n_boundary)):
            raise DistributedError("a wall is owned by no rank or by two (a bug)")
        p = np.empty(self.n_boundary, np.float32)
        p[out["bid"]] = out["p"]
        return p

    def health(self, speed_limit: float | None = None) -> str | None:
        """As `Simulation.health`, over every rank (the same answer on every rank)."""
        limit, named = speed_limit_argument(speed_limit, self.initial.c0)
        if (problem := time_step_collapse(self.initial, self.dt)) is not None:
            return problem  # dt is the ranks' common step
        s = self._local()
        gid = self._gid[:self._n_own]
        x, v = s["position"], s["velocity"]
        bad = ~(np.isfinite(x).all(axis=1) & np.isfinite(v).all(axis=1))
        speed = np.where(bad, 0.0, np.linalg.norm(v.astype(np.float64), axis=1))  # no overflow
        fastest = int(np.argmax(speed)) if len(speed) else -1
        mine = (int(gid[bad].min()) if bad.any() else None,
                float(speed[fastest]) if fastest >= 0 else 0.0,
                int(gid[fastest]) if fastest >= 0 else -1)
        every = self.ranks.allgather(mine)
        # A one-rank run keeps reporting a NaN particle after its sort took it out.
        bad_ids = [b for b, _, _ in every if b is not None] + [self._blown] * (self._blown >= 0)
        if bad_ids:
            return f"particle {min(bad_ids)} has a non-finite position or velocity"
        top = max(sp for _, sp, _ in every)
        if top > limit:
            return too_fast(min(i for _, sp, i in every if sp == top), top, limit, named)
        return None

    def connection_stats(self) -> dict:
        """Connections in use over every rank, plus those longer than the halo reaches."""
        self._sync()
        rec, _ = self._owned_records()
        fluid = 0
        if self._stride and len(rec):
            live = _slot_mask(rec["count"], self._stride) & (rec["rest"] >= 0)
            fluid = int((live & ~self._removed[rec["partner"].astype(np.int64)]).sum())
        bconn = int(rec["bcount"].sum()) if self._stick else 0
        stuck = int((rec["bcount"] > 0).sum()) if self._stick else 0
        tot = self.ranks.allreduce(np.array([fluid, bconn, stuck, self._beyond_local],
                                            np.int64), "sum")
        return {"fluid_connections": int(tot[0]), "boundary_connections": int(tot[1]),
                "stuck_particles": int(tot[2]), "connections_per_particle": self._stride,
                "connections_beyond_halo": int(tot[3])}

    def decomposition_stats(self) -> dict:
        """Ranks, halo width, ghosts per owned particle, migrations, and the cost per step
        averaged over the ranks: exchange (packing, MPI, allreduce of dt), build (the local
        solver and its connection rows) and the step itself."""
        t = self.timings
        steps = max(t["steps"], 1)
        v = self.ranks.allreduce(np.array([t["exchange_s"], t["build_s"], t["step_s"],
                                           t["ghosts"], t["owned"], t["exchange_bytes"],
                                           t["migrated"]], np.float64), "sum")
        k = self.ranks.size
        return {"ranks": k, "axis": "xyz"[self._axis], "halo_width": self.halo_width(),
                "ghosts_per_owned": float(v[3] / max(v[4], 1)),
                "exchange_ms_per_step": 1e3 * v[0] / k / steps,
                "build_ms_per_step": 1e3 * v[1] / k / steps,
                "step_ms_per_step": 1e3 * v[2] / k / steps,
                "exchange_bytes_per_step": float(v[5] / steps),
                "migrated_per_step": float(v[6] / steps)}

    def __repr__(self) -> str:
        return (f"DistributedSimulation({self.scene.name!r}, ranks={self.ranks.size}, "
                f"backend={self.backend!r}, fluid={self.fluid_count}, t={self.time:.4g})")
