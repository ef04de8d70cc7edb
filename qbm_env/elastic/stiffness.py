"""The Born Hamiltonian of docs/model.md as sparse matrices: bond blocks, stiffness, grips.

Node ``i`` owns degrees of freedom ``2i`` (x) and ``2i + 1`` (y). A bond with unit vector
``r`` and deformation ``d = u_i - u_j`` stores ``V = d^T A d`` with
``A = alpha r r^T + beta t t^T`` (``t`` = ``r`` turned by 90 degrees), positive
semi-definite for every ``alpha, beta >= 0``. The total energy is ``E = 1/2 sum V``, so the
stiffness (Hessian of ``E``) gets ``[[A, -A], [-A, A]]`` per intact bond.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import scipy.sparse as sp

from qbm_env.config import QBMConfig
from qbm_env.lattice import Lattice


def bond_blocks(lattice: Lattice, alpha: float, beta: float) -> np.ndarray:
    """The ``2 x 2`` matrices ``A_b = alpha r r^T + beta t t^T``, shape (n_bonds, 2, 2)."""
    r = lattice.unit
    t = np.column_stack([-r[:, 1], r[:, 0]])
    return alpha * r[:, :, None] * r[:, None, :] + beta * t[:, :, None] * t[:, None, :]


def stiffness_matrix(lattice: Lattice, blocks: np.ndarray, intact: np.ndarray) -> sp.csr_matrix:
    """Stiffness ``K`` (2 n_nodes square, symmetric PSD) of the bonds where ``intact`` is True."""
    b = np.flatnonzero(intact)
    i, j = lattice.bonds[b, 0], lattice.bonds[b, 1]
    A = blocks[b]
    comp = np.arange(2)
    # dof index grids per bond: rows (2 x 2) for each of the four node pairings
    rows, cols, vals = [], [], []
    for p, q, sign in ((i, i, 1.0), (j, j, 1.0), (i, j, -1.0), (j, i, -1.0)):
        rows.append((2 * p[:, None, None] + comp[None, :, None]).repeat(2, axis=2))
        cols.append((2 * q[:, None, None] + comp[None, None, :]).repeat(2, axis=1))
        vals.append(sign * A)
    n = 2 * lattice.n_nodes
    K = sp.coo_matrix(
        (
            np.concatenate([v.ravel() for v in vals]),
            (np.concatenate([r.ravel() for r in rows]), np.concatenate([c.ravel() for c in cols])),
        ),
        shape=(n, n),
    ).tocsr()
    K.sum_duplicates()
    return K


def stiffness_operator(
    lattice: Lattice, blocks: np.ndarray, intact: np.ndarray
) -> Callable[[np.ndarray], np.ndarray]:
    """``x -> K x`` for the bonds where ``intact`` is True, bond by bond, without the matrix.

    ``x`` has one entry per dof (2 n_nodes) and the dtype of ``blocks``. The force of each
    intact bond, ``A_b (x_i - x_j)``, is summed onto its two nodes in the order of
    :attr:`~qbm_env.lattice.Lattice.node_bonds`. For the referee's extended precision: the
    sparse matrix of :func:`stiffness_matrix` would be assembled from 16 entries a bond of
    32 bytes each (about 1.5 GB at 1024 x 1024, several times that while it is sorted),
    where this holds a few arrays of two numbers a bond.
    """
    incidence = lattice.node_bonds
    bond = incidence.indices
    start = incidence.indptr[:-1]
    node = np.repeat(np.arange(lattice.n_nodes), np.diff(incidence.indptr))
    sign = np.where(lattice.bonds[bond, 0] == node, 1, -1).astype(blocks.dtype)[:, None]
    ends_i, ends_j = lattice.bonds[:, 0], lattice.bonds[:, 1]
    broken = ~np.asarray(intact, dtype=bool)

    def apply(x: np.ndarray) -> np.ndarray:
        u = x.reshape(-1, 2)
        d = u[ends_i] - u[ends_j]
        force = np.einsum("bkl,bl->bk", blocks, d)
        force[broken] = 0
        return np.add.reduceat(sign * force[bond], start, axis=0).ravel()

    return apply


def grip_displacement(lattice: Lattice, config: QBMConfig) -> np.ndarray:
    """Prescribed displacement of every node, shape (n_nodes, 2); zero off the grips.

    ``rigid``: column 0 at ``(0, 0)``, column ``W-1`` at ``(strain, 0)``. ``affine``: every grip
    node at ``(strain * p_x / (W - 1), 0)``.
    """
    u = np.zeros((lattice.n_nodes, 2))
    on_grip = lattice.grip != 0
    if config.grips == "rigid":
        u[lattice.grip == 1, 0] = config.strain
    else:
        u[on_grip, 0] = config.strain * lattice.node_pos[on_grip, 0] / (lattice.width - 1)
    return u


def bond_energy_of(
    lattice: Lattice, alpha: float, beta: float, u: np.ndarray, bonds: np.ndarray
) -> np.ndarray:
    """``V_b = alpha (d.r)^2 + beta (d.t)^2`` with ``d = u_i - u_j`` (u of shape (n_nodes, 2)).

    Computed from the projections, not as ``d^T A d``: the quadratic form loses
    ``eps * |d|^2`` to cancellation, far above the zero-energy floor of docs/model.md when a
    stress-free bond is displaced as a whole, while the projections stay exact to round-off.
    """
    d = u[lattice.bonds[bonds, 0]] - u[lattice.bonds[bonds, 1]]
    r = lattice.unit[bonds]
    along = d[:, 0] * r[:, 0] + d[:, 1] * r[:, 1]
    across = d[:, 1] * r[:, 0] - d[:, 0] * r[:, 1]
    return alpha * along**2 + beta * across**2
