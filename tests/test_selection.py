import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from testbed.predict.selection import (minmax_normalise, pg_es_scores, pg_es_select, random_select, stes_scores,
                                       stes_select, top_m)
from testbed.predict.stes_index import STESIndex


def trajs(rng, n, t=9, spread=10.0):
    start = rng.uniform(0, spread, (n, 1, 2))
    vel = rng.normal(0, 0.5, (n, 1, 2))
    return start + vel * np.arange(t)[None, :, None] + rng.normal(0, 0.05, (n, t, 2))


def mse(a, b):
    return sum((a[i, d] - b[i, d]) ** 2 for i in range(len(a)) for d in range(2)) / (2 * len(a))


def norm_loop(vals):
    lo, hi = min(vals), max(vals)
    return [0.0 if hi == lo else 2 * (v - lo) / (hi - lo) - 1 for v in vals]


def stes_loop(q, pool):
    out = []
    for x in q:
        sp = [1 / (1 + mse(x, p)) for p in pool]
        sv = [1 / (1 + mse(np.diff(x, axis=0), np.diff(p, axis=0))) for p in pool]
        out.append([a + b for a, b in zip(norm_loop(sp), norm_loop(sv))])
    return np.array(out)


def test_stes_scores_against_loops():
    rng = np.random.default_rng(0)
    q, pool = trajs(rng, 4), trajs(rng, 30)
    np.testing.assert_allclose(stes_scores(q, pool), stes_loop(q, pool), atol=1e-9)


def test_stes_select_order_and_small_pool():
    rng = np.random.default_rng(1)
    q, pool = trajs(rng, 3), trajs(rng, 50)
    s = stes_loop(q, pool)
    sel = stes_select(q, pool, 8)
    assert sel.shape == (3, 8)
    got = np.take_along_axis(s, sel, 1)
    assert (np.diff(got, axis=1) >= -1e-12).all()  # least .. most similar
    np.testing.assert_allclose(got, np.sort(s, 1)[:, -8:], atol=1e-9)
    assert stes_select(q, pool[:5], 8).shape == (3, 5)
    assert stes_select(q, pool[:0], 8).shape == (3, 0)


def test_identical_pool_gives_zero_scores():
    rng = np.random.default_rng(2)
    pool = np.repeat(trajs(rng, 1), 6, axis=0)
    s = stes_scores(trajs(rng, 2), pool)
    np.testing.assert_array_equal(s, 0.0)
    np.testing.assert_array_equal(minmax_normalise(np.ones((2, 3))), 0.0)


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 10_000), st.integers(2, 40))
def test_pool_permutation_permutes_scores(seed, n):
    rng = np.random.default_rng(seed)
    q, pool = trajs(rng, 3), trajs(rng, n)
    perm = rng.permutation(n)
    np.testing.assert_allclose(stes_scores(q, pool)[:, perm], stes_scores(q, pool[perm]), atol=1e-9)


@settings(max_examples=15, deadline=None)
@given(st.integers(0, 10_000))
def test_translation_of_everything_keeps_scores(seed):
    rng = np.random.default_rng(seed)
    q, pool = trajs(rng, 3), trajs(rng, 20)
    shift = rng.normal(0, 50, 2)
    np.testing.assert_allclose(stes_scores(q, pool), stes_scores(q + shift, pool + shift), atol=1e-7)


@pytest.mark.parametrize("n", [200, 6000])
def test_index_is_exact(n):
    rng = np.random.default_rng(n)
    pool, q = trajs(rng, n, spread=30.0), trajs(rng, 12, spread=30.0)
    pool[:3] = pool[3]  # duplicates
    dense = stes_scores(q, pool)
    sel, val = STESIndex(pool, block=32).select(q, 20, return_scores=True)
    np.testing.assert_allclose(val, np.take_along_axis(dense, sel, 1), atol=1e-9)
    np.testing.assert_allclose(val, np.sort(dense, 1)[:, -20:], atol=1e-9)


def pg_es_loop(q, pred, cp, cf, reduce, probs=None):
    out = np.zeros(cp.shape[:2])
    for i in range(len(q)):
        per_k = []
        for k in range(pred.shape[1]):
            x = np.concatenate([q[i], pred[i, k]])
            ys = [np.concatenate([cp[i, c], cf[i, c]]) for c in range(cp.shape[1])]
            sp = norm_loop([1 / (1 + mse(x, y)) for y in ys])
            sv = norm_loop([1 / (1 + mse(np.diff(x, axis=0), np.diff(y, axis=0))) for y in ys])
            per_k.append([a + b for a, b in zip(sp, sv)])
        per_k = np.array(per_k)
        if reduce == "centroid_similarity":  # one guide: the mean of the modes, by a loop over them
            guide = sum(pred[i, k] for k in range(pred.shape[1])) / pred.shape[1]
            out[i] = pg_es_loop(q[i:i + 1], guide[None, None], cp[i:i + 1], cf[i:i + 1], "min_similarity")[0]
            continue
        if reduce == "likely_similarity":  # the mode with the most kernel mass among the K, by loops
            dens = [sum(np.exp(-0.5 * (np.linalg.norm(pred[i, k] - pred[i, j], axis=-1).mean() / 0.5) ** 2)
                        for j in range(pred.shape[1])) for k in range(pred.shape[1])]
            out[i] = per_k[int(np.argmax(dens))]
            continue
        if reduce == "scored_similarity":  # the expected similarity under the mode probabilities
            out[i] = sum(probs[i, k] * per_k[k] for k in range(pred.shape[1]))
            continue
        if reduce == "top_scored_similarity":  # the most probable mode's, alone
            out[i] = per_k[int(np.argmax(probs[i]))]
            continue
        out[i] = {"min_similarity": per_k.min(0), "max_similarity": per_k.max(0), "mean_similarity": per_k.mean(0)}[reduce]
    return out


@pytest.mark.parametrize("reduce", ["min_similarity", "max_similarity", "mean_similarity", "likely_similarity",
                                    "centroid_similarity", "scored_similarity", "top_scored_similarity"])
def test_pgs_against_loops(reduce):
    rng = np.random.default_rng(3)
    full = trajs(rng, 2 + 2 * 7, t=21)
    q, pred = full[:2, :9], np.stack([full[:2, 9:] + rng.normal(0, 0.3, (2, 12, 2)) for _ in range(4)], 1)
    cand = full[2:].reshape(2, 7, 21, 2)
    probs = rng.dirichlet(np.ones(4), size=2)
    got = pg_es_scores(q, pred, cand[:, :, :9], cand[:, :, 9:], reduce, mode_probs=probs)
    np.testing.assert_allclose(got, pg_es_loop(q, pred, cand[:, :, :9], cand[:, :, 9:], reduce, probs), atol=1e-9)


def test_scored_reductions_need_probabilities_of_the_right_shape():
    rng = np.random.default_rng(6)
    full = trajs(rng, 2 + 2 * 5, t=21)
    q, pred = full[:2, :9], np.stack([full[:2, 9:]] * 3, 1)
    cand = full[2:].reshape(2, 5, 21, 2)
    with pytest.raises(ValueError, match="needs mode_probs"):
        pg_es_scores(q, pred, cand[:, :, :9], cand[:, :, 9:], "scored_similarity")
    with pytest.raises(ValueError, match="mode_probs has shape"):
        pg_es_scores(q, pred, cand[:, :, :9], cand[:, :, 9:], "top_scored_similarity", mode_probs=np.ones((2, 4)) / 4)
    uniform = pg_es_scores(q, pred, cand[:, :, :9], cand[:, :, 9:], "scored_similarity", mode_probs=np.ones((2, 3)) / 3)
    np.testing.assert_allclose(uniform, pg_es_scores(q, pred, cand[:, :, :9], cand[:, :, 9:], "mean_similarity"))


def test_pgs_reductions_differ_and_select_handles_empty_slots():
    rng = np.random.default_rng(4)
    full = trajs(rng, 40, t=21)
    past, fut = full[:, :9], full[:, 9:]
    q = past[:2] + 0.01
    pred = np.stack([fut[:2] + rng.normal(0, 1.0, (2, 12, 2)) for _ in range(5)], 1)
    cand = np.array([[0, 5, 7, 9, -1], [1, 2, 3, -1, -1]])
    sel_min = pg_es_select(q, pred, cand, past, fut, 4, "min_similarity")
    sel_max = pg_es_select(q, pred, cand, past, fut, 4, "max_similarity")
    assert sel_min.shape == (2, 4)
    assert sel_min[1, 0] == -1 and set(sel_min[1, 1:]) == {1, 2, 3}
    assert set(sel_min[0]) == {0, 5, 7, 9}
    smin = pg_es_scores(q, pred, past[np.maximum(cand, 0)], fut[np.maximum(cand, 0)], "min_similarity", cand >= 0)
    smax = pg_es_scores(q, pred, past[np.maximum(cand, 0)], fut[np.maximum(cand, 0)], "max_similarity", cand >= 0)
    assert np.isneginf(smin[cand < 0]).all() and (smax[cand >= 0] >= smin[cand >= 0]).all()
    assert sel_max.shape == (2, 4)


def test_random_select_and_top_m():
    rng = np.random.default_rng(5)
    r = random_select(rng, 10, 3, 4)
    assert r.shape == (3, 4) and all(len(set(row)) == 4 for row in r) and r.max() < 10
    assert random_select(rng, 2, 3, 4).shape == (3, 2)
    assert (random_select(np.random.default_rng(0), 50, 2, 5) == random_select(np.random.default_rng(0), 50, 2, 5)).all()
    s = np.array([[0.1, 0.5, 0.5, -np.inf, 0.3]])
    assert list(top_m(s, 3)[0]) == [4, 2, 1]  # ascending; equal score: lower index last
