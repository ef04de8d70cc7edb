"""Green's function columns of the periodic lattice by a Fourier transform along the period.

The intact periodic lattice is invariant under a shift by two rows, so its free stiffness
``K0`` (grips eliminated) is block circulant over the ``N = H/2`` cells of two rows each:
``(K0 u)_s = A0 u_s + A1 u_{s+1} + A1^T u_{s-1}`` with ``A0`` the couplings inside a cell and
``A1`` those from a cell to the one above (the rule wraps round, so ``N = 1`` and ``N = 2``
are no special case). A Fourier transform over the cell index ``s`` splits it into ``N``
independent Bloch matrices

    K(theta) = A0 + exp(i theta) A1 + exp(-i theta) A1^T,    theta = 2 pi j / N,

Hermitian positive definite (``K0`` is, and the transform is unitary). With the free
degrees of freedom of a cell ordered by column (four per column: two nodes, two
components) every bond joins neighbouring columns, so each ``K(theta)`` is banded with a
half-bandwidth of 5: a banded Cholesky factorisation (LAPACK ``zpbtrf``) costs ``O(W)``
per mode, and a solve with a right-hand side given in real space costs a real FFT over the
cells plus ``O(W)`` per mode. Nothing of the size of the 2-D lattice is factorised: the
set-up is ``O(W H)`` and about 40 bytes a node, against seconds to minutes and about 7 KiB a
node for a sparse factorisation of ``K0``. ``K(-theta)`` is the complex conjugate of
``K(theta)``, so the modes ``j = 0 .. N/2`` suffice (``numpy.fft.rfft``/``irfft``).

Every solve gets one step of iterative refinement with the residual formed in real space
from the sparse ``K0``, as the sparse-factorisation path had.
"""

from __future__ import annotations

import numpy as np
import scipy.fft as fft
import scipy.linalg.lapack as lapack
import scipy.sparse as sp

from qbm_env.elastic.stiffness import bond_blocks, stiffness_matrix
from qbm_env.lattice import Lattice, build_lattice

# cells of the auxiliary lattice the blocks A0, A1 are read from: with three cells the
# couplings to the cell above and to the one below are distinct entries
_AUX_CELLS = 3


def _cell_dofs(width: int, cell: int) -> np.ndarray:
    """Global dofs of the free nodes of ``cell`` (rows ``2 cell``, ``2 cell + 1``).

    Ordered by column ``c = 1 .. W-2``, then row in the cell, then component, so that
    ``index = 4 (c - 1) + 2 rr + a``.
    """
    c = np.arange(1, width - 1)
    rr = np.arange(2)
    a = np.arange(2)
    node = (2 * cell + rr[None, :, None]) * width + c[:, None, None]
    return (2 * node + a[None, None, :]).ravel()


class BlochSolver:
    """Solves ``K0 x = f`` for the intact periodic lattice, one Bloch mode at a time.

    Parameters
    ----------
    lattice : Lattice
        Periodic, even height.
    alpha, beta : float
        Spring constants (the solvers pass model units, ``alpha = 1``).

    Attributes
    ----------
    free_dofs : numpy.ndarray
        The global dofs of the free nodes, cell by cell (``N x 4 (W - 2)``).
    """

    def __init__(self, lattice: Lattice, alpha: float, beta: float) -> None:
        if lattice.boundary != "periodic" or lattice.height % 2:
            raise ValueError(
                f"BlochSolver needs a periodic lattice of even height, got boundary="
                f"{lattice.boundary!r}, height={lattice.height}"
            )
        W, H = lattice.width, lattice.height
        self.width, self.height = W, H
        self.n_cells = H // 2
        self.n_cell_dofs = 4 * (W - 2)
        aux = build_lattice(W, 2 * _AUX_CELLS, "periodic")
        K_aux = stiffness_matrix(aux, bond_blocks(aux, alpha, beta), np.ones(aux.n_bonds, bool))
        d0, d1 = _cell_dofs(W, 0), _cell_dofs(W, 1)
        A0 = sp.coo_matrix(K_aux[d0][:, d0])
        A1 = sp.coo_matrix(K_aux[d0][:, d1])
        n = self.n_cell_dofs
        self.n_modes = self.n_cells // 2 + 1
        theta = 2.0 * np.pi * np.arange(self.n_modes) / self.n_cells
        phase = np.exp(1j * theta)
        # entries (row, col, value, phase) of K(theta): A0, e^{i theta} A1, e^{-i theta} A1^T
        rows = np.concatenate([A0.row, A1.row, A1.col])
        cols = np.concatenate([A0.col, A1.col, A1.row])
        vals = np.concatenate([A0.data, A1.data, A1.data])
        kind = np.concatenate(
            [np.zeros(A0.nnz, int), np.ones(A1.nnz, int), np.full(A1.nnz, 2, dtype=int)]
        )
        upper = rows <= cols
        rows, cols, vals, kind = rows[upper], cols[upper], vals[upper], kind[upper]
        self.bandwidth = int((cols - rows).max()) if len(rows) else 0
        kd = self.bandwidth
        phases = np.stack([np.ones(self.n_modes), phase, phase.conj()])  # (3, n_modes)
        band = np.zeros((self.n_modes, kd + 1, n), dtype=complex)
        flat = (kd + rows - cols) * n + cols
        for m in range(self.n_modes):
            np.add.at(band[m].reshape(-1), flat, vals * phases[kind, m])
        # K(theta) is Hermitian positive definite (a unitary block of the SPD K0)
        self._factors = []
        for m in range(self.n_modes):
            factor, info = lapack.zpbtrf(band[m], lower=0)
            if info != 0:
                raise np.linalg.LinAlgError(f"Bloch mode {m}: not positive definite ({info})")
            self._factors.append(factor)
        self.free_dofs = np.concatenate([_cell_dofs(W, s) for s in range(self.n_cells)])
        self._A0, self._A1, self._A1T = A0.tocsr(), A1.tocsr(), A1.T.tocsr()
        self._K_aux = K_aux

    def _solve_modes(self, rhs_hat: np.ndarray) -> np.ndarray:
        """Solve every mode: ``rhs_hat`` (n_cell_dofs, n_modes, k) complex, in place."""
        for m, factor in enumerate(self._factors):
            x, info = lapack.zpbtrs(factor, rhs_hat[:, m], lower=0)
            if info != 0:
                raise np.linalg.LinAlgError(f"Bloch mode {m}: zpbtrs failed ({info})")
            rhs_hat[:, m] = x
        return rhs_hat

    def _solve_cells(self, f: np.ndarray) -> np.ndarray:
        """``K0^-1 f`` for ``f`` (n_cell_dofs, n_cells, k) real: transform, solve, back."""
        f_hat = fft.rfft(f, axis=1)
        return fft.irfft(self._solve_modes(f_hat), n=self.n_cells, axis=1)

    def apply(self, x: np.ndarray) -> np.ndarray:
        """``K0 x`` for ``x`` (n_cell_dofs, n_cells, k), from the cell blocks (no 2-D matrix)."""
        n, N, k = x.shape
        y = self._A0 @ x.reshape(n, N * k)
        y += self._A1 @ np.roll(x, -1, axis=1).reshape(n, N * k)  # x_{s+1}
        y += self._A1T @ np.roll(x, 1, axis=1).reshape(n, N * k)  # x_{s-1}
        return y.reshape(n, N, k)

    def _refine(self, f: np.ndarray, x: np.ndarray) -> np.ndarray:
        """One step of iterative refinement of ``x`` (both (n_cell_dofs, n_cells, k))."""
        return x + self._solve_cells(f - self.apply(x))

    def row0_responses(self, columns: np.ndarray) -> np.ndarray:
        """Responses to unit forces on the row-0 nodes of ``columns`` (each in ``1 .. W-2``).

        Returns ``out[k, p, a, b]`` (len(columns), n_nodes, 2, 2): displacement ``a`` of node
        ``p`` under a unit force ``b`` on node ``(0, columns[k])``; zero on the grips.
        """
        columns = np.asarray(columns, dtype=np.int64)
        k = len(columns)
        n, N, W = self.n_cell_dofs, self.n_cells, self.width
        f0 = np.zeros((n, 2 * k))
        for b in range(2):
            f0[4 * (columns - 1) + b, 2 * np.arange(k) + b] = 1.0
        # a unit force in cell 0 transforms to the same vector in every mode
        rhs_hat = np.empty((n, self.n_modes, 2 * k), dtype=complex)
        rhs_hat[:] = f0[:, None, :]
        x = fft.irfft(self._solve_modes(rhs_hat), n=N, axis=1)
        f = np.zeros((n, N, 2 * k))
        f[:, 0] = f0
        x = self._refine(f, x)
        # x[4 (c - 1) + 2 rr + a, s, 2 kk + b] -> out[kk, (2 s + rr) W + c, a, b]
        x = x.reshape(W - 2, 2, 2, N, k, 2).transpose(4, 3, 1, 0, 2, 5)
        out = np.zeros((k, self.height, W, 2, 2))
        out[:, :, 1 : W - 1] = x.reshape(k, 2 * N, W - 2, 2, 2)
        return out.reshape(k, self.height * W, 2, 2)

    def solve(self, f: np.ndarray) -> np.ndarray:
        """``K0^-1 f`` unrefined, ``f`` of shape (2 n_nodes,) (grip entries ignored).

        Returns the displacement, shape (2 n_nodes,), zero on the grips.
        """
        N, n = self.n_cells, self.n_cell_dofs
        cells = f[self.free_dofs].reshape(N, n).T[:, :, None]
        x = self._solve_cells(np.ascontiguousarray(cells))
        u = np.zeros(len(f))
        u[self.free_dofs] = x[:, :, 0].T.reshape(-1)
        return u

    def intact_displacement(self, u_grip: np.ndarray) -> np.ndarray:
        """The intact equilibrium ``u0`` (n_nodes, 2) for the grip displacement ``u_grip``.

        Both grip kinds of docs/model.md hold a displacement that repeats every two rows,
        so the grip force repeats in every cell and only the mode ``theta = 0`` carries it:
        one banded solve of one cell, refined once, then repeated.
        """
        W, N = self.width, self.n_cells
        u_grip = np.asarray(u_grip, dtype=float)
        if not np.array_equal(u_grip, np.tile(u_grip[: 2 * W], (N, 1))):
            raise ValueError("the grip displacement must repeat every two rows")
        aux = build_lattice(W, 2 * _AUX_CELLS, "periodic")
        u_aux = np.tile(u_grip[: 2 * W], (_AUX_CELLS, 1)).ravel()
        on_grip = np.repeat(aux.grip != 0, 2)
        f_cell = -(self._K_aux @ np.where(on_grip, u_aux, 0.0))[_cell_dofs(W, 0)]
        x = lapack.zpbtrs(self._factors[0], f_cell.astype(complex)[:, None], lower=0)[0].real
        f = np.repeat(f_cell[:, None, None], N, axis=1)
        x = self._refine(f, np.repeat(x[:, None], N, axis=1))
        u = u_grip.copy()
        # free_dofs lists cell after cell: x[:, s] is cell s
        u.reshape(-1)[self.free_dofs] = x[:, :, 0].T.reshape(-1)
        return u
