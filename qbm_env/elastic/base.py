"""The interface every elastic solver shares, so that the reference and the fast ones swap.

Solvers compute in the model's own units (:meth:`~qbm_env.config.QBMConfig.model_units`):
``alpha = 1``, ``beta = beta/alpha``, ``strain = 1``, so that energies are in units of
``alpha * strain**2`` and no accepted ``alpha`` or ``strain`` can overflow or underflow them.
Linear elasticity makes the displacements proportional to ``strain`` and the energies to
``alpha * strain**2`` at fixed ``beta/alpha``, so this is the same field, and rescaling
``alpha``, ``beta`` and ``strain`` never changes what a solver computes in these units.
"""

from __future__ import annotations

import functools
from abc import ABC, abstractmethod
from typing import TYPE_CHECKING, ClassVar

import numpy as np

from qbm_env.config import QBMConfig
from qbm_env.elastic.stiffness import bond_blocks, grip_displacement
from qbm_env.lattice import Lattice

if TYPE_CHECKING:
    from qbm_env.elastic.referee import Correction

# Bound on |sqrt(v) - sqrt(v_exact)| of every exact solver, in units of
# sqrt(1 + beta/alpha) * max(W, H, 8)**2 (model units: v = V / (alpha strain^2)); measured
# errors of direct, woodbury and auto stay below 1/50 of it (docs: reliability, Exactness).
ERROR_PER_SITE = 2e-12


class ElasticSolver(ABC):
    """Bond energies of the equilibrium of the lattice with some bonds broken.

    Life cycle: built on the intact lattice; ``on_break(b)`` after every break (the seed bond
    included); ``unit_energy(bonds)`` (model units) or ``bond_energy(bonds)`` (physical) and
    ``elastic_energy()`` then describe the equilibrium of the current state. Energies are
    the unique ones of docs/model.md: zero on broken bonds and on pieces cut off from both
    grips, independent of which minimiser is taken. :meth:`energy_error` bounds the error of
    ``sqrt(unit_energy)``.
    """

    name: ClassVar[str]

    def __init__(self, lattice: Lattice, config: QBMConfig) -> None:
        self.lattice = lattice
        self.config = config
        self.units = config.model_units()
        self.ratio = self.units.beta
        self.energy_unit = config.energy_unit
        self.u_grip = grip_displacement(lattice, self.units)
        self.intact = np.ones(lattice.n_bonds, dtype=bool)

    @functools.cached_property
    def blocks(self) -> np.ndarray:
        """The bond stiffness blocks (model units), formed on first use: only the solvers that
        assemble the stiffness need them (96 MiB and 0.26 s at 1024x1024)."""
        return bond_blocks(self.lattice, 1.0, self.ratio)

    def on_break(self, bond: int) -> None:
        """Record that ``bond`` broke (a rank-2 change of the stiffness, rank 1 if beta = 0)."""
        self.intact[bond] = False

    @abstractmethod
    def unit_energy(self, bonds: np.ndarray) -> np.ndarray:
        """``v_b = V_b / (alpha strain^2)`` of the given bonds (0 for broken bonds)."""

    @abstractmethod
    def unit_elastic_energy(self) -> float:
        """Total elastic energy over ``alpha strain^2``: ``1/2 sum_b v_b``."""

    def referee_correction(self) -> Correction | None:
        """A fast correction solve for the referee's refinement in the current state, or None.

        ``correction(r, free)`` returns an approximate solution, in double precision, of the
        current cracked stiffness (on the dofs ``free``) for the residual ``r``
        (:func:`~qbm_env.elastic.referee.refined_energy`); None (the default) lets the
        referee factorise the cracked lattice itself.
        """
        return None

    def bond_energy(self, bonds: np.ndarray) -> np.ndarray:
        """``V_b`` of the given bonds in the current equilibrium (0 for broken bonds)."""
        return self.unit_energy(bonds) * self.energy_unit

    def elastic_energy(self) -> float:
        """Total elastic energy ``E = 1/2 sum_b V_b`` of the current equilibrium."""
        return self.unit_elastic_energy() * self.energy_unit

    def energy_error(self) -> float:
        """A bound on ``|sqrt(v) - sqrt(v_exact)|`` of :meth:`unit_energy`, every bond.

        ``sqrt(v)`` is a seminorm of the displacement, so this bounds the energy-norm error
        of the solve. The default is the a-priori bound ``ERROR_PER_SITE * sqrt(1 +
        beta/alpha) * max(W, H, 8)**2`` (round-off grows with the condition number of the
        stiffness, as the square of the lattice size), times ``sqrt(1e-6 alpha/beta)``
        below ``beta/alpha = 1e-6``; approximate solvers return inf (no certification).
        """
        size = max(self.lattice.width, self.lattice.height, 8)
        # below beta/alpha = 1e-6 the non-central springs alone hold some pieces, and the
        # round-off of their displacements grows as sqrt(alpha/beta) (measured)
        stiff = float(np.sqrt(1e-6 / self.ratio)) if 0 < self.ratio < 1e-6 else 1.0
        return ERROR_PER_SITE * float(np.sqrt(1.0 + self.ratio)) * size**2 * stiff
