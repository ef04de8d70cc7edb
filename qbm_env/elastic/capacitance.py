"""The Cholesky factor of the capacitance matrix, grown by bordering.

``M = L L^T`` (symmetric positive definite on the kept variables, see
:mod:`qbm_env.elastic.woodbury`). Up to ``PACKED_ROWS`` rows, ``L`` is one packed array (its
rows one after the other, which BLAS reads as the packed upper triangle of ``L^T``), and a
triangular solve is one BLAS call. Beyond, the rows are stored in blocks of ``BLOCK`` rows:
block ``k`` is a dense ``BLOCK x (k + 1) BLOCK`` array whose row ``r`` holds row
``k BLOCK + r`` of ``L`` (zero right of the diagonal), so the factor still takes about
``m^2 / 2`` doubles, and a triangular solve is a loop over the blocks: a matrix-vector
product with the part left of the diagonal block (one BLAS call on a contiguous array) and a
small packed solve of the diagonal block. The packed solve streams the factor row by row,
the blocked one block by block: on small factors the single call wins (no loop, no
per-block calls), on large ones the blocked products read memory faster (measured,
docs/solvers.md). Several right-hand sides (the two components of a broken bond) go
through each block one after the other, so the second one finds the block in the cache.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg.blas as blas

BLOCK = 256
# rows held packed before the factor moves to blocks
PACKED_ROWS = 2048


class BlockCholesky:
    """A lower-triangular factor ``L`` (n x n) that grows one row at a time.

    Packed up to ``PACKED_ROWS`` rows, then in row blocks (module doc). Besides the row
    blocks, each diagonal block is kept packed, so that a solve with a block of ``h``
    filled rows costs ``h^2 / 2``, however large ``BLOCK`` is.
    """

    def __init__(self) -> None:
        self.n = 0
        # the packed rows (None once the factor is in blocks), grown by doubling
        self._packed: np.ndarray | None = np.zeros(0)
        self._blocks: list[np.ndarray] = []
        self._diag: list[np.ndarray] = []

    def _solve_diagonal(self, k: int, rhs: np.ndarray, transposed: bool) -> np.ndarray:
        """``D_k^-1 rhs`` (``D_k^-T rhs`` if ``transposed``) for ``rhs`` of shape (h,)."""
        h = len(rhs)
        ap = self._diag[k][: h * (h + 1) // 2]
        # the packed rows of D_k are the packed upper triangle U = D_k^T: D_k x = b is
        # U^T x = b (trans=1), D_k^T x = b is U x = b (trans=0)
        return blas.dtpsv(h, ap, rhs, trans=0 if transposed else 1)

    def solve_lower(self, b: np.ndarray, n: int | None = None) -> np.ndarray:
        """``L^-1 b`` for ``b`` of shape (n,) or (n, r); ``n``: the leading rows only.

        Several right-hand sides go through each block together, one matrix-vector product
        each: OpenBLAS's matrix product with two or three columns takes up to three times as
        long as that many products with one (measured, docs/solvers.md), and the second
        product finds the block in the cache.
        """
        n = self.n if n is None else n
        # one contiguous row per right-hand side
        xt = np.array(b.T if b.ndim == 2 else b[None, :], dtype=float)
        if self._packed is not None:
            if n:
                ap = self._packed[: n * (n + 1) // 2]
                for x in xt:  # L x = b is U^T x = b for the packed U = L^T
                    x[:] = blas.dtpsv(n, ap, x, trans=1, overwrite_x=1)
            return xt.T if b.ndim == 2 else xt[0]
        for k in range(-(-n // BLOCK)):
            lo = k * BLOCK
            h = min(BLOCK, n - lo)
            left = self._blocks[k][:h, :lo]
            for x in xt:
                rhs = x[lo : lo + h]
                if lo:
                    rhs -= left @ x[:lo]
                x[lo : lo + h] = self._solve_diagonal(k, rhs, False)
        return xt.T if b.ndim == 2 else xt[0]

    def solve_upper(self, y: np.ndarray, n: int | None = None) -> np.ndarray:
        """``L^-T y`` for ``y`` of shape (n,) or (n, r); ``n``: the leading rows only."""
        n = self.n if n is None else n
        if np.ndim(y) == 2:
            return np.stack([self.solve_upper(c, n) for c in np.asarray(y).T], axis=1)
        w = np.array(y, dtype=float)
        if self._packed is not None:
            if n:
                w = blas.dtpsv(n, self._packed[: n * (n + 1) // 2], w, trans=0, overwrite_x=1)
            return w
        for k in range(-(-n // BLOCK) - 1, -1, -1):
            lo = k * BLOCK
            h = min(BLOCK, n - lo)
            w[lo : lo + h] = self._solve_diagonal(k, w[lo : lo + h], True)
            if lo:
                w[:lo] -= self._blocks[k][:h, :lo].T @ w[lo : lo + h]
        return w

    def append(self, row: np.ndarray, pivot: float) -> None:
        """Border ``L`` by the row ``[row, pivot]`` (``row`` of length n)."""
        n = self.n
        if self._packed is not None:
            if n < PACKED_ROWS:
                start = n * (n + 1) // 2
                if start + n + 1 > len(self._packed):
                    full = PACKED_ROWS * (PACKED_ROWS + 1) // 2
                    grown = np.zeros(min(max(2 * len(self._packed), 64, start + n + 1), full))
                    grown[:start] = self._packed[:start]
                    self._packed = grown
                self._packed[start : start + n] = row
                self._packed[start + n] = pivot
                self.n = n + 1
                return
            self._to_blocks()
        k, r = divmod(n, BLOCK)
        if k == len(self._blocks):
            self._blocks.append(np.zeros((BLOCK, (k + 1) * BLOCK)))
            self._diag.append(np.zeros(BLOCK * (BLOCK + 1) // 2))
        blk = self._blocks[k]
        blk[r, :n] = row
        blk[r, n] = pivot
        lo = k * BLOCK
        start = r * (r + 1) // 2
        self._diag[k][start : start + r + 1] = blk[r, lo : n + 1]
        self.n = n + 1

    def _to_blocks(self) -> None:
        """Move the packed rows into row blocks (once, when the factor outgrows the packing)."""
        packed, n = self._packed, self.n
        assert packed is not None
        self._packed = None
        self.n = 0
        for r in range(n):
            start = r * (r + 1) // 2
            self.append(packed[start : start + r], float(packed[start + r]))

    def dense(self) -> np.ndarray:
        """``L`` as a dense ``n x n`` array (for inspection: it takes twice the factor's memory)."""
        n = self.n
        L = np.zeros((n, n))
        if self._packed is not None:
            rows, cols = np.tril_indices(n)
            L[rows, cols] = self._packed[: n * (n + 1) // 2]  # row by row, as packed
            return L
        for k, blk in enumerate(self._blocks):
            lo = k * BLOCK
            h = min(BLOCK, n - lo)
            L[lo : lo + h, : lo + h] = blk[:h, : lo + h]
        return L

    @property
    def nbytes(self) -> int:
        """Bytes held by the packed rows or the blocks."""
        packed = 0 if self._packed is None else self._packed.nbytes
        return packed + sum(b.nbytes for b in self._blocks) + sum(d.nbytes for d in self._diag)
