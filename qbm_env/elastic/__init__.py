"""Elastic solvers: the direct reference and the fast ones, behind one interface."""

from __future__ import annotations

from qbm_env.config import QBMConfig
from qbm_env.elastic.base import ElasticSolver
from qbm_env.elastic.direct import DirectSolver
from qbm_env.lattice import Lattice

__all__ = ["DirectSolver", "ElasticSolver", "make_solver"]


def make_solver(lattice: Lattice, config: QBMConfig) -> ElasticSolver:
    """The solver that ``config.solver`` names (``"auto"``: the fast exact one)."""
    if config.solver in ("auto", "direct"):
        return DirectSolver(lattice, config)
    raise NotImplementedError(f"solver={config.solver!r} is not built yet")
