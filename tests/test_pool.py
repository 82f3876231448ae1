import numpy as np
import pytest

from testbed.data.tracks import Tracks
from testbed.data.windows import WindowSet, extract_windows
from testbed.predict.pool import ExamplePool


def windows_at(origins, t0=0, t_obs=9, t_pred=12, n=2, ids=None):
    """Straight-walking primaries whose last observed position is ``origins`` (W, 2)."""
    origins = np.asarray(origins, float)
    W, T = len(origins), t_obs + t_pred
    steps = (np.arange(T) - (t_obs - 1))[None, :, None] * np.array([0.4, 0.0])
    traj = np.zeros((W, n, T, 2), np.float32)
    traj[:, 0] = origins[:, None] + steps
    mask = np.zeros((W, n, T), bool)
    mask[:, 0] = True
    t0 = np.broadcast_to(np.asarray(t0, np.int64), (W,))
    ids = np.arange(W) if ids is None else ids
    return WindowSet(traj, mask, ids, t0, np.zeros(W, np.int64), ["s"], t_obs)


def test_causality_rejects_incomplete_and_hides_future():
    pool = ExamplePool(capacity=100)
    w = windows_at([[0, 0], [1, 1]], t0=[0, 5])  # end steps 20, 25
    with pytest.raises(ValueError, match="only completed windows"):
        pool.add(w, now=22)
    pool.add(w.subset([0]), now=20)
    pool.add(w.subset([1]), now=30)
    assert list(pool.entered) == [20, 30]
    for t in range(15, 35):
        vis = pool.visible(t)
        assert (pool.end_step[vis] <= t).all()
        assert (pool.entered[vis] <= t).all()
    assert list(pool.visible(25)) == [0] and list(pool.visible(30)) == [0, 1]


def test_offline_add_enters_at_window_end():
    tr = Tracks(np.cumsum(np.ones((30, 2, 2)) * 0.3, 0), np.ones((30, 2), bool), [7, 8])
    w = extract_windows(tr)
    pool = ExamplePool()
    pool.add(w)
    np.testing.assert_array_equal(pool.entered, w.end_step)
    assert len(pool.visible(int(w.end_step.min()) - 1)) == 0


def test_bounded_and_coverage_kept():
    rng = np.random.default_rng(0)
    pool = ExamplePool(capacity=50, cell=2.0)
    rare = windows_at([[40.0, 40.0]], ids=[999])
    pool.add(rare, now=20)
    for step in range(30):
        busy = windows_at(rng.uniform(0, 2, (10, 2)), ids=np.arange(10) + 10 * step)
        pool.add(busy, now=21 + step)
        assert len(pool) <= 50
    assert len(pool) == 50
    assert 999 in pool.primary_id  # the lone example in a quiet cell survives
    fifo = ExamplePool(capacity=50, eviction="fifo")
    fifo.add(rare, now=20)
    for step in range(30):
        fifo.add(windows_at(rng.uniform(0, 2, (10, 2)), ids=np.arange(10) + 10 * step), now=21 + step)
    assert 999 not in fifo.primary_id and len(fifo) == 50


def test_eviction_removes_oldest_in_crowded_cell():
    pool = ExamplePool(capacity=4, cell=1.0)
    pool.add(windows_at([[0.5, 0.5], [5.5, 5.5], [0.6, 0.6], [0.7, 0.7]], ids=[1, 2, 3, 4]))
    pool.add(windows_at([[9.5, 9.5]], ids=[5]))
    assert sorted(pool.primary_id) == [2, 3, 4, 5]


def test_gather_centres_and_masks():
    pool = ExamplePool(capacity=10, n_agents=3)
    w = windows_at([[1, 2], [3, 4]], n=2)
    w.mask[1, 1, :5] = True
    w.traj[1, 1, :5] = 7.0
    pool.add(w)
    ex = pool.gather(np.array([[1, -1], [0, 1]]))
    assert ex.ex_traj.shape == (2, 2, 3, 21, 2) and ex.valid.tolist() == [[True, False], [True, True]]
    np.testing.assert_allclose(ex.ex_traj[..., 0, 8, :], 0.0)
    np.testing.assert_allclose(ex.origin[0, 0], [3, 4])
    np.testing.assert_allclose(ex.ex_traj[0, 0, 1, :5], np.array([7 - 3, 7 - 4]) * np.ones((5, 2)))
    assert not ex.ex_mask[0, 1].any() and (ex.ex_traj[0, 1] == 0).all()
    with pytest.raises(ValueError, match="outside pool"):
        pool.gather(np.array([5]))


def test_feature_cache_invalidation():
    pool = ExamplePool(capacity=3, eviction="fifo")
    pool.add(windows_at([[0, 0], [1, 0], [2, 0]]))
    pool.store_features(("m", 1), np.array([0, 1, 2]), np.arange(6.0).reshape(3, 2))
    f, have = pool.cached_features(("m", 1), np.array([0, 2]))
    assert have.all() and f.tolist() == [[0, 1], [4, 5]]
    pool.add(windows_at([[3, 0]]))  # evicts slot 0 (oldest)
    _, have = pool.cached_features(("m", 1), np.array([0, 1, 2]))
    assert have.tolist() == [False, True, True]
    f, have = pool.cached_features(("m", 2), np.array([1]))
    assert f is None and not have.any()
    _, have = pool.cached_features(("m", 1), np.array([1]))
    assert not have.any()  # the old key's features were dropped


def test_memory_and_growth_are_bounded():
    pool = ExamplePool(capacity=1000)
    sizes = []
    for i in range(20):
        pool.add(windows_at(np.random.default_rng(i).uniform(0, 20, (100, 2))))
        sizes.append(pool.memory_bytes())
    per_entry = 16 * 21 * 2 * 4 + 16 * 21
    assert len(pool) == 1000 and sizes[-1] < 1.2 * 1000 * (per_entry + 64)
    assert sizes[-1] == sizes[10]  # no growth once full
    assert pool.past.shape == (1000, 9, 2) and pool.future.shape == (1000, 12, 2)


def test_stes_index_tree_only_for_entries_queried_again():
    """A pool that changes between queries (online) is scanned without a tree; entries queried a
    second time unchanged get the tree; both give the dense selection."""
    from testbed.predict.selection import stes_select
    from testbed.predict.stes_index import STESIndex, compiled_available

    rng = np.random.default_rng(0)
    pool = ExamplePool(capacity=5000, n_agents=2, t_obs=9, t_pred=12)
    pool.add(windows_at(rng.uniform(0, 30, (STESIndex.DENSE_BELOW + 500, 2))))
    queries = pool.past[:7] + 0.05
    first = pool.stes_index()
    assert first.tree == (not compiled_available())
    np.testing.assert_array_equal(first.select(queries, 8), stes_select(queries, pool.past, 8))
    second = pool.stes_index()  # the same entries again: the tree
    assert second.tree and (second is first) == (not compiled_available())
    assert pool.stes_index() is second
    np.testing.assert_array_equal(second.select(queries, 8), stes_select(queries, pool.past, 8))
    pool.add(windows_at(rng.uniform(0, 30, (10, 2)), t0=100))
    assert pool.stes_index().tree == (not compiled_available())  # changed: no tree again
    assert pool.build_stes_index().tree and pool.stes_index().tree
