"""The default solver: the fast exact one while the crack is small, the direct one after.

The Woodbury step costs ``O(m^2)`` in the number ``m`` of crack variables (two per broken
bond), the direct one a sparse factorisation of the whole lattice. Dense cracks (small
``eta``, random or untrained policies, invasion-like growth) reach ``m`` where the direct
solve is cheaper and the capacitance factor large (``m^2/2`` numbers). Measured on the
2-core machine of the README, at 64x64 the two cost the same near ``m = 1.6 n_nodes``
(Woodbury 31 ms a step at ``m = 6000``, 71 ms at ``m = 8000``; direct 42 ms), so the switch
comes at ``1.5 n_nodes`` variables, capped at 20000 (a 1.6 GB factor). Both solvers are
exact, so the switch changes run time only, not the break sequence.
"""

from __future__ import annotations

import numpy as np

from qbm_env.config import QBMConfig
from qbm_env.elastic.base import ElasticSolver
from qbm_env.elastic.direct import DirectSolver
from qbm_env.elastic.woodbury import WoodburySolver
from qbm_env.lattice import Lattice

MAX_VARIABLES_PER_NODE = 1.5
MAX_VARIABLES = 20_000


def default_max_variables(lattice: Lattice) -> int:
    """The switch point: ``min(1.5 n_nodes, 20000)`` crack variables."""
    return min(int(MAX_VARIABLES_PER_NODE * lattice.n_nodes), MAX_VARIABLES)


class AutoSolver(ElasticSolver):
    """Woodbury until its crack variables exceed ``max_variables``, then the direct solver.

    Parameters
    ----------
    lattice, config
        As for every solver.
    max_variables : int, optional
        Switch point; default ``min(1.5 * n_nodes, 20000)``.
    """

    name = "auto"

    def __init__(
        self, lattice: Lattice, config: QBMConfig, max_variables: int | None = None
    ) -> None:
        super().__init__(lattice, config)
        self.max_variables = (
            default_max_variables(lattice) if max_variables is None else max_variables
        )
        self.active: ElasticSolver = WoodburySolver(lattice, config)

    def on_break(self, bond: int) -> None:
        super().on_break(bond)
        self.active.on_break(bond)
        if isinstance(self.active, WoodburySolver) and self.active.n_variables > self.max_variables:
            direct = DirectSolver(self.lattice, self.config)
            direct.intact[:] = self.intact
            self.active = direct

    def bond_energy(self, bonds: np.ndarray) -> np.ndarray:
        return self.active.bond_energy(bonds)

    def elastic_energy(self) -> float:
        return self.active.elastic_energy()
