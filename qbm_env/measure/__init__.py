"""Measurements on a finished crack (MODEL.md §5): one entry point, :func:`measure_crack`.

Skeleton of the public API (the experiment runner builds on these names); the bodies are
being filled in.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

METRICS = (
    "n_broken",
    "strength",
    "D_f",
    "chemical_length",
    "D_C",
    "backbone_size",
    "D_B",
    "chi",
    "acceptance",
    "load_history",
)
DEFAULT_METRICS = ("n_broken", "strength", "D_f", "chemical_length")


@dataclass(frozen=True)
class BoxCount:
    """Result of a box count: ``N(s) ~ s^(-D)``."""

    sizes: np.ndarray
    counts: np.ndarray
    D: float | None
    stderr: float | None
    fit_range: tuple[float, float]
    anchor: str = "origin"
    points: str = "nodes"


@dataclass(frozen=True)
class ChemicalPath:
    """A shortest crossing path (free) or winding cycle (periodic) along broken bonds."""

    length: int
    nodes: np.ndarray
    coords: np.ndarray
    bonds: np.ndarray
    periodic: bool


def measure_crack(record_or_sim: Any, metrics: Any = DEFAULT_METRICS, **options: Any) -> dict:
    raise NotImplementedError


def fit_loglog(x: Any, y: Any) -> tuple[float | None, float | None]:
    raise NotImplementedError


def box_count(points, L, sizes=None, anchor="origin", n_offsets=16, rng=None) -> BoxCount:
    raise NotImplementedError


def crack_points(lattice, broken, kind="nodes") -> np.ndarray:
    raise NotImplementedError


def unwrap(lattice, broken) -> np.ndarray:
    raise NotImplementedError


def chemical_path(lattice, broken) -> ChemicalPath | None:
    raise NotImplementedError


def backbone(lattice, broken) -> np.ndarray:
    raise NotImplementedError


def roughness(path_coords, windows=None, period=None) -> tuple[np.ndarray, np.ndarray]:
    raise NotImplementedError


def fit_roughness(l, W2, l_range=None) -> tuple[float | None, float | None]:
    raise NotImplementedError


def acceptance_profile(record, bins=20, n_steps=None) -> tuple[np.ndarray, np.ndarray]:
    raise NotImplementedError


def acceptance_ratio(accepted, offered) -> tuple[np.ndarray, np.ndarray]:
    raise NotImplementedError
