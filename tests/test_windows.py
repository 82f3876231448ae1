import numpy as np
import pytest

from testbed.data.tracks import Tracks
from testbed.data.windows import (WindowSet, extract_windows, observed_batch, rank_neighbours,
                                  split_by_first_appearance)


def random_tracks(seed=0, T=40, P=12):
    rng = np.random.default_rng(seed)
    pos = np.cumsum(rng.normal(0, 0.3, (T, P, 2)), axis=0) + rng.uniform(0, 8, (1, P, 2))
    mask = np.zeros((T, P), bool)
    for p in range(P):
        a = rng.integers(0, T // 2)
        b = rng.integers(a + 1, T + 1)
        mask[a:b, p] = True
    return Tracks(pos, mask, np.arange(100, 100 + P))


def brute_windows(tr, t_obs, t_pred, n_max, radius):
    T = t_obs + t_pred
    out = []
    for t0 in range(tr.num_steps - T + 1):
        for p in range(tr.num_tracks):
            if not tr.mask[t0:t0 + T, p].all():
                continue
            cands = []
            for o in range(tr.num_tracks):
                if o == p:
                    continue
                ds = [np.linalg.norm(tr.positions[t, p] - tr.positions[t, o])
                      for t in range(t0, t0 + t_obs) if tr.mask[t, o]]
                if ds and min(ds) <= radius:
                    cands.append((min(ds), o))
            cands.sort()
            out.append((t0, p, [o for _, o in cands[: n_max - 1]]))
    return out


def test_extract_matches_brute_force():
    tr = random_tracks()
    w = extract_windows(tr, t_obs=4, t_pred=5, n_max=5, radius=3.0)
    ref = brute_windows(tr, 4, 5, 5, 3.0)
    assert len(w) == len(ref) > 0
    for i, (t0, p, nbs) in enumerate(ref):
        assert w.t0[i] == t0 and w.primary_id[i] == tr.ids[p]
        np.testing.assert_allclose(w.traj[i, 0], tr.positions[t0:t0 + 9, p], atol=1e-5)
        for j, o in enumerate(nbs):
            np.testing.assert_array_equal(w.mask[i, j + 1], tr.mask[t0:t0 + 9, o])
            sel = tr.mask[t0:t0 + 9, o]
            np.testing.assert_allclose(w.traj[i, j + 1][sel], tr.positions[t0:t0 + 9, o][sel], atol=1e-5)
        assert not w.mask[i, len(nbs) + 1:].any()
        assert (w.traj[i][~w.mask[i]] == 0).all()


def test_stride_and_short_tracks():
    tr = random_tracks(1)
    full = extract_windows(tr, t_obs=4, t_pred=5)
    strided = extract_windows(tr, t_obs=4, t_pred=5, stride=3)
    assert set(strided.t0) <= set(full.t0[full.t0 % 3 == 0]) and (strided.t0 % 3 == 0).all()
    assert len(strided) == (full.t0 % 3 == 0).sum()
    short = extract_windows(Tracks(np.zeros((5, 2, 2)), np.ones((5, 2), bool), [1, 2]))
    assert len(short) == 0 and short.traj.shape[1:] == (16, 21, 2)


def test_windowset_validation_and_concat():
    tr = random_tracks(2)
    a = extract_windows(tr, t_obs=4, t_pred=5, n_max=3, scene="a")
    b = extract_windows(tr, t_obs=4, t_pred=5, n_max=6, scene="b")
    c = WindowSet.concat([a, b])
    assert len(c) == len(a) + len(b) and c.num_agents == 6 and c.scene_names == ["a", "b"]
    assert (c.scene[: len(a)] == 0).all() and (c.scene[len(a):] == 1).all()
    bad = a.mask.copy()
    bad[0, 0, 0] = False
    with pytest.raises(ValueError, match="primary"):
        WindowSet(a.traj, bad, a.primary_id, a.t0, a.scene, a.scene_names, a.t_obs)
    cen = a.centred()
    np.testing.assert_allclose(cen[:, 0, a.t_obs - 1], 0.0)


def test_split_by_first_appearance():
    tr = random_tracks(3, T=60, P=20)
    pool_t, query_t = split_by_first_appearance(tr, 0.8)
    first = tr.first_appearance()
    assert pool_t.num_tracks == 16 and query_t.num_tracks == 4
    assert first[np.isin(tr.ids, pool_t.ids)].max() <= first[np.isin(tr.ids, query_t.ids)].min()
    w = extract_windows(tr, t_obs=4, t_pred=5)
    pool, queries = split_by_first_appearance(w, 0.8)
    assert len(pool) + len(queries) == len(w)
    ids = np.unique(w.primary_id)
    assert len(np.unique(pool.primary_id)) == int(0.8 * len(ids))
    assert not set(pool.primary_id) & set(queries.primary_id)
    firsts = {i: w.t0[w.primary_id == i].min() for i in ids}
    assert max(firsts[i] for i in pool.primary_id) <= min(firsts[i] for i in queries.primary_id)


def test_observed_batch_matches_windows():
    tr = random_tracks(4)
    w = extract_windows(tr, t_obs=4, t_pred=5, n_max=5, radius=3.0)
    i = len(w) // 2
    t0 = w.t0[i]
    seg = tr.mask[t0:t0 + 4]
    present = np.nonzero(seg.any(0))[0]
    past = tr.positions[t0:t0 + 4, present].transpose(1, 0, 2)
    target = int(np.nonzero(tr.ids[present] == w.primary_id[i])[0][0])
    qb = observed_batch(past, seg[:, present].T, n_max=5, radius=3.0, targets=[target])
    np.testing.assert_allclose(qb.origin[0], w.traj[i, 0, 3], atol=1e-5)
    np.testing.assert_array_equal(qb.query_mask[0], w.mask[i, :, :4])
    np.testing.assert_allclose(qb.query[0], np.where(w.mask[i, :, :4, None], w.traj[i, :, :4] - w.traj[i, 0, 3], 0),
                               atol=1e-5)


def test_observed_batch_masks_and_errors():
    past = np.array([[[0, 0], [1, 0], [2, 0]], [[5, 5], [5, 6], [9, 9]], [[0, 1], [0, 1], [0, 1]]], float)
    mask = np.array([[1, 1, 1], [1, 1, 0], [0, 0, 0]], bool)
    qb = observed_batch(past, mask, n_max=3, radius=10)
    assert list(qb.target) == [0, 1]
    np.testing.assert_allclose(qb.origin[1], [5, 6])  # latest observed step
    assert (qb.query[qb.agents == -1] == 0).all()
    with pytest.raises(ValueError, match="no observed step"):
        observed_batch(past, mask, targets=[2])


def test_rank_neighbours_order_and_radius():
    pos = np.array([[[0, 0], [3, 0], [1, 0], [10, 0]]], float)
    present = np.ones((1, 4), bool)
    nb = rank_neighbours(pos, present, np.array([0]), radius=5, n_keep=3)
    assert list(nb[0]) == [2, 1, -1]
