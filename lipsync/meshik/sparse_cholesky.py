"""Sparse Cholesky factorisation ``P A P^T = L L^T`` of an SPD matrix, solving many right-hand sides.

:class:`SparseCholesky` orders the matrix by nested dissection (METIS, through pymetis), factors
it with an up-looking simplicial Cholesky (Davis, *Direct Methods for Sparse Linear Systems*,
2006, ch. 4) and solves the right-hand sides of a call in passes over ``L`` of up to
:data:`COLUMN_BLOCK` columns: each entry of ``L`` is read once a pass and applied to a
contiguous row of the right-hand sides, so the cost per column falls as columns are added (a
pass is bound by streaming ``L``). The numba kernels release the GIL, so threads solving
different right-hand sides run in parallel.

On the ICT-FaceKit head's Poisson system (25,865 unknowns) ``L`` has about 0.5 M nonzeros.
"""

import numpy as np
import scipy.sparse as sp
from numba import njit

from lipsync.errors import InputError


@njit(cache=True, nogil=True)
def _etree(Ap, Ai, n):
    """Elimination tree of a symmetric matrix given by its upper triangle (CSC)."""
    parent = np.full(n, -1, dtype=np.int64)
    ancestor = np.full(n, -1, dtype=np.int64)
    for k in range(n):
        for p in range(Ap[k], Ap[k + 1]):
            i = Ai[p]
            while i != -1 and i < k:
                nxt = ancestor[i]
                ancestor[i] = k
                if nxt == -1:
                    parent[i] = k
                i = nxt
    return parent


@njit(cache=True, nogil=True, inline="always")
def _ereach(Ap, Ai, k, parent, stack, mark):
    """Pattern of row k of L (columns < k) into ``stack[top:]`` in topological order."""
    n = len(parent)
    top = n
    mark[k] = k
    for p in range(Ap[k], Ap[k + 1]):
        i = Ai[p]
        if i > k:
            continue
        length = 0
        while mark[i] != k:
            stack[length] = i
            length += 1
            mark[i] = k
            i = parent[i]
        while length > 0:
            length -= 1
            top -= 1
            stack[top] = stack[length]
    return top


@njit(cache=True, nogil=True)
def _column_counts(Ap, Ai, parent, n):
    counts = np.ones(n, dtype=np.int64)
    stack = np.empty(n, dtype=np.int64)
    mark = np.full(n, -1, dtype=np.int64)
    for k in range(n):
        top = _ereach(Ap, Ai, k, parent, stack, mark)
        for q in range(top, n):
            counts[stack[q]] += 1
    return counts


@njit(cache=True, nogil=True)
def _factor(Ap, Ai, Ax, parent, Lp):
    """Up-looking Cholesky: columns of L in CSC (rows ascending, diagonal first).

    Returns the column at which the matrix was found not positive definite, or -1.
    """
    n = len(parent)
    Li = np.empty(Lp[n], dtype=np.int64)
    Lx = np.empty(Lp[n])
    nxt = Lp[:n].copy()
    x = np.zeros(n)
    stack = np.empty(n, dtype=np.int64)
    mark = np.full(n, -1, dtype=np.int64)
    for k in range(n):
        top = _ereach(Ap, Ai, k, parent, stack, mark)
        for p in range(Ap[k], Ap[k + 1]):
            if Ai[p] <= k:
                x[Ai[p]] = Ax[p]
        d = x[k]
        x[k] = 0.0
        for q in range(top, n):
            i = stack[q]
            lki = x[i] / Lx[Lp[i]]
            x[i] = 0.0
            for p in range(Lp[i] + 1, nxt[i]):
                x[Li[p]] -= Lx[p] * lki
            d -= lki * lki
            Li[nxt[i]] = k
            Lx[nxt[i]] = lki
            nxt[i] += 1
        if not d > 0.0:
            return Li, Lx, k
        Li[nxt[k]] = k
        Lx[nxt[k]] = np.sqrt(d)
        nxt[k] += 1
    return Li, Lx, -1


#: Right-hand sides solved per pass over L. Much wider, the work array outgrows the cache and a
#: column costs more (``python -m lipsync.bench meshik``: ``poisson_ms_per_column``).
COLUMN_BLOCK = 48


@njit(cache=True, nogil=True, inline="always")
def _gather_lower(Lp, Li, Lx, dinv, src, rows, minus, minus_rows, work, c0, rb, sq):
    """``work = src[rows] - minus[minus_rows]`` (columns ``c0:c0+rb``), then ``L y = work`` in place;
    ``sq[c0 + c] = |y_c|^2`` unless ``sq`` is empty."""
    n = len(Lp) - 1
    for j in range(n):
        s = rows[j]
        for c in range(rb):
            work[j, c] = src[s, c0 + c]
    if minus.shape[0]:
        for j in range(n):
            s = minus_rows[j]
            for c in range(rb):
                work[j, c] -= minus[s, c0 + c]
    norms = sq.shape[0] > 0
    if norms:
        for c in range(rb):
            sq[c0 + c] = 0.0
    for j in range(n):
        dj = dinv[j]
        for c in range(rb):
            work[j, c] *= dj
        if norms:
            for c in range(rb):
                sq[c0 + c] += work[j, c] * work[j, c]
        for p in range(Lp[j] + 1, Lp[j + 1]):
            i = Li[p]
            v = Lx[p]
            for c in range(rb):
                work[i, c] -= v * work[j, c]


@njit(cache=True, nogil=True, inline="always")
def _upper_row(Lp, Li, Lx, dinv, work, acc, rb, j):
    """Row ``j`` of ``L^T z = y`` in place in ``work`` (columns ``:rb``), the rows below it done."""
    for c in range(rb):
        acc[c] = work[j, c]
    for p in range(Lp[j] + 1, Lp[j + 1]):
        i = Li[p]
        v = Lx[p]
        for c in range(rb):
            acc[c] -= v * work[i, c]
    dj = dinv[j]
    for c in range(rb):
        work[j, c] = acc[c] * dj


@njit(cache=True, nogil=True)
def _solve(Lp, Li, Lx, dinv, src, rows, minus, minus_rows, out, work):
    """``work = src[rows] - minus[minus_rows]``; ``L y = work``; ``L^T z = y``; ``out[rows] = z``.

    ``minus`` is (n, r) or (0, r) for none. The right-hand sides of an unknown are one
    contiguous row of ``work``, so each entry of L is loaded once per block of columns and
    applied to all of them.
    """
    n = len(Lp) - 1
    r = src.shape[1]
    for c0 in range(0, r, COLUMN_BLOCK):
        rb = min(COLUMN_BLOCK, r - c0)
        _gather_lower(Lp, Li, Lx, dinv, src, rows, minus, minus_rows, work, c0, rb, np.empty(0))
        acc = np.empty(rb)
        for j in range(n - 1, -1, -1):
            _upper_row(Lp, Li, Lx, dinv, work, acc, rb, j)
            o = rows[j]
            for c in range(rb):
                out[o, c0 + c] = work[j, c]


@njit(cache=True, nogil=True)
def _lower_blocks(Lp, Li, Lx, dinv, src, rows, minus, minus_rows, yb, sq):
    """``yb[b] = L^-1 (src[rows] - minus[minus_rows])`` by blocks of columns, ``sq`` the columns'
    squared norms."""
    r = src.shape[1]
    rb = yb.shape[2]
    for b in range(yb.shape[0]):
        c0 = b * rb
        _gather_lower(Lp, Li, Lx, dinv, src, rows, minus, minus_rows, yb[b], c0, min(rb, r - c0), sq)


@njit(cache=True, nogil=True)
def _upper_blocks(Lp, Li, Lx, dinv, yb, r, cols, rows, out):
    """``L^T z = y`` in place in the blocks ``yb`` (of ``r`` columns in all) that hold one of
    ``cols``; ``out[rows, i] = z[cols[i]]``."""
    n = len(Lp) - 1
    rb = yb.shape[2]
    for b in range(yb.shape[0]):
        w = min(rb, r - b * rb)
        src = np.nonzero((cols >= b * rb) & (cols < b * rb + w))[0]
        if len(src) == 0:
            continue
        off = cols[src] - b * rb
        work = yb[b]
        acc = np.empty(w)
        for j in range(n - 1, -1, -1):
            _upper_row(Lp, Li, Lx, dinv, work, acc, w, j)
            o = rows[j]
            for q in range(len(src)):
                out[o, src[q]] = work[j, off[q]]


def nested_dissection(A):
    """Fill-reducing ordering of the symmetric sparse matrix ``A`` (n, n): permutation (n,) int."""
    import pymetis

    G = sp.csr_matrix(A, copy=True)
    G.setdiag(0)
    G.eliminate_zeros()
    G.sort_indices()
    if G.nnz == 0:
        return np.arange(A.shape[0], dtype=np.int64)
    adjacency = pymetis.CSRAdjacency(G.indptr.astype(np.int32), G.indices.astype(np.int32))
    perm = pymetis.nested_dissection(adjacency)
    # pymetis returns (perm, iperm); perm[i] is the original index of the i-th pivot
    return np.asarray(perm[0], dtype=np.int64)


class SparseCholesky:
    """``A = P^T L L^T P`` for a sparse symmetric positive definite ``A``.

    Parameters
    ----------
    A : (n, n) sparse matrix
        Symmetric positive definite; only its upper triangle is read.
    perm : (n,) int, optional
        Pivot order (``perm[i]`` = the original index of the i-th pivot); default
        :func:`nested_dissection`.
    name : str, optional
        Named in the error when ``A`` is not positive definite.

    Attributes
    ----------
    n : int
    perm_ : (n,) int
    nnz_ : int
        Nonzeros of ``L``.
    L_ : (n, n) scipy.sparse.csc_matrix
    """

    def __init__(self, A, perm=None, name=None):
        A = sp.csr_matrix(A)
        n = A.shape[0]
        if A.shape != (n, n):
            raise InputError(f"the matrix must be square, got {A.shape}", name)
        self.n = n
        self.perm_ = nested_dissection(A) if perm is None else np.asarray(perm, dtype=np.int64)
        Ap_ = sp.triu(A[self.perm_][:, self.perm_], format="csc")
        Ap_.sort_indices()
        Ap, Ai, Ax = Ap_.indptr.astype(np.int64), Ap_.indices.astype(np.int64), Ap_.data.astype(np.float64)
        parent = _etree(Ap, Ai, n)
        self._Lp = np.concatenate([[0], np.cumsum(_column_counts(Ap, Ai, parent, n))]).astype(np.int64)
        self._Li, self._Lx, bad = _factor(Ap, Ai, Ax, parent, self._Lp)
        if bad >= 0:
            raise InputError(f"matrix is not positive definite (pivot {bad}, row {self.perm_[bad]})", name)
        self.nnz_ = int(self._Lp[-1])
        self._Li = self._Li.astype(np.int32)
        self._dinv = 1.0 / self._Lx[self._Lp[:-1]]

    @property
    def L_(self):
        """The factor ``L`` (n, n) as a scipy CSC matrix: ``A[perm_][:, perm_] = L L^T``."""
        return sp.csc_matrix((self._Lx, self._Li, self._Lp), shape=(self.n, self.n))

    def solve(self, b):
        """Solve ``A x = b`` for b (n,) or (n, r): x of b's shape."""
        b = np.asarray(b, dtype=np.float64)
        if b.shape[0] != self.n:
            raise InputError(f"right-hand side has {b.shape[0]} rows, the matrix has {self.n}")
        b2 = np.ascontiguousarray(b.reshape(self.n, -1))
        x = np.empty(b2.shape)
        self.solve_rows(b2, np.arange(self.n), x)
        return x.reshape(b.shape)

    def solve_rows(self, src, rows, out, minus=None, work=None):
        """Solve ``A x = src[rows] - minus`` and write ``out[rows] = x``, without copies around it.

        Parameters
        ----------
        src, out : (N, r) float, C-contiguous
            Arrays holding the right-hand sides and receiving the solution in the rows
            ``rows`` (e.g. the free vertices of all vertices).
        rows : (n,) int
            Row of ``src``/``out`` of each unknown.
        minus : (n, r) float, C-contiguous, optional
            Subtracted from the right-hand sides (rows in unknown order).
        work : (n * min(r, COLUMN_BLOCK),) float, optional
            Scratch space (reused by callers to save page faults).
        """
        r = src.shape[1]
        picked = np.asarray(rows, dtype=np.int64)[self.perm_]
        m = np.zeros((0, r)) if minus is None else minus
        rb = min(r, COLUMN_BLOCK)
        w = np.empty((self.n, rb)) if work is None else work[:self.n * rb].reshape(self.n, rb)
        _solve(self._Lp, self._Li, self._Lx, self._dinv, src, picked, m, self.perm_, out, w)

    def lower_rows(self, src, rows, minus=None, out=None, block=COLUMN_BLOCK):
        """The first half of :meth:`solve_rows`: ``y = L^{-1} P (src[rows] - minus)``.

        ``y`` holds, for every right-hand side, what the second half
        (:meth:`upper_rows`) needs, and its squared norm is ``b^T A^{-1} b`` (``b`` the
        right-hand side), which is what an energy ``min_x x^T A x - 2 b^T x`` needs: so a caller
        can evaluate energies at half the cost of solves and finish the solves it keeps.

        Parameters
        ----------
        src : (N, r) float, C-contiguous
        rows : (n,) int
            Row of ``src`` of each unknown.
        minus : (n, r) float, C-contiguous, optional
            Subtracted from the right-hand sides (rows in unknown order).
        out : (ceil(r / rb), n, rb) float, optional
            Receives ``y``, by blocks of ``rb = min(r, block)`` columns.
        block : int
            Columns solved in a pass over ``L`` (e.g. the columns that belong together, so that
            each block of ``y`` holds them contiguously).

        Returns
        -------
        y : (ceil(r / rb), n, rb) float
            Column ``c`` of ``y`` is ``y[c // rb, :, c % rb]`` (rows in pivot order).
        sq : (r,) float
            ``|y_c|^2`` per column.
        """
        r = src.shape[1]
        shape = self.lower_shape(r, block)
        y = np.empty(shape) if out is None else out.reshape(shape)
        picked = np.asarray(rows, dtype=np.int64)[self.perm_]
        m = np.zeros((0, r)) if minus is None else minus
        sq = np.empty(r)
        _lower_blocks(self._Lp, self._Li, self._Lx, self._dinv, src, picked, m, self.perm_, y, sq)
        return y, sq

    def lower_shape(self, r, block=COLUMN_BLOCK):
        """The shape ``(ceil(r / rb), n, rb)``, ``rb = min(r, block)``, of :meth:`lower_rows`' ``y``
        for ``r`` right-hand sides (e.g. to size a reused ``out``)."""
        rb = min(r, block)
        return -(-r // rb), self.n, rb

    def upper_rows(self, y, r, columns, rows, out):
        """The second half of :meth:`solve_rows` for some columns of :meth:`lower_rows`'s ``y``:
        ``out[rows, i]`` = the solution of right-hand side ``columns[i]``.

        The blocks of ``y`` that hold one of ``columns`` are solved whole, in place (a column
        more in a pass costs little against another pass), so ``y`` is spent.

        Parameters
        ----------
        y : (nb, n, rb) float
            From :meth:`lower_rows` of ``r`` right-hand sides.
        r : int
        columns : (r',) int
        rows : (n,) int
            Row of ``out`` of each unknown.
        out : (N, r') float, C-contiguous
        """
        columns = np.asarray(columns, dtype=np.int64)
        picked = np.asarray(rows, dtype=np.int64)[self.perm_]
        _upper_blocks(self._Lp, self._Li, self._Lx, self._dinv, y, r, columns, picked, out)
