"""What the agent sees: a snapshot of the growth interface, and the observation kinds built on it.

:class:`InterfaceView` is read once per state from the simulation: the interface bonds, their
``log y``, elastic energy and threshold. Every observation kind turns it into a Gymnasium
observation and says which interface bond each action slot stands for (``positions``).

Kinds (picked by the env's ``observation`` key):

``"interface"``
    the interface bonds, increasing bond id, padded to a fixed capacity; one action per slot.
``"image"``
    a ``(12, H, W)`` uint8 lattice picture, four channels per bond orientation; one action
    per bond id.
``"candidates"``
    the ``k`` interface bonds with the smallest ``y``, best first, flat vector; one action
    per candidate (action 0 is the extremal bond).

Logarithms are taken in reference units, so that the numbers do not depend on the model's
scale factors: ``log_energy = log(V / V_ref)`` with ``V_ref = alpha * (strain / (W-1))^2``
(a horizontal bond of the homogeneously stretched lattice), ``log_threshold = log(x / x_sup)
= log(z) / a``, ``log_y = log_threshold - (eta/2) log_energy``. A bond with zero energy
(``V`` below the floor of MODEL.md §4, ``y = +inf``) is encoded with ``V`` clamped to the
floor and flagged; it is never a valid action.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
from gymnasium import spaces

from qbm_env.config import QBMConfig
from qbm_env.dynamics import Simulation
from qbm_env.lattice import SQRT3_2, Lattice, build_lattice

#: Every logarithmic feature is clipped to ``[-LOG_BOUND, LOG_BOUND]`` (finite Box bounds).
LOG_BOUND = 1.0e6


class CapacityError(ValueError):
    """The interface has more bonds than the observation's fixed capacity."""


@dataclass(frozen=True)
class InterfaceView:
    """The growth interface of one state, read once and shared by observation, mask and reward.

    Attributes
    ----------
    bonds : ndarray of int64
        Interface bond ids, increasing.
    log_y : ndarray
        ``log y`` of each (``+inf`` for a bond with zero energy), as the dynamics compares it.
    loaded : ndarray of bool
        Finite ``log y``: the bonds that may be broken.
    log_threshold : ndarray
        ``log(x / x_sup)``.
    log_energy : ndarray
        ``log(max(V, floor) / V_ref)``; 0 when ``eta = 0`` (no elastic solve is made).
    log_y_rel : ndarray
        ``log_threshold - (eta/2) log_energy``: ``log(y / y_ref)``, finite for every bond.
    log_y_min : float
        Smallest finite ``log y`` (NaN if none).
    """

    bonds: np.ndarray
    log_y: np.ndarray
    loaded: np.ndarray
    log_threshold: np.ndarray
    log_energy: np.ndarray
    log_y_rel: np.ndarray
    log_y_min: float

    @property
    def log_y_gap(self) -> np.ndarray:
        """``log y - log y_min`` (>= 0), finite (zero-energy bonds use the clamped energy)."""
        if not np.isfinite(self.log_y_min):
            return np.zeros(len(self.bonds))
        ref = float(self.log_y_rel[self.loaded].min())
        return self.log_y_rel - ref


def reference_energy(config: QBMConfig) -> float:
    """``V_ref = alpha * (strain / (W - 1))^2``: a horizontal bond under homogeneous strain."""
    c = config
    return c.alpha * (c.strain / (c.width - 1)) ** 2


def read_view(sim: Simulation) -> InterfaceView:
    """The :class:`InterfaceView` of the current state of ``sim``.

    ``log V`` is recovered from the dynamics' own ``log y`` (``log V = (2/eta)(log x - log y)``)
    so that no second elastic evaluation is made. After a disconnection no bond carries load
    (every piece touches at most one grip), so no solve is made then either.
    """
    c = sim.config
    bonds = sim.interface
    log_x = sim.log_x[bonds]
    if c.eta == 0:
        log_y = log_x.copy()
    elif sim.stop_reason == "disconnected":
        log_y = np.full(len(bonds), np.inf)
    else:
        log_y = np.asarray(sim.log_y(), dtype=float)
    loaded = np.isfinite(log_y)
    log_threshold = log_x - np.log(c.x_sup)
    if c.eta == 0:
        log_energy = np.zeros(len(bonds))
    else:
        floor = np.log(c.zero_energy)
        log_v = np.full(len(bonds), floor)
        log_v[loaded] = np.maximum((2.0 / c.eta) * (log_x[loaded] - log_y[loaded]), floor)
        log_energy = log_v - np.log(reference_energy(c))
    log_y_rel = log_threshold - 0.5 * c.eta * log_energy
    log_y_min = float(log_y[loaded].min()) if loaded.any() else float("nan")
    return InterfaceView(
        bonds=bonds,
        log_y=log_y,
        loaded=loaded,
        log_threshold=log_threshold,
        log_energy=log_energy,
        log_y_rel=log_y_rel,
        log_y_min=log_y_min,
    )


def _clip_log(values: np.ndarray) -> np.ndarray:
    return np.clip(values, -LOG_BOUND, LOG_BOUND)


def _bond_geometry(lattice: Lattice) -> tuple[np.ndarray, np.ndarray]:
    """Per bond: midpoint in ``[0, 1)^2`` (x over W, y over the period) and unit vector."""
    mid = lattice.bond_midpoint
    pos = np.column_stack([mid[:, 0] / lattice.width, mid[:, 1] / (lattice.height * SQRT3_2)])
    return np.clip(pos, 0.0, 1.0), lattice.unit


class ObservationKind(ABC):
    """One way of showing the state to the agent, and of numbering the actions.

    Parameters
    ----------
    config : QBMConfig
        The env's model configuration (its lattice fixes the shapes).
    """

    name: ClassVar[str]

    def __init__(self, config: QBMConfig) -> None:
        self.config = config
        self.lattice = build_lattice(config.width, config.height, config.boundary)
        self.pos, self.unit = _bond_geometry(self.lattice)

    @property
    @abstractmethod
    def space(self) -> spaces.Space[Any]:
        """The observation space."""

    @property
    @abstractmethod
    def n_actions(self) -> int:
        """Size of the ``Discrete`` action space."""

    @abstractmethod
    def positions(self, view: InterfaceView) -> np.ndarray:
        """Per action slot, the index into ``view.bonds`` it stands for (-1: empty slot)."""

    @abstractmethod
    def observe(self, sim: Simulation, view: InterfaceView, slots: np.ndarray) -> Any:
        """The observation of the state (``slots`` is :meth:`positions` of ``view``)."""


class InterfaceObservation(ObservationKind):
    """The interface bonds, increasing bond id, padded to ``capacity`` (a Dict of vectors).

    Parameters
    ----------
    capacity : int or None
        Number of slots; ``None`` takes the number of breakable bonds, which no interface
        can exceed. A smaller value makes smaller networks; an interface larger than it
        raises :class:`CapacityError`.
    """

    name = "interface"
    FLOAT_KEYS = (
        "log_energy",
        "log_threshold",
        "log_y",
        "log_y_gap",
        "x",
        "y",
        "orientation_x",
        "orientation_y",
    )

    def __init__(self, config: QBMConfig, capacity: int | None = None) -> None:
        super().__init__(config)
        bound = int(self.lattice.breakable.sum())
        if capacity is None:
            capacity = bound
        if isinstance(capacity, bool) or not isinstance(capacity, int | np.integer) or capacity < 1:
            raise CapacityError(f"capacity={capacity!r}: expected a positive integer or None")
        self.capacity = int(capacity)
        n_b = self.lattice.n_bonds
        log_box = spaces.Box(-LOG_BOUND, LOG_BOUND, (self.capacity,), np.float32)
        unit_box = spaces.Box(0.0, 1.0, (self.capacity,), np.float32)
        signed_box = spaces.Box(-1.0, 1.0, (self.capacity,), np.float32)
        self._space = spaces.Dict(
            {
                "log_energy": log_box,
                "zero_energy": spaces.MultiBinary(self.capacity),
                "log_threshold": spaces.Box(-LOG_BOUND, 0.0, (self.capacity,), np.float32),
                "log_y": log_box,
                "log_y_gap": spaces.Box(0.0, LOG_BOUND, (self.capacity,), np.float32),
                "x": unit_box,
                "y": unit_box,
                "orientation_x": signed_box,
                "orientation_y": unit_box,
                "mask": spaces.MultiBinary(self.capacity),
                "bond_id": spaces.Box(-1, n_b - 1, (self.capacity,), np.int64),
            }
        )

    @property
    def space(self) -> spaces.Dict:
        return self._space

    @property
    def n_actions(self) -> int:
        return self.capacity

    def positions(self, view: InterfaceView) -> np.ndarray:
        n = len(view.bonds)
        if n > self.capacity:
            raise CapacityError(
                f"the interface has {n} bonds but capacity={self.capacity}; "
                "raise capacity (None takes the number of breakable bonds, always enough)"
            )
        out = np.full(self.capacity, -1, dtype=np.int64)
        out[:n] = np.arange(n)
        return out

    def observe(self, sim: Simulation, view: InterfaceView, slots: np.ndarray) -> dict[str, Any]:
        n = len(view.bonds)
        cap = self.capacity
        b = view.bonds

        def pad(values: np.ndarray, dtype: Any = np.float32) -> np.ndarray:
            out = np.zeros(cap, dtype=dtype)
            out[:n] = values
            return out

        bond_id = np.full(cap, -1, dtype=np.int64)
        bond_id[:n] = b
        return {
            "log_energy": pad(_clip_log(view.log_energy)),
            "zero_energy": pad(~view.loaded if sim.config.eta > 0 else 0, np.int8),
            "log_threshold": pad(np.clip(view.log_threshold, -LOG_BOUND, 0.0)),
            "log_y": pad(_clip_log(view.log_y_rel)),
            "log_y_gap": pad(np.clip(view.log_y_gap, 0.0, LOG_BOUND)),
            "x": pad(self.pos[b, 0]),
            "y": pad(self.pos[b, 1]),
            "orientation_x": pad(self.unit[b, 0]),
            "orientation_y": pad(self.unit[b, 1]),
            "mask": pad(view.loaded, np.int8),
            "bond_id": bond_id,
        }


class CandidatesObservation(ObservationKind):
    """The ``k`` loaded interface bonds with the smallest ``y`` (best first): a flat vector.

    Layout: ``k`` rows of :attr:`FEATURES`, flattened row by row, then :attr:`GLOBALS`.
    Its size does not depend on the lattice, so one small MLP serves every size.
    """

    name = "candidates"
    FEATURES = (
        "valid",
        "log_y_gap",
        "log_y",
        "log_energy",
        "log_threshold",
        "x",
        "y",
        "orientation_x",
        "orientation_y",
    )
    GLOBALS = ("broken_fraction", "interface_fraction", "loaded_fraction")

    def __init__(self, config: QBMConfig, k: int = 8) -> None:
        super().__init__(config)
        if isinstance(k, bool) or not isinstance(k, int | np.integer) or k < 1:
            raise ValueError(f"k={k!r}: expected a positive integer")
        self.k = int(k)
        size = self.k * len(self.FEATURES) + len(self.GLOBALS)
        self._space = spaces.Box(-LOG_BOUND, LOG_BOUND, (size,), np.float32)

    @property
    def space(self) -> spaces.Box:
        return self._space

    @property
    def n_actions(self) -> int:
        return self.k

    def positions(self, view: InterfaceView) -> np.ndarray:
        loaded = np.flatnonzero(view.loaded)
        # A stable sort keeps equal y in increasing bond id: the extremal tie rule.
        best = loaded[np.argsort(view.log_y[loaded], kind="stable")[: self.k]]
        out = np.full(self.k, -1, dtype=np.int64)
        out[: len(best)] = best
        return out

    def observe(self, sim: Simulation, view: InterfaceView, slots: np.ndarray) -> np.ndarray:
        rows = np.zeros((self.k, len(self.FEATURES)), dtype=np.float32)
        have = slots >= 0
        p = slots[have]
        b = view.bonds[p]
        rows[have, 0] = 1.0
        rows[have, 1] = np.clip(view.log_y_gap[p], 0.0, LOG_BOUND)
        rows[have, 2] = _clip_log(view.log_y_rel[p])
        rows[have, 3] = _clip_log(view.log_energy[p])
        rows[have, 4] = np.clip(view.log_threshold[p], -LOG_BOUND, 0.0)
        rows[have, 5:7] = self.pos[b]
        rows[have, 7:9] = self.unit[b]
        n_b = self.lattice.n_bonds
        glob = np.array(
            [sim.n_broken / n_b, len(view.bonds) / n_b, view.loaded.sum() / n_b],
            dtype=np.float32,
        )
        return np.concatenate([rows.ravel(), glob])


class ImageObservation(ObservationKind):
    """A ``(12, H, W)`` uint8 picture of the lattice for convolutional policies.

    The bond of orientation ``k`` (0: horizontal, 1: first upward, 2: second upward bond of
    its node, the lattice's ``bond_slot`` order) is drawn at its node's pixel ``(r, c)`` in
    channels ``4k .. 4k+3``: broken (255/0), interface (255 loaded, 128 zero-energy, 0 not on
    the interface), field (``1 + 254 * (log10(V/V_ref) + 4) / 6`` clipped to ``[1, 255]`` for
    a loaded intact bond, 0 otherwise or when ``eta = 0``), threshold (``255 * z``, the
    quantile of the bond's threshold). Actions are bond ids (``Discrete(n_bonds)``).
    """

    name = "image"
    CHANNELS = ("broken", "interface", "field", "threshold")
    FIELD_DECADES = (-4.0, 2.0)

    def __init__(self, config: QBMConfig) -> None:
        super().__init__(config)
        lat = self.lattice
        H, W = lat.height, lat.width
        self._space = spaces.Box(0, 255, (3 * len(self.CHANNELS), H, W), np.uint8)
        node, kind = np.nonzero(lat.bond_slot >= 0)
        bond = lat.bond_slot[node, kind]
        # Flat pixel offset of each bond in one channel group: kind * 4 * H * W + node.
        self._pixel = np.empty(lat.n_bonds, dtype=np.int64)
        self._pixel[bond] = kind * len(self.CHANNELS) * H * W + node

    @property
    def space(self) -> spaces.Box:
        return self._space

    @property
    def n_actions(self) -> int:
        return self.lattice.n_bonds

    def positions(self, view: InterfaceView) -> np.ndarray:
        out = np.full(self.lattice.n_bonds, -1, dtype=np.int64)
        out[view.bonds] = np.arange(len(view.bonds))
        return out

    def observe(self, sim: Simulation, view: InterfaceView, slots: np.ndarray) -> np.ndarray:
        lat = self.lattice
        plane = lat.height * lat.width
        img = np.zeros(self._space.shape, dtype=np.uint8)
        flat = img.reshape(-1)
        px = self._pixel
        broken = sim.broken
        flat[px[broken]] = 255
        flat[px[view.bonds] + plane] = np.where(view.loaded, 255, 128).astype(np.uint8)
        if sim.config.eta > 0 and sim.stop_reason != "disconnected":
            intact = np.flatnonzero(~broken)
            V = sim.bond_energy(intact)
            loaded = V >= sim.config.zero_energy
            lo, hi = self.FIELD_DECADES
            dec = np.log10(V[loaded] / reference_energy(sim.config))
            level = 1.0 + 254.0 * np.clip((dec - lo) / (hi - lo), 0.0, 1.0)
            flat[px[intact[loaded]] + 2 * plane] = np.round(level).astype(np.uint8)
        flat[px + 3 * plane] = np.round(255.0 * sim.z).astype(np.uint8)
        return img


OBSERVATION_KINDS: dict[str, type[ObservationKind]] = {
    cls.name: cls for cls in (InterfaceObservation, ImageObservation, CandidatesObservation)
}


def make_observation(
    name: str, config: QBMConfig, capacity: int | None = None, k: int = 8
) -> ObservationKind:
    """The observation kind called ``name`` (an unknown name lists the valid ones)."""
    if name not in OBSERVATION_KINDS:
        raise ValueError(f"observation={name!r}: must be one of {sorted(OBSERVATION_KINDS)}")
    if name == "interface":
        return InterfaceObservation(config, capacity=capacity)
    if name == "candidates":
        return CandidatesObservation(config, k=k)
    return ImageObservation(config)
