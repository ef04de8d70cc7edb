"""The Cholesky factor of the capacitance matrix, grown by bordering, stored in row blocks.

``M = L L^T`` (symmetric positive definite on the kept variables, see
:mod:`qbm_env.elastic.woodbury`). Rows of ``L`` are stored in blocks of ``BLOCK`` rows: block
``k`` is a dense ``BLOCK x (k + 1) BLOCK`` array whose row ``r`` holds row ``k BLOCK + r`` of
``L`` (zero right of the diagonal), so the factor takes about ``m^2 / 2`` doubles, as a
packed one. A triangular solve is a loop over the blocks: a matrix product with the part
left of the diagonal block (one BLAS call on a contiguous array) and a small triangular
solve. Several right-hand sides are solved in one pass over the factor, so bordering by
both components of a broken bond reads the factor once, not once per component.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg.blas as blas

BLOCK = 256
# A product with a few columns (the two components of a break) reads its matrix once only
# where a panel of it fits in the cache, so those go in panels of rows of about this size
PANEL_BYTES = 2 << 20


class BlockCholesky:
    """A lower-triangular factor ``L`` (n x n) that grows one row at a time.

    Besides the row blocks, each diagonal block is kept packed (its rows one after the
    other, which BLAS reads as the packed upper triangle of ``L^T``), so that a solve with
    a block of ``h`` filled rows costs ``h^2 / 2``, however large ``BLOCK`` is.
    """

    def __init__(self) -> None:
        self.n = 0
        self._blocks: list[np.ndarray] = []
        self._diag: list[np.ndarray] = []

    def _solve_diagonal(self, k: int, rhs: np.ndarray, transposed: bool) -> np.ndarray:
        """``D_k^-1 rhs`` (``D_k^-T rhs`` if ``transposed``) for ``rhs`` of (h,) or (h, r)."""
        h = len(rhs)
        ap = self._diag[k][: h * (h + 1) // 2]
        # the packed rows of D_k are the packed upper triangle U = D_k^T: D_k x = b is
        # U^T x = b (trans=1), D_k^T x = b is U x = b (trans=0)
        trans = 0 if transposed else 1
        if rhs.ndim == 1:
            return blas.dtpsv(h, ap, rhs, trans=trans)
        return np.stack([blas.dtpsv(h, ap, c, trans=trans) for c in rhs.T], axis=1)

    def solve_lower(self, b: np.ndarray, n: int | None = None) -> np.ndarray:
        """``L^-1 b`` for ``b`` of shape (n,) or (n, r); ``n``: the leading rows only."""
        n = self.n if n is None else n
        x = np.array(b, dtype=float)
        for k in range(-(-n // BLOCK)):
            lo = k * BLOCK
            h = min(BLOCK, n - lo)
            rhs = x[lo : lo + h]
            if lo:
                left = self._blocks[k][:h, :lo]
                step = _panel_rows(lo) if x.ndim == 2 else h
                for r in range(0, h, step):
                    rhs[r : r + step] -= left[r : r + step] @ x[:lo]
            x[lo : lo + h] = self._solve_diagonal(k, rhs, False)
        return x

    def solve_upper(self, y: np.ndarray, n: int | None = None) -> np.ndarray:
        """``L^-T y`` for ``y`` of shape (n,) or (n, r); ``n``: the leading rows only."""
        n = self.n if n is None else n
        w = np.array(y, dtype=float)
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

    @property
    def nbytes(self) -> int:
        """Bytes held by the blocks."""
        return sum(b.nbytes for b in self._blocks) + sum(d.nbytes for d in self._diag)


def _panel_rows(width: int) -> int:
    """Rows of a panel of ``width`` columns within ``PANEL_BYTES``: a power of two, 16 to BLOCK.

    OpenBLAS multiplies a matrix larger than the cache by two columns in about the time of
    two products by one (it packs the matrix); panels that fit take about one (measured:
    256 x 5120 by 2 columns, 1019 us whole, 478 us in panels of 64 rows, 422 us for one
    column).
    """
    rows = BLOCK
    while rows > 16 and 8 * rows * width > PANEL_BYTES:
        rows //= 2
    return rows
