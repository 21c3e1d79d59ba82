"""Tests for lipsync.meshik.sparse_cholesky: factor and solves against scipy on mesh-like SPD matrices."""

from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as sla
from numpy.testing import assert_allclose

from lipsync.errors import InputError
from lipsync.meshik.sparse_cholesky import SparseCholesky, nested_dissection


def grid_laplacian(nx=30, ny=20, shift=1e-2, seed=0):
    """SPD matrix of a 2-D grid (a mesh Laplacian with random positive edge weights + shift I)."""
    rng = np.random.default_rng(seed)
    idx = np.arange(nx * ny).reshape(ny, nx)
    edges = np.concatenate([np.stack([idx[:, :-1].ravel(), idx[:, 1:].ravel()], 1),
                            np.stack([idx[:-1].ravel(), idx[1:].ravel()], 1),
                            np.stack([idx[:-1, :-1].ravel(), idx[1:, 1:].ravel()], 1)])
    w = rng.uniform(0.5, 2.0, len(edges))
    n = nx * ny
    W = sp.coo_matrix((w, (edges[:, 0], edges[:, 1])), shape=(n, n))
    W = W + W.T
    return (sp.diags(np.asarray(W.sum(axis=1)).ravel() + shift) - W).tocsr()


def test_factor_reproduces_the_permuted_matrix():
    A = grid_laplacian()
    ch = SparseCholesky(A)
    assert np.array_equal(np.sort(ch.perm_), np.arange(A.shape[0]))
    Ap = A[ch.perm_][:, ch.perm_].toarray()
    L = ch.L_.toarray()
    assert np.allclose(np.triu(L, 1), 0)
    assert_allclose(L @ L.T, Ap, atol=1e-12)
    assert ch.nnz_ == ch.L_.nnz


def test_nested_dissection_reduces_fill_against_the_natural_order():
    A = grid_laplacian(60, 60)
    nd = SparseCholesky(A).nnz_
    natural = SparseCholesky(A, perm=np.arange(A.shape[0])).nnz_
    assert nd < 0.6 * natural


@pytest.mark.parametrize("r", [1, 3, 24, 100])  # 100: more than one block of columns
def test_solve_matches_scipy(r):
    A = grid_laplacian()
    b = np.random.default_rng(r).normal(size=(A.shape[0], r))
    x = SparseCholesky(A).solve(b)
    assert_allclose(x, sla.spsolve(A.tocsc(), b).reshape(x.shape), rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("r", [5, 100])
def test_lower_half_gives_the_gram_matrix_of_the_solutions(r):
    A = grid_laplacian()
    b = np.random.default_rng(r).normal(size=(A.shape[0], r))
    ch = SparseCholesky(A)
    y, sq = ch.lower_rows(b, np.arange(A.shape[0]), block=5)
    assert y.shape == (r // 5, A.shape[0], 5) == ch.lower_shape(r, block=5)
    assert ch.lower_shape(7, block=5) == (2, A.shape[0], 5)
    y = y.transpose(1, 0, 2).reshape(A.shape[0], r)
    assert_allclose(y.T @ y, b.T @ ch.solve(b), rtol=1e-10, atol=1e-12)
    assert_allclose(ch.L_ @ y, b[ch.perm_], atol=1e-12)
    assert_allclose(sq, np.einsum("ic,ic->c", y, y), rtol=1e-12)


@pytest.mark.parametrize("r", [7, 100])  # 100: three blocks of columns
def test_halves_solve_the_chosen_columns(r):
    A = grid_laplacian()
    n = A.shape[0]
    rng = np.random.default_rng(r)
    rows = rng.permutation(n + 20)[:n]
    src = rng.normal(size=(n + 20, r))
    minus = rng.normal(size=(n, r))
    ch = SparseCholesky(A)
    y, sq = ch.lower_rows(src, rows, minus=minus)
    b = src[rows] - minus
    x = ch.solve(b)
    assert_allclose(sq, np.einsum("ic,ic->c", b, x), rtol=1e-10)
    columns = np.array([r - 1, 0, r // 2])
    out = np.full((n + 20, 3), 7.0)
    ch.upper_rows(y, r, columns, rows, out)
    assert_allclose(out[rows], x[:, columns], rtol=1e-10, atol=1e-12)
    assert np.all(out[np.setdiff1d(np.arange(n + 20), rows)] == 7.0)


def test_solve_of_a_vector_keeps_its_shape():
    A = grid_laplacian()
    b = np.random.default_rng(1).normal(size=A.shape[0])
    x = SparseCholesky(A).solve(b)
    assert x.shape == b.shape
    assert_allclose(A @ x, b, atol=1e-10)


def test_any_order_gives_the_same_solution():
    A = grid_laplacian()
    b = np.random.default_rng(2).normal(size=(A.shape[0], 4))
    rev = np.arange(A.shape[0])[::-1].copy()
    assert_allclose(SparseCholesky(A, perm=rev).solve(b), SparseCholesky(A).solve(b), rtol=1e-10, atol=1e-12)


def test_solve_rows_reads_and_writes_only_its_rows():
    A = grid_laplacian()
    n = A.shape[0]
    rng = np.random.default_rng(3)
    rows = rng.permutation(n + 50)[:n]  # unknowns live in rows of a larger array
    src = rng.normal(size=(n + 50, 6))
    minus = rng.normal(size=(n, 6))
    out = np.full((n + 50, 6), 7.0)
    SparseCholesky(A).solve_rows(src, rows, out, minus=minus, work=np.empty(n * 6 + 10))
    assert_allclose(A @ out[rows], src[rows] - minus, atol=1e-10)
    others = np.setdiff1d(np.arange(n + 50), rows)
    assert np.all(out[others] == 7.0)


def test_threads_solve_side_by_side():
    A = grid_laplacian(60, 40)
    ch = SparseCholesky(A)
    rng = np.random.default_rng(4)
    bs = [rng.normal(size=(A.shape[0], 12)) for _ in range(6)]
    alone = [ch.solve(b) for b in bs]
    with ThreadPoolExecutor(2) as pool:
        together = list(pool.map(ch.solve, bs))
    for a, t in zip(alone, together):
        assert np.array_equal(a, t)


def test_diagonal_matrix_needs_no_ordering():
    A = sp.diags(np.arange(1.0, 6.0))
    assert np.array_equal(nested_dissection(A), np.arange(5))
    assert_allclose(SparseCholesky(A).solve(np.ones(5)), 1 / np.arange(1.0, 6.0))


def test_indefinite_matrix_is_an_error():
    A = grid_laplacian(shift=0.0)  # singular: constants are in its null space
    A = A - sp.identity(A.shape[0]) * 1e-3
    with pytest.raises(InputError, match="head.obj: matrix is not positive definite"):
        SparseCholesky(A, name="head.obj")


def test_non_square_matrix_is_an_error():
    with pytest.raises(InputError, match="square"):
        SparseCholesky(sp.csr_matrix(np.ones((3, 4))))


def test_right_hand_side_of_the_wrong_length_is_an_error():
    ch = SparseCholesky(grid_laplacian())
    with pytest.raises(InputError, match="right-hand side has 5 rows"):
        ch.solve(np.ones(5))
