"""Extremal dynamics of docs/model.md#dynamics: the growth interface, ``log y``, breaking, stopping.

A :class:`Simulation` is one realization: a lattice, its thresholds, the set of broken
bonds and an elastic solver. ``step()`` breaks the interface bond with the smallest
``log y = log x - (eta/2) log V``; ``break_bond(b)`` breaks any given interface bond (the
hook a learned policy uses). Nothing here knows about reinforcement learning.

The choice is made in the model's own units, so that rescaling ``alpha`` (with ``beta``),
``strain`` or ``x_sup`` cannot change it: with ``v = V / (alpha strain^2)`` and
``x = x_sup z^(1/a)``, ``a log y = log z - (a eta / 2) log v + const``, so the extremal bond
minimises the key ``log z - (a eta / 2) log v`` (which also makes ``(a, eta)`` enter only
through ``a * eta``), and ``v`` counts as zero below ``unit_floor = 1e-24 max(1,
beta/alpha)``. The choice is certified: the solver bounds the error ``e`` of ``sqrt(v)``
(:meth:`~qbm_env.elastic.base.ElasticSolver.energy_error`); the bond chosen must be loaded
for every ``v`` within the bound, and its largest possible key must lie below the smallest
possible key of every other bond. Where that fails, double precision has not decided, and
the choice goes to the referee (:mod:`qbm_env.elastic.referee`: the current cracked
lattice solved again with extended-precision refinement), which does not depend on the
solver, so every exact solver makes the same choice. ``n_referred`` counts those states.

The thermal rule (``config.temperature = T > 0``, docs/model.md#the-stochastic-relative)
breaks instead a random interface bond, ``b`` with probability proportional to
``exp(-log y_b / T)``, from the same energies and zero floor. In the model's units
``log y_b - log y_min = (key_b - key_min) / a``, so the weights are
``exp(-(key_b - key_min) / (a T))`` (:func:`thermal_probabilities`): relative to the
smallest ``log y``, so that nothing overflows, and unchanged by the rescalings above. The
draws come from their own generator, derived from the realization's seed
(:func:`thermal_generator`) and independent of the disorder's; ``T = 0`` draws nothing and
is the extremal rule exactly.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from qbm_env.config import QBMConfig, QBMConfigError
from qbm_env.disorder import check_z, draw_z, log_threshold
from qbm_env.elastic import ElasticSolver, make_solver
from qbm_env.elastic.direct import load_bearing_bonds
from qbm_env.elastic.referee import EXTENDED, refined_energy
from qbm_env.lattice import Lattice, build_lattice

STOP_REASONS = ("disconnected", "unloaded", "max_steps")
THERMAL_SPAWN_KEY = (0,)
"""``spawn_key`` of the thermal rule's seed sequence: the first child of the realization's seed."""


class InvalidBondError(ValueError):
    """A bond that is not on the growth interface was asked to break."""


@dataclass
class History:
    """What every step recorded (one entry per break after the seed bond).

    ``energy`` is the elastic energy of the state in which the bond was chosen, NaN when
    ``eta = 0`` (no elastic solve is made then).
    """

    broken: list[int] = field(default_factory=list)
    logy_min: list[float] = field(default_factory=list)
    energy: list[float] = field(default_factory=list)
    interface_size: list[int] = field(default_factory=list)


class Simulation:
    """One realization of the quenched Born model.

    Parameters
    ----------
    config : QBMConfig
        Geometry, elasticity, disorder and dynamics parameters.
    seed : int, optional
        Seed of ``numpy.random.default_rng``; ``z = 1 - rng.random(n_bonds)`` is drawn first.
    z : array_like, optional
        Explicit uniform variates in ``(0, 1]``, one per bond in canonical order (instead of
        ``seed``).
    rng : numpy.random.Generator, optional
        A generator to draw ``z`` from (the env passes its own ``np_random``).
    solver : ElasticSolver, optional
        A solver instance to use instead of ``config.solver``.
    track_interface_history : bool
        Keep, per bond, whether it was on the interface at some step where a bond was
        chosen (needed by the acceptance profile).
    thermal_rng : numpy.random.Generator, optional
        The generator of the thermal rule's draws (``config.temperature > 0``); default
        :func:`thermal_generator` of ``seed``, or a child spawned from ``rng``. Needed with
        an explicit ``z`` and ``T > 0``.
    """

    def __init__(
        self,
        config: QBMConfig,
        seed: int | None = None,
        z: np.ndarray | None = None,
        rng: np.random.Generator | None = None,
        solver: ElasticSolver | None = None,
        track_interface_history: bool = True,
        thermal_rng: np.random.Generator | None = None,
    ) -> None:
        if not isinstance(config, QBMConfig):
            raise QBMConfigError(f"config={config!r}: expected a QBMConfig")
        given = [name for name, v in (("seed", seed), ("z", z), ("rng", rng)) if v is not None]
        if len(given) != 1:
            raise QBMConfigError(
                f"give exactly one of seed, z or rng to make a realization (got {given or 'none'})"
            )
        self.config = config
        self.lattice: Lattice = build_lattice(config.width, config.height, config.boundary)
        n_b = self.lattice.n_bonds
        self.seed = seed
        if z is not None:
            self.z = check_z(z, n_b)
        else:
            self.z = draw_z(rng if rng is not None else seed, n_b)  # type: ignore[arg-type]
        self.log_x = log_threshold(self.z, config.a, config.x_sup)
        self._log_z = np.log(self.z)  # the scale-free threshold term of the key
        self._field = 0.5 * config.a * config.eta  # key = log z - field * log v
        self.thermal_rng: np.random.Generator | None = None
        if config.temperature > 0:
            if thermal_rng is not None:
                self.thermal_rng = thermal_rng
            elif seed is not None:
                self.thermal_rng = thermal_generator(seed)
            elif rng is not None:
                self.thermal_rng = rng.spawn(1)[0]
            else:
                raise QBMConfigError(
                    f"temperature={config.temperature:g}: the thermal rule draws its choices "
                    "from a generator; with an explicit z give thermal_rng too"
                )
        self._key_cache: np.ndarray | None = None  # keys of the interface (thermal rule only)
        self.n_referred = 0  # states whose choice double precision could not certify
        # eta = 0 is invasion percolation: the field plays no part, so no solver at all.
        self.solver: ElasticSolver | None
        if config.eta == 0:
            self.solver = None
        else:
            self.solver = solver if solver is not None else make_solver(self.lattice, config)
        self.broken = np.zeros(n_b, dtype=bool)
        self.on_interface = np.zeros(n_b, dtype=bool)
        self.ever_on_interface = np.zeros(n_b, dtype=bool) if track_interface_history else None
        self.order: list[int] = []
        self.history = History()
        self.stop_reason: str | None = None
        self._dual = _DualCut(self.lattice)
        self._pending: np.ndarray = np.zeros(0, dtype=np.int64)
        self._interface_cache: np.ndarray | None = None
        self._logy_cache: np.ndarray | None = None
        self._extremal: int = -1
        self._energy_cache: float | None = None
        self._break(self.lattice.seed_bond)
        self._check_stop()

    # ----------------------------------------------------------------- state queries
    @property
    def done(self) -> bool:
        """True once the run has stopped (``stop_reason`` says why)."""
        return self.stop_reason is not None

    @property
    def n_broken(self) -> int:
        """Broken bonds so far, the seed bond included."""
        return len(self.order)

    @property
    def n_steps(self) -> int:
        """Breaks made by the dynamics (the seed bond excluded)."""
        return len(self.order) - 1

    @property
    def interface(self) -> np.ndarray:
        """Interface bond indices, increasing."""
        if self._interface_cache is None:
            self._interface_cache = self.on_interface.nonzero()[0]
        return self._interface_cache

    def bond_energy(self, bonds: np.ndarray | None = None) -> np.ndarray:
        """Elastic energy ``V`` of the given bonds (default: the interface) in equilibrium."""
        bonds = self.interface if bonds is None else np.asarray(bonds, dtype=np.int64)
        if self.solver is None:
            raise RuntimeError("eta = 0 makes no elastic solve; bond energies are not computed")
        return self.solver.bond_energy(bonds)

    def log_threshold(self, bonds: np.ndarray | None = None) -> np.ndarray:
        """``log x`` of the given bonds (default: the interface)."""
        return self.log_x[self.interface if bonds is None else bonds]

    def log_y(self) -> np.ndarray:
        """``log y = log x - (eta/2) log V`` of every interface bond; ``+inf`` where V = 0.

        Physical units; ``V`` counts as zero where the (certified) choice counts it zero.
        """
        if self._logy_cache is None:
            self._choose()
        assert self._logy_cache is not None
        return self._logy_cache

    def extremal_bond(self) -> int:
        """The interface bond with the smallest ``log y`` (ties: lowest index); -1 if none.

        Certified against round-off (module docstring); -1 when every interface bond is
        stress-free.
        """
        if self._logy_cache is None:
            self._choose()
        return self._extremal

    def elastic_energy(self) -> float:
        """Total elastic energy of the current equilibrium (NaN when ``eta = 0``).

        Computed once per state, by the break that made it (unless that break stopped the
        run): the next break records it, and an env reads it for its reward in between.
        """
        if self.solver is None:
            return float("nan")
        if self._energy_cache is None:
            self._energy_cache = float(self.solver.elastic_energy())
        return self._energy_cache

    # ----------------------------------------------------------------- dynamics
    def step(self) -> int:
        """Break the extremal bond and return it."""
        return self.break_bond(None)

    def break_bond(self, bond: int | None) -> int:
        """Break ``bond`` (an interface bond) or, with ``None``, the extremal one.

        Records the step, then checks the stop conditions of docs/model.md#stop-reasons in the order
        ``disconnected``, ``unloaded`` (no interface bond with finite ``y``; this solves the
        equilibrium that the next step needs anyway), ``max_steps``; a run that goes on
        also gets the new state's elastic energy (recorded by the next step). Returns the
        bond broken.

        Raises
        ------
        InvalidBondError
            If the run has stopped, or ``bond`` is not on the interface.
        """
        if self.done:
            raise InvalidBondError(f"the run has stopped ({self.stop_reason}); reset it first")
        if bond is not None and (
            isinstance(bond, bool | np.bool_) or not isinstance(bond, int | np.integer)
        ):
            raise InvalidBondError(
                f"bond={bond!r}: the bond to break must be an integer bond index "
                "(or None for the extremal bond)"
            )
        if bond is not None and not (0 <= bond < self.lattice.n_bonds):
            raise InvalidBondError(
                f"bond={bond}: bond indices run from 0 to {self.lattice.n_bonds - 1}"
            )
        if bond is not None and not self.on_interface[int(bond)]:
            raise InvalidBondError(f"bond {bond} is not on the growth interface")
        logy = self.log_y()
        if bond is None:
            bond = self.extremal_bond() if self.thermal_rng is None else self._thermal_bond()
        self.history.logy_min.append(float(logy.min()))
        self.history.energy.append(self.elastic_energy())
        self.history.interface_size.append(int(len(logy)))
        if self.ever_on_interface is not None:
            # bonds leave the interface only by breaking, so the bonds that joined it since
            # the last choice are exactly the ones not yet marked
            self.ever_on_interface[self._pending] = True
        self._pending = np.zeros(0, dtype=np.int64)
        self._break(int(bond))
        self.history.broken.append(int(bond))
        self._check_stop()
        if not self.done and self.solver is not None:
            self.elastic_energy()  # the new state's energy, which the next step records
        return int(bond)

    def run(self, progress: Callable[[Simulation], None] | None = None) -> Simulation:
        """Step until the run stops; ``progress(sim)`` is called after every step."""
        while not self.done:
            self.step()
            if progress is not None:
                progress(self)
        return self

    def thermal_probabilities(self) -> np.ndarray:
        """Probabilities of the thermal rule over :attr:`interface` (``temperature > 0``).

        ``exp(-log y_b / T)`` normalised, computed relative to the smallest ``log y``; 0 for
        a stress-free bond.
        """
        if self.thermal_rng is None:
            raise RuntimeError("temperature = 0: the extremal rule has no probabilities")
        if self._logy_cache is None:
            self._choose()
        assert self._key_cache is not None
        return thermal_probabilities(self._key_cache, self.config.a * self.config.temperature)

    # ----------------------------------------------------------------- internals
    def _thermal_bond(self) -> int:
        """A bond drawn by the thermal rule: one uniform variate of ``thermal_rng`` per step."""
        assert self.thermal_rng is not None
        p = self.thermal_probabilities()
        cdf = np.cumsum(p)
        k = int(np.searchsorted(cdf, self.thermal_rng.random() * cdf[-1], side="right"))
        # round-off can put the variate at the very top: the last bond that can break
        k = min(k, int(np.flatnonzero(p)[-1]))
        return int(self.interface[k])

    def _choose(self) -> None:
        """Fill ``_logy_cache`` and ``_extremal`` for the current state."""
        bonds = self.interface
        logy = self.log_x[bonds].copy()
        log_z = self._log_z[bonds]
        if self.solver is None:
            # eta = 0, invasion percolation: the order of z alone
            self._extremal = int(bonds[int(np.argmin(log_z))]) if len(bonds) else -1
            self._logy_cache = logy
            if self.thermal_rng is not None:
                self._key_cache = log_z.copy()
            return
        c = self.config
        v = self.solver.unit_energy(bonds)
        error = self.solver.energy_error()
        best = certified_choice(log_z, self._field, v, error, c.unit_floor)
        if best is None and bool((v <= error * error).any()):
            # bonds outside the load-bearing blocks (loose pieces, dangling chains, pieces
            # hinged on one node) carry exactly V = 0, a fact of the graph and not of the
            # solve: without them round-off may still decide. Such a bond's computed v is
            # within the bound of 0, so the graph search is needed only if some v is.
            bearing = load_bearing_bonds(self.lattice, ~self.broken)[bonds]
            if not bearing.all():
                v = np.where(bearing, v, 0.0)
                kept = np.flatnonzero(bearing)
                sub = certified_choice(log_z[kept], self._field, v[kept], error, c.unit_floor)
                if sub is not None:
                    best = int(kept[sub]) if sub >= 0 else -1
        if best is None:
            self.n_referred += 1
            v_ext = refined_energy(
                self.lattice,
                c.ratio,
                self.solver.u_grip,
                ~self.broken,
                bonds,
                correction=self.solver.referee_correction(),
            )
            best = referee_choice(log_z, self._field, v_ext, c.unit_floor)
            v = v_ext.astype(np.float64)
            loaded = v_ext >= c.unit_floor
        else:
            loaded = v >= c.unit_floor
        V = v * self.solver.energy_unit
        logy[loaded] -= 0.5 * c.eta * np.log(V[loaded])
        logy[~loaded] = np.inf
        if self.thermal_rng is not None:
            key = np.full(len(bonds), np.inf)
            key[loaded] = log_z[loaded] - self._field * np.log(v[loaded])
            self._key_cache = key
        self._extremal = int(bonds[best]) if best >= 0 else -1
        self._logy_cache = logy

    def _break(self, bond: int) -> None:
        lat = self.lattice
        self.broken[bond] = True
        self.on_interface[bond] = False
        self.order.append(bond)
        nb = lat.bond_neighbours(bond, self.config.interface)
        nb = nb[~self.broken[nb] & lat.breakable[nb] & ~self.on_interface[nb]]
        self.on_interface[nb] = True
        self._pending = np.concatenate([self._pending, nb])
        self._dual.cut(bond)
        if self.solver is not None:
            self.solver.on_break(bond)
        self._interface_cache = None
        self._logy_cache = None
        self._key_cache = None
        self._energy_cache = None

    def _check_stop(self) -> None:
        if self._disconnected():
            self.stop_reason = "disconnected"
        elif self.extremal_bond() < 0:
            self.stop_reason = "unloaded"
        elif self.config.max_steps is not None and self.n_steps >= self.config.max_steps:
            self.stop_reason = "max_steps"

    def _disconnected(self) -> bool:
        return self._dual.separated


class _DualCut:
    """Union-find on the dual (honeycomb) lattice: are the grips still connected?

    By planar duality the intact bonds join the grips unless the dual edges of the broken
    bonds join the outer face below row 0 to the one above row ``H-1`` (free boundary) or
    close a dual cycle that winds around the period (periodic boundary). Each node keeps
    its winding offset to its parent, so one union per break answers in near-constant time
    (a graph search per step would cost the whole lattice).
    """

    def __init__(self, lattice: Lattice) -> None:
        self.ends, self.winding = lattice.dual_edges
        n = len(lattice.triangles) + 2
        self.parent = list(range(n))
        self.offset = [0] * n
        self.bottom, self.top = n - 2, n - 1
        self.free = lattice.boundary == "free"
        self.separated = False

    def _find(self, t: int) -> tuple[int, int]:
        path = []
        while self.parent[t] != t:
            path.append(t)
            t = self.parent[t]
        root, total = t, 0
        for node in reversed(path):  # compress, turning offsets into offsets to the root
            total += self.offset[node]
            self.offset[node] = total
            self.parent[node] = root
        return root, (self.offset[path[0]] if path else 0)

    def cut(self, bond: int) -> None:
        a, b = (int(v) for v in self.ends[bond])
        if a < 0 or b < 0:
            return
        ra, oa = self._find(a)
        rb, ob = self._find(b)
        d = int(self.winding[bond])  # winding(b) - winding(a) along this dual edge
        if ra == rb:
            if oa + d != ob:
                self.separated = True
        else:
            self.parent[rb] = ra
            self.offset[rb] = oa + d - ob
        if self.free and self._find(self.bottom)[0] == self._find(self.top)[0]:
            self.separated = True


def thermal_generator(seed: int) -> np.random.Generator:
    """The thermal rule's generator for a realization seed: the seed's first spawned child.

    ``default_rng(SeedSequence(seed, spawn_key=(0,)))``, the same stream as
    ``default_rng(seed).spawn(1)[0]``; independent of the disorder, which is drawn from
    ``default_rng(seed)`` itself (docs/model.md#quenched-disorder).
    """
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=THERMAL_SPAWN_KEY))


def thermal_probabilities(log_y: np.ndarray, temperature: float) -> np.ndarray:
    """``p_b`` proportional to ``exp(-log y_b / T)``, computed relative to the smallest ``log y``.

    Parameters
    ----------
    log_y : numpy.ndarray
        ``log y`` of the candidate bonds (any additive constant: it cancels); ``+inf`` for a
        bond that cannot break (probability 0). At least one must be finite.
    temperature : float
        ``T > 0``, on the scale of ``log y``.

    Returns
    -------
    numpy.ndarray
        The probabilities (summing to 1); the bond of smallest ``log y`` has the largest.
    """
    log_y = np.asarray(log_y, dtype=np.float64)
    finite = np.isfinite(log_y)
    if not finite.any():
        raise ValueError("thermal_probabilities: no bond with a finite log y")
    # (log y - min) / T overflows to inf for a tiny T: that bond's weight is then exactly 0
    with np.errstate(over="ignore"):
        weight = np.exp(-((log_y - log_y[finite].min()) / temperature))
    return weight / weight.sum()


_EPS = float(np.finfo(np.float64).eps)
_MAX_LOG_Z = 745.2  # -log of the smallest positive double


def certified_choice(
    log_z: np.ndarray, field: float, v: np.ndarray, error: float, floor: float
) -> int | None:
    """The position of the extremal bond if double precision decides it, else None.

    Parameters
    ----------
    log_z : numpy.ndarray
        ``log z`` of the candidate bonds.
    field : float
        ``a * eta / 2``: the key of a loaded bond is ``log z - field * log v``.
    v : numpy.ndarray
        Their energies in model units (``V / (alpha strain^2)``).
    error : float
        Bound on ``|sqrt(v) - sqrt(v_exact)|``; ``inf`` (an approximate solver): the plain
        rule, never None.
    floor : float
        ``v`` below this counts as zero.

    Returns
    -------
    int or None
        Position of the bond with the smallest key (ties: the first), -1 if every bond
        counts as zero; None if some ``v`` within the bound would choose otherwise.
    """
    if not len(v):
        return -1
    v_max = float(v.max())
    if v_max < floor:
        return -1 if error == np.inf or math.sqrt(v_max) + error < math.sqrt(floor) else None
    if error == np.inf:
        loaded = v >= floor
        key = np.where(loaded, log_z - field * np.log(np.where(loaded, v, 1.0)), np.inf)
        return int(np.argmin(key))
    # the smallest key each bond can have within the bound: v as large as (sqrt v + e)^2
    # (in place, one buffer: this runs at every step)
    key_low = np.sqrt(v)
    key_low += error
    dead = key_low < math.sqrt(floor) if float(key_low.min()) < math.sqrt(floor) else None
    np.log(key_low, out=key_low)
    key_low *= -2.0 * field
    key_low += log_z
    if dead is not None:
        key_low[dead] = np.inf  # zero for every v within the bound
    k = int(np.argmin(key_low))
    low = math.sqrt(float(v[k])) - error
    if low <= 0 or low * low < floor:
        return None
    worst_k = float(log_z[k]) - 2.0 * field * math.log(low)
    # rounding of the keys themselves: a few ulps of their largest possible terms
    # (|log z| <= 745 for every double z in (0, 1]; error <= high <= sqrt(v_max) + error)
    log_range = max(-math.log(error), abs(math.log(math.sqrt(v_max) + error)))
    slack = 8 * _EPS * (_MAX_LOG_Z + 2.0 * field * log_range)
    key_low[k] = np.inf
    # if k wins against every other bond's best case, it is also the plain rule's choice
    return k if float(key_low.min()) - slack > worst_k + slack else None


def referee_choice(log_z: np.ndarray, field: float, v: np.ndarray, floor: float) -> int:
    """The extremal bond from extended-precision energies ``v`` (the referee's rule).

    ``v`` below ``floor`` counts as zero; among the rest the smallest key wins, the first
    on an exact tie. Keys that are close are compared by their difference, ``log z_j -
    log z_k`` against ``field * (log v_j - log v_k)``, so that neither term is lost in the
    other's rounding when ``a * eta`` is extreme. Returns -1 if every ``v`` is zero.
    """
    loaded = np.flatnonzero(v >= floor)
    if not len(loaded):
        return -1
    lz = log_z[loaded].astype(EXTENDED)
    lv = np.log(v[loaded].astype(EXTENDED))
    key = lz - EXTENDED(field) * lv
    eps = np.finfo(EXTENDED).eps
    near = np.flatnonzero(key <= key.min() + 64 * eps * (np.abs(lz) + field * np.abs(lv)).max())
    best = int(near[0])
    for j in near[1:]:
        if lz[j] - lz[best] < EXTENDED(field) * (lv[j] - lv[best]):
            best = int(j)
    return int(loaded[best])
