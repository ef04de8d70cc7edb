"""Elastic solvers: the direct reference and the fast ones, behind one interface.

``make_solver`` picks one by name: ``"direct"`` (the reference), ``"woodbury"`` (the fast
exact one; also ``"auto"``) and ``"cg"`` (approximate, preconditioned conjugate gradients
at tolerance ``config.cg_tol``).
"""

from __future__ import annotations

from qbm_env.config import QBMConfig
from qbm_env.elastic.base import ElasticSolver
from qbm_env.elastic.cg import CGSolver
from qbm_env.elastic.direct import DirectSolver
from qbm_env.elastic.woodbury import WoodburySolver
from qbm_env.lattice import Lattice

__all__ = ["CGSolver", "DirectSolver", "ElasticSolver", "WoodburySolver", "make_solver"]

SOLVER_CLASSES: dict[str, type[ElasticSolver]] = {
    "direct": DirectSolver,
    "woodbury": WoodburySolver,
    "cg": CGSolver,
}


def make_solver(lattice: Lattice, config: QBMConfig) -> ElasticSolver:
    """The solver that ``config.solver`` names (``"auto"``: the fast exact one, woodbury)."""
    name = "woodbury" if config.solver == "auto" else config.solver
    try:
        cls = SOLVER_CLASSES[name]
    except KeyError:
        raise ValueError(
            f"solver={config.solver!r}: must be one of {['auto', *SOLVER_CLASSES]}"
        ) from None
    return cls(lattice, config)
