"""STESIndex: exact equality with dense STES top-m (random, clustered, tied and degenerate pools),
for both searches: the compiled one (numba) and the numpy one."""

import numpy as np
import pytest

from testbed.predict.selection import stes_scores, top_m
from testbed.predict.stes_index import STESIndex, compiled_available, kd_order

BACKENDS = [False, pytest.param(True, marks=pytest.mark.skipif(not compiled_available(), reason="numba missing"))]


@pytest.fixture(params=BACKENDS, ids=["numpy", "compiled"])
def compiled(request):
    return request.param

P = 3000  # above STESIndex.DENSE_BELOW: the block search runs


def walks(rng, n, t=9, spread=30.0, speed=0.5, noise=0.05):
    start = rng.uniform(0, spread, (n, 1, 2))
    vel = rng.normal(0, speed, (n, 1, 2))
    return start + vel * np.arange(t)[None, :, None] + rng.normal(0, noise, (n, t, 2))


def clustered(rng, n, t=9, clusters=12):
    """Few places and headings, tiny jitter: many near-equal scores."""
    centres = walks(rng, clusters, t)
    return centres[rng.integers(0, clusters, n)] + rng.normal(0, 0.01, (n, t, 2))


def assert_same_as_dense(pool, queries, m, compiled, block=32, threads=None):
    index = STESIndex(pool, block=block, compiled=compiled, threads=threads)
    dense = stes_scores(queries, pool)
    want = top_m(dense, m)
    got, val = index.select(queries, m, return_scores=True)
    np.testing.assert_array_equal(got, want)
    np.testing.assert_allclose(val, np.take_along_axis(dense, want, 1), atol=1e-9)


@pytest.mark.parametrize("m", [1, 8, 32])
def test_random_pool(m, compiled):
    rng = np.random.default_rng(m)
    pool = walks(rng, P)
    queries = np.concatenate([walks(rng, 10), pool[rng.integers(0, P, 5)] + 0.02])
    assert_same_as_dense(pool, queries, m, compiled)
    assert_same_as_dense(pool, queries, m, compiled, threads=3)  # query slices on threads


@pytest.mark.parametrize("block", [16, 128])
def test_clustered_pool_and_block_sizes(block, compiled):
    rng = np.random.default_rng(block)
    pool = clustered(rng, P)
    queries = np.concatenate([clustered(rng, 8), walks(rng, 4)])  # inside and outside the clusters
    assert_same_as_dense(pool, queries, 8, compiled, block)


def test_ties_with_duplicates_prefer_lower_index(compiled):
    rng = np.random.default_rng(7)
    pool = walks(rng, P)
    queries = walks(rng, 6)
    nearest = top_m(stes_scores(queries, pool), 1)[:, 0]
    for i, j in enumerate(nearest):  # 12 exact copies of each query's best match, spread over the pool
        pool[rng.choice(P, 12, replace=False)] = pool[j]
    assert_same_as_dense(pool, queries, 8, compiled)
    got = STESIndex(pool, block=32, compiled=compiled).select(queries, 8)
    scores = stes_scores(queries, pool)
    for i in range(len(queries)):  # the 8 chosen are the 8 lowest indices among the tied copies
        best = np.flatnonzero(scores[i] == scores[i].max())
        assert len(best) >= 8 and sorted(got[i]) == sorted(best[:8])
        assert list(got[i][::-1]) == sorted(got[i])  # lower index = more similar = later


def test_degenerate_pools(compiled):
    rng = np.random.default_rng(3)
    one = walks(rng, 1)
    shifted = one + rng.uniform(0, 20, (P, 1, 2))  # identical velocities: velocity range 0
    queries = walks(rng, 4)
    assert_same_as_dense(shifted, queries, 8, compiled)
    same = np.repeat(one, P, axis=0)  # everything identical: all scores 0, lowest indices win
    got = STESIndex(same, block=64, compiled=compiled).select(queries, 5)
    np.testing.assert_array_equal(got, np.tile([4, 3, 2, 1, 0], (4, 1)))


def test_shapes_and_errors(compiled):
    rng = np.random.default_rng(4)
    index = STESIndex(walks(rng, P), compiled=compiled)
    assert index.select(walks(rng, 3), 0).shape == (3, 0)
    assert index.select(walks(rng, 0), 5).shape == (0, 5)
    assert index.nbytes > 0
    with pytest.raises(ValueError, match="steps"):
        index.select(walks(rng, 2, t=8), 3)
    with pytest.raises(ValueError, match="block"):
        STESIndex(walks(rng, 10), block=0)


def test_kd_order_is_a_permutation_of_compact_leaves():
    rng = np.random.default_rng(5)
    key = rng.normal(size=(1000, 3)) * [10.0, 1.0, 0.1]
    order = kd_order(key, 64)
    assert sorted(order) == list(range(1000))
    leaves = key[order[:960]].reshape(15, 64, 3)
    spread = (leaves.max(1) - leaves.min(1))[:, 0]
    assert spread.mean() < 0.25 * (key[:, 0].max() - key[:, 0].min())  # leaves split the wide axis


def test_top_m_boundary_ties_take_lower_indices():
    s = np.array([[0.5, 0.9, 0.5, 0.5, 0.1, 0.5]])
    assert list(top_m(s, 3)[0]) == [2, 0, 1]  # of the four 0.5s, indices 0 and 2; index 0 counts as closer
    assert list(top_m(np.zeros((1, 6)), 4)[0]) == [3, 2, 1, 0]


def test_m_larger_than_a_block(compiled):
    rng = np.random.default_rng(11)
    pool = walks(rng, P)
    assert_same_as_dense(pool, walks(rng, 5), 300, compiled, block=16)  # seeds many blocks


def test_compiled_switch(monkeypatch):
    from testbed import compiled_kernels
    import testbed.predict.stes_index as stes_index

    monkeypatch.setitem(compiled_kernels._LOADED, stes_index._MODULE, None)  # as without numba or with TESTBED_NUMBA=0
    assert not stes_index.compiled_available()
    index = STESIndex(walks(np.random.default_rng(0), P))
    assert not index.compiled
    with pytest.raises(ValueError, match="numba"):
        STESIndex(walks(np.random.default_rng(0), P), compiled=True)


@pytest.mark.skipif(not compiled_available(), reason="numba missing")
@pytest.mark.parametrize("size", [500, P])
def test_scan_of_every_row_equals_dense(size):
    """tree=False (and small pools, with numba): every query scans every row in compiled code."""
    rng = np.random.default_rng(size)
    pool = clustered(rng, size)
    queries = np.concatenate([clustered(rng, 6), walks(rng, 4)])
    dense = stes_scores(queries, pool)
    for m in (1, 8, 40):
        got, val = STESIndex(pool, tree=False, threads=2).select(queries, m, return_scores=True)
        np.testing.assert_array_equal(got, top_m(dense, m))
        np.testing.assert_allclose(val, np.take_along_axis(dense, got, 1), atol=1e-9)
    with pytest.raises(ValueError, match="numba"):
        STESIndex(pool if size >= STESIndex.DENSE_BELOW else walks(rng, P), compiled=False, tree=False)


@pytest.mark.skipif(not compiled_available() or not hasattr(__import__("os"), "fork"), reason="numba or fork missing")
def test_threaded_search_works_in_a_forked_child():
    """The search's thread pool is per process: a child forked after the parent used it must not
    wait on the parent's threads (which a fork does not copy)."""
    import multiprocessing as mp

    rng = np.random.default_rng(2)
    pool, queries = walks(rng, P), walks(rng, 6)
    index = STESIndex(pool, threads=2)
    want = index.select(queries, 8)  # creates the parent's pool of threads
    ctx = mp.get_context("fork")
    with ctx.Pool(1) as workers:
        got = workers.apply_async(index.select, (queries, 8)).get(timeout=60)
    np.testing.assert_array_equal(got, want)
