"""In-context example selection: STES, PG-ES and random (TrajICL, Fujii et al.).

STES similarity of a query past X and a pool past X~ (both ``(T, 2)`` world [m]):

    S = norm(S_p) + norm(S_v),   S_p = 1 / (1 + MSE(X, X~)),   S_v = 1 / (1 + MSE(dX, dX~))

MSE is the mean over steps AND both coordinates (``torch.nn.functional.mse_loss``); positions are
compared in absolute scene coordinates; velocities are step differences (T-1 of them, [m/step]).
``norm`` is min-max over the candidates of one query, mapped to [-1, 1]; when all candidates have
the same value (zero range) the normalised value is 0.

PG-ES compares ``[past, predicted_k]`` of the query with ``[past, future]`` of each candidate with the
same S (normalised over the candidates, separately for each mode k) and aggregates over the K modes:
``"min_similarity"`` takes the least similar mode (the paper's literal "minimum over K"),
``"max_similarity"`` the closest mode.

Selections are ordered LEAST similar first, most similar LAST (the model puts the most similar next
to the query). Ties at equal score keep lower pool indices as more similar.

Exact top-m over a large pool uses :class:`STESIndex`; see its docstring for how.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

__all__ = [
    "PGS_REDUCTIONS",
    "mse_matrix",
    "minmax_normalise",
    "stes_scores",
    "stes_select",
    "pg_es_scores",
    "pg_es_select",
    "random_select",
    "top_m",
    "STESIndex",
]

PGS_REDUCTIONS = ("min_similarity", "max_similarity")
_CHUNK_ELEMS = 8_000_000  # bound on temporary elements per block of work
_SMALL_PRODUCT = 1 << 22
"""Matrix products up to this many multiply-adds use numpy's own loops instead of OpenBLAS: above a
few 1e5 OpenBLAS runs them on all its threads, which then spin after the call; on a busy CPU that
makes a 50 x 1000 product take 15 ms instead of 1 ms and slows the torch work that follows."""


def _as_traj(a: np.ndarray, name: str, ndim: int) -> np.ndarray:
    a = np.asarray(a, dtype=np.float64)
    if a.ndim != ndim or a.shape[-1] != 2:
        raise ValueError(f"{name}: shape {a.shape}, expected {ndim} dims ending in 2")
    return a


def mse_matrix(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Mean squared error between every row of ``a`` (Q, D) and of ``b`` (P, D) -> (Q, P).

    Uses |a|^2 + |b|^2 - 2 a.b (one matmul) after subtracting the mean of ``b`` from both, which keeps
    float64 cancellation well below 1e-9 m^2 for scene-sized coordinates; clipped at 0.
    """
    ref = b.mean(axis=0) if len(b) else np.zeros(a.shape[1])
    a0, b0 = a - ref, b - ref
    if a0.size * len(b0) <= _SMALL_PRODUCT:  # einsum, not BLAS: see _SMALL_PRODUCT
        dot = np.einsum("qd,pd->qp", a0, b0)
    else:
        dot = a0 @ b0.T
    d = (a0 * a0).sum(1)[:, None] + (b0 * b0).sum(1)[None, :] - 2.0 * dot
    np.maximum(d, 0.0, out=d)
    d /= a.shape[1]
    return d


def minmax_normalise(s: np.ndarray, valid: np.ndarray | None = None, axis: int = -1) -> np.ndarray:
    """Min-max normalise ``s`` along ``axis`` to [-1, 1]; zero range -> 0; invalid entries -> -inf."""
    if valid is None:
        lo, hi = s.min(axis=axis, keepdims=True), s.max(axis=axis, keepdims=True)
    else:
        lo = np.where(valid, s, np.inf).min(axis=axis, keepdims=True)
        hi = np.where(valid, s, -np.inf).max(axis=axis, keepdims=True)
    rng = hi - lo
    with np.errstate(invalid="ignore", divide="ignore"):
        out = np.where(rng > 0, 2.0 * (s - lo) / np.where(rng > 0, rng, 1.0) - 1.0, 0.0)
    if valid is not None:
        out = np.where(valid, out, -np.inf)
    return out


def _flat_features(traj: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(..., T, 2)`` -> positions ``(..., 2T)`` and velocities ``(..., 2(T-1))``."""
    vel = np.diff(traj, axis=-2)
    T = traj.shape[-2]
    return traj.reshape(*traj.shape[:-2], 2 * T), vel.reshape(*vel.shape[:-2], 2 * (T - 1))


def stes_scores(query_past: np.ndarray, pool_past: np.ndarray) -> np.ndarray:
    """STES similarity of each query to each pool entry.

    query_past: ``(Q, T_OBS, 2)`` world [m]; pool_past: ``(P, T_OBS, 2)`` world [m].
    Returns ``(Q, P)`` float64 in [-2, 2] (normalised over the whole pool per query).
    """
    q = _as_traj(query_past, "stes_scores: query_past", 3)
    p = _as_traj(pool_past, "stes_scores: pool_past", 3)
    if q.shape[1:] != p.shape[1:]:
        raise ValueError(f"stes_scores: query steps {q.shape[1:]} != pool steps {p.shape[1:]}")
    if q.shape[1] < 2:
        raise ValueError("stes_scores: need at least 2 observed steps for velocities")
    qp, qv = _flat_features(q)
    pp, pv = _flat_features(p)
    if len(p) == 0:
        return np.zeros((len(q), 0))
    sp = 1.0 / (1.0 + mse_matrix(qp, pp))
    sv = 1.0 / (1.0 + mse_matrix(qv, pv))
    return minmax_normalise(sp) + minmax_normalise(sv)


def top_m(scores: np.ndarray, m: int) -> np.ndarray:
    """Indices of the ``min(m, n)`` highest scores per row of ``scores`` (Q, n), ordered ascending
    (least similar first). Entries of -inf are never chosen over finite ones. Ties: the lower index
    counts as more similar, both for which of equal scores are chosen and for their order (placed
    later), so the result is deterministic."""
    Q, n = scores.shape
    k = min(m, n)
    if k <= 0:
        return np.zeros((Q, 0), np.int64)
    if k < n:
        part = np.argpartition(-scores, k - 1, axis=1)[:, :k]
        val = np.take_along_axis(scores, part, axis=1)
        kth = val.min(axis=1, keepdims=True)
        tied = scores == kth
        if ((tied.sum(1) > (val == kth).sum(1))).any():  # equal scores left out: keep the lowest indices
            above = scores > kth
            need = k - above.sum(1, keepdims=True)
            part = np.nonzero(above | (tied & (np.cumsum(tied, axis=1) <= need)))[1].reshape(Q, k)
    else:
        part = np.broadcast_to(np.arange(n), (Q, n))
    val = np.take_along_axis(scores, part, axis=1)
    order = np.lexsort((-part, val), axis=1)  # ascending score; equal score -> higher index first
    return np.take_along_axis(part, order, axis=1).astype(np.int64)


def stes_select(query_past: np.ndarray, pool_past: np.ndarray, m: int) -> np.ndarray:
    """Top-``m`` pool entries by STES per query, ordered least..most similar.

    Returns ``(Q, min(m, P))`` int64 pool indices (fewer columns when the pool is smaller than m).
    Scores the whole pool; for repeated queries against one large pool build an :class:`STESIndex`.
    """
    if m < 0:
        raise ValueError(f"stes_select: m={m} must be >= 0")
    return top_m(stes_scores(query_past, pool_past), m)


def pg_es_scores(query_past: np.ndarray, pred: np.ndarray, cand_past: np.ndarray, cand_future: np.ndarray,
               reduce: str = "min_similarity", cand_valid: np.ndarray | None = None) -> np.ndarray:
    """Prediction-guided similarity of each query's candidates.

    query_past: ``(Q, T_OBS, 2)`` world [m]; pred: ``(Q, K, T_PRED, 2)`` world [m];
    cand_past: ``(Q, C, T_OBS, 2)``; cand_future: ``(Q, C, T_PRED, 2)`` world [m];
    cand_valid: ``(Q, C)`` bool, False = empty slot (excluded from normalisation, score -inf).
    For each mode k, S_k = norm(S_p) + norm(S_v) of [past, pred_k] vs [past_e, future_e] over the 21
    steps (normalised over the valid candidates of that query and mode); then min or max over K.
    Returns ``(Q, C)`` float64.
    """
    if reduce not in PGS_REDUCTIONS:
        raise ValueError(f"pg_es_scores: reduce={reduce!r}, expected one of {PGS_REDUCTIONS}")
    q = _as_traj(query_past, "pg_es_scores: query_past", 3)
    y = _as_traj(pred, "pg_es_scores: pred", 4)
    cp = _as_traj(cand_past, "pg_es_scores: cand_past", 4)
    cf = _as_traj(cand_future, "pg_es_scores: cand_future", 4)
    Q, K = y.shape[:2]
    C = cp.shape[1]
    if q.shape[0] != Q or cp.shape[:2] != (Q, C) or cf.shape[:2] != (Q, C):
        raise ValueError(f"pg_es_scores: inconsistent shapes query {q.shape}, pred {y.shape}, "
                         f"cand_past {cp.shape}, cand_future {cf.shape}")
    if cp.shape[2] != q.shape[1] or cf.shape[2] != y.shape[2]:
        raise ValueError("pg_es_scores: candidate past/future steps differ from query past/prediction steps")
    if cand_valid is not None:
        cand_valid = np.asarray(cand_valid, dtype=bool)
        if cand_valid.shape != (Q, C):
            raise ValueError(f"pg_es_scores: cand_valid has shape {cand_valid.shape}, expected {(Q, C)}")
    ref = q[:, None, -1:, :]  # (Q, 1, 1, 2): MSEs are translation invariant; small coordinates keep
    # the |a|^2 + |b|^2 - 2 a.b expansion below accurate to ~1e-12 m^2
    full_q = np.concatenate([np.broadcast_to(q[:, None] - ref, (Q, K) + q.shape[1:]), y - ref], axis=2)  # (Q, K, T, 2)
    full_c = np.concatenate([cp, cf], axis=2) - ref  # (Q, C, T, 2)
    qp, qv = _flat_features(full_q)  # (Q, K, D)
    cpos, cvel = _flat_features(full_c)  # (Q, C, D)
    valid = None if cand_valid is None else cand_valid[:, None, :]
    sk = (minmax_normalise(1.0 / (1.0 + _batched_mse(qp, cpos)), valid)
          + minmax_normalise(1.0 / (1.0 + _batched_mse(qv, cvel)), valid))  # (Q, K, C)
    return sk.min(axis=1) if reduce == "min_similarity" else sk.max(axis=1)


def _batched_mse(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """MSE between every row of ``a[i]`` (K, D) and of ``b[i]`` (C, D) -> ``(Q, K, C)`` (one batched
    matmul, clipped at 0)."""
    d = (a * a).sum(-1)[:, :, None] + (b * b).sum(-1)[:, None, :] - 2.0 * np.matmul(a, b.transpose(0, 2, 1))
    np.maximum(d, 0.0, out=d)
    d /= a.shape[-1]
    return d


def pg_es_select(query_past: np.ndarray, pred: np.ndarray, cand_index: np.ndarray, pool_past: np.ndarray,
               pool_future: np.ndarray, m: int, reduce: str = "min_similarity") -> np.ndarray:
    """Re-rank candidates (e.g. the STES top-C) by PG-ES and keep the top ``m``.

    cand_index: ``(Q, C)`` int pool indices, -1 = empty slot; pool_past ``(P, T_OBS, 2)``,
    pool_future ``(P, T_PRED, 2)`` world [m]. Returns ``(Q, min(m, C))`` int64 POOL indices ordered
    least..most similar; slots that could only be filled with empty candidates are -1 (at the front).
    """
    cand_index = np.asarray(cand_index, dtype=np.int64)
    if cand_index.ndim != 2:
        raise ValueError(f"pg_es_select: cand_index has shape {cand_index.shape}, expected (Q, C)")
    valid = cand_index >= 0
    safe = np.where(valid, cand_index, 0)
    pool_past, pool_future = np.asarray(pool_past), np.asarray(pool_future)  # converted after gathering
    if valid.any() and cand_index.max() >= len(pool_past):
        raise ValueError(f"pg_es_select: candidate index {cand_index.max()} outside pool of {len(pool_past)}")
    if cand_index.shape[1] == 0 or len(pool_past) == 0:
        return np.full((cand_index.shape[0], 0 if cand_index.shape[1] == 0 else min(m, cand_index.shape[1])),
                       -1, np.int64)
    s = pg_es_scores(query_past, pred, pool_past[safe], pool_future[safe], reduce, cand_valid=valid)
    local = top_m(s, m)
    chosen = np.take_along_axis(cand_index, local, axis=1)
    ok = np.take_along_axis(valid, local, axis=1)
    return np.where(ok, chosen, -1)


def random_select(rng: np.random.Generator, pool_size: int, q: int, m: int) -> np.ndarray:
    """``(q, min(m, pool_size))`` int64 indices drawn without replacement per query (uniform order)."""
    k = min(m, pool_size)
    if k <= 0:
        return np.zeros((q, 0), np.int64)
    keys = rng.random((q, pool_size))
    return np.argpartition(keys, k - 1, axis=1)[:, :k].astype(np.int64)


# -- exact STES top-m over a large pool ----------------------------------------------------------

def _principal_basis(x: np.ndarray, k: int) -> np.ndarray:
    """``(k', D)`` orthonormal rows: the leading ``k' = min(k, D)`` principal directions of ``x``
    ``(P, D)``, from at most 20 000 evenly spaced rows (deterministic)."""
    sample = x[:: max(1, len(x) // 20_000)]
    sample = sample - sample.mean(0)
    # einsum, not BLAS: tall-skinny BLAS products are slow when OpenBLAS threads compete for cores
    _, vecs = np.linalg.eigh(np.einsum("nd,ne->de", sample, sample))
    return np.ascontiguousarray(vecs[:, ::-1][:, : min(k, x.shape[1])].T)


def _project(x: np.ndarray, basis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Coordinates ``(n, k)`` of ``x`` ``(n, D)`` along the rows of ``basis`` and the norm ``(n,)`` of
    the rest of ``x`` (its component orthogonal to the basis)."""
    coords = np.einsum("nd,kd->nk", x, basis)
    rest = x - np.einsum("nk,kd->nd", coords, basis)
    return coords, np.sqrt(np.einsum("nd,nd->n", rest, rest))


def kd_order(key: np.ndarray, block: int) -> np.ndarray:
    """Permutation of the rows of ``key`` ``(P, k)`` whose consecutive runs of ``block`` rows are the
    leaves of a k-d tree: every node splits its rows along its widest coordinate, at the median
    rounded down to a multiple of ``block`` (so only the last leaf can be short). One sort per tree
    level, all nodes of a level at once (the order inside a leaf is arbitrary but deterministic)."""
    P = len(key)
    order = np.arange(P)
    starts, sizes = np.zeros(1, np.int64), np.array([P], np.int64)
    while P and (sizes > block).any():
        rows = key[order]
        lo = np.minimum.reduceat(rows, starts, axis=0)  # (S, k) per node
        span = np.maximum.reduceat(rows, starts, axis=0) - lo
        dim = np.argmax(span, axis=1)
        node = np.repeat(np.arange(len(starts)), sizes)  # (P,) node of each row
        d = dim[node]
        split = sizes > block
        width = span[np.arange(len(starts)), dim]
        frac = (rows[np.arange(P), d] - lo[node, d]) / np.where(width > 0, width, 1.0)[node]
        order = order[np.argsort(node + 0.5 * np.where(split[node], frac, 0.0))]
        left = np.where(split, np.maximum(block, sizes // 2 // block * block), sizes)
        new_starts = np.stack([starts, starts + left], 1).ravel()
        new_sizes = np.stack([left, sizes - left], 1).ravel()
        starts, sizes = new_starts[new_sizes > 0], new_sizes[new_sizes > 0]
    return order


class _Boxes:
    """Per block of rows, the box spanned by their coordinates along a few principal directions and
    the range of their residual norms (see :func:`_project`). For a query with coordinates ``c`` and
    residual norm ``r``, every member's squared distance ``|q - x|^2 = |c - c_x|^2 + |rest|^2`` lies
    between the box's bounds below (Pythagoras; ``|rest| >= | r - r_x |``)."""

    def __init__(self, coords: np.ndarray, resid: np.ndarray):
        lo, hi = coords.min(axis=1), coords.max(axis=1)  # (nb, k) from (nb, block, k)
        self.centre = np.ascontiguousarray(((lo + hi) / 2).T)  # (k, nb)
        self.half = np.ascontiguousarray(((hi - lo) / 2).T)
        self.rlo, self.rhi = resid.min(axis=1), resid.max(axis=1)  # (nb,)

    def bounds(self, qc: np.ndarray, qr: np.ndarray, upper: bool = True) -> tuple[np.ndarray, np.ndarray | None]:
        """``(Q, nb)`` lower and (when ``upper``) upper bounds of the squared distance of queries with
        coordinates ``qc`` ``(Q, k)`` and residual norms ``qr`` ``(Q,)`` to each block's members
        (before rounding slack)."""
        g = np.maximum(self.rlo[None] - qr[:, None], qr[:, None] - self.rhi[None])
        np.maximum(g, 0.0, out=g)
        lb = g * g
        ub = None
        if upper:
            f = qr[:, None] + self.rhi[None]
            ub = f * f
        for j in range(len(self.centre)):
            a = np.abs(qc[:, j, None] - self.centre[j])  # |coordinate - box centre|
            if upper:
                f = a + self.half[j]
                f *= f
                ub += f
            a -= self.half[j]
            np.maximum(a, 0.0, out=a)
            a *= a
            lb += a
        return lb, ub


def _blocked(order: np.ndarray, block: int) -> tuple[np.ndarray, np.ndarray]:
    """``order`` cut into ``(nb, block)`` pool indices with -1 padding the last block, and the same
    with the padding replaced by the block's first row (so block statistics ignore it)."""
    nb = max(1, -(-len(order) // block))
    index = np.full(nb * block, -1, np.int64)
    index[: len(order)] = order
    index = index.reshape(nb, block)
    return index, np.where(index >= 0, index, index[:, :1])


_F32_ROUNDOFF = 2.0**-24


class _BlockRows:
    """One feature of the pool (centred position or velocity vectors ``(P, D)``) in block layout
    ``(nb, block, D)`` for fast scans: float32 offsets from each block's mean, and what bounds the
    rounding error of a scan."""

    def __init__(self, x: np.ndarray, safe: np.ndarray):
        rows = x[safe]
        self.centre = rows.mean(axis=1)  # (nb, D) float64
        local = rows - self.centre[:, None]
        self.reach = np.einsum("nbd,nbd->nb", local, local).max(axis=1)  # (nb,) max |x - centre|^2
        self.rows = local.astype(np.float32)
        self.sq = np.einsum("nbd,nbd->nb", self.rows, self.rows)  # (nb, block) float32
        # |d~ - d| <= error * (|q - centre|^2 + reach): float32 inputs, sums and dot (generous)
        self.error = 4.0 * (x.shape[1] + 8) * _F32_ROUNDOFF

    def scan(self, qx: np.ndarray, r: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Squared distances ``(n, block)`` float32 from query ``qx[r[i]]`` to the rows of block
        ``b[i]``, and ``(n,)`` bounds of their absolute error."""
        ql = qx[r] - self.centre[b]  # (n, D) float64
        err = self.error * (np.einsum("nd,nd->n", ql, ql) + self.reach[b])
        ql = ql.astype(np.float32)
        dot = np.matmul(self.rows[b], ql[:, :, None])[..., 0]
        return (np.einsum("nd,nd->n", ql, ql)[:, None] + self.sq[b]) - 2.0 * dot, err


class _Scan(NamedTuple):
    """Scanned (query, block) pairs: query ``r`` (n,), block ``b`` (n,), approximate squared
    distances ``d`` (n, block), their error bounds ``err`` (n,), and ``index`` (nb, block): the pool
    row of each block slot (padding repeats a real row of its block)."""

    r: np.ndarray
    b: np.ndarray
    d: np.ndarray
    err: np.ndarray
    index: np.ndarray


def _estimate(scans: list[_Scan], n_queries: int, largest: bool) -> np.ndarray:
    """``(Q,)`` a value each query's extreme over the pool is sure to reach: the min over scanned
    rows of ``d + err`` (or the max of ``d - err`` when ``largest``)."""
    out = np.full(n_queries, -np.inf if largest else np.inf)
    for s in scans:
        if len(s.r):
            if largest:
                np.maximum.at(out, s.r, s.d.max(axis=1) - s.err)
            else:
                np.minimum.at(out, s.r, s.d.min(axis=1) + s.err)
    return out


def _may_reach(scans: list[_Scan], threshold: np.ndarray, largest: bool) -> tuple[np.ndarray, np.ndarray]:
    """(query ids, pool rows) of the scanned rows whose exact value may reach ``threshold`` ``(Q,)``."""
    qid, rows = [], []
    for s in scans:
        if largest:
            i, j = np.nonzero(s.d >= (threshold[s.r] - s.err)[:, None])
        else:
            i, j = np.nonzero(s.d <= (threshold[s.r] + s.err)[:, None])
        qid.append(s.r[i])
        rows.append(s.index[s.b[i], j])
    return np.concatenate(qid), np.concatenate(rows)


def _exact_sq(qx, qsq, x, xsq, qid, rows) -> np.ndarray:
    """Squared distances ``(n,)`` float64 of pairs (query ``qid``, pool row ``rows``), formed as
    :func:`mse_matrix` forms them (``|q|^2 + |x|^2 - 2 q.x`` of centred vectors, clipped at 0)."""
    d = qsq[qid] + xsq[rows] - 2.0 * np.einsum("nd,nd->n", qx[qid], x[rows])
    return np.maximum(d, 0.0)


def _kth_largest(values: np.ndarray, r: np.ndarray, n_queries: int, k: int) -> np.ndarray:
    """``(Q,)`` the k-th largest of ``values`` ``(n, block)`` per query (row i belongs to query
    ``r[i]``); -inf where a query has fewer than k values."""
    order = np.argsort(r, kind="stable")
    values, r = values[order], r[order]
    counts = np.bincount(r, minlength=n_queries)
    block = values.shape[1]
    width = int(counts.max(initial=0)) * block
    if width < k:
        return np.full(n_queries, -np.inf)
    grid = np.full((n_queries, width), -np.inf)
    slot = np.arange(len(r)) - (np.cumsum(counts) - counts)[r]
    grid[r[:, None], slot[:, None] * block + np.arange(block)] = values
    return -np.partition(-grid, k - 1, axis=1)[:, k - 1]


def _unit_score(sq: np.ndarray, dim: int, lo: np.ndarray, span: np.ndarray) -> np.ndarray:
    """``norm(1 / (1 + MSE))`` from summed squared errors ``sq``, with the per-query minimum ``lo``
    and range ``span`` of ``1 / (1 + MSE)`` over the pool; the same arithmetic as
    :func:`minmax_normalise` of :func:`mse_matrix` (so equal inputs give equal bits)."""
    s = 1.0 / (1.0 + sq / dim)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(span > 0, 2.0 * (s - lo) / np.where(span > 0, span, 1.0) - 1.0, 0.0)


class STESIndex:
    """Exact STES top-m over a fixed pool, fast for large pools (built once, queried many times).

    Built once: the pool's centred position vectors ``(P, 2T)`` are grouped into blocks of ``block``
    trajectories that are leaves of a k-d tree over their :attr:`BOX_DIMS` leading principal
    components (a block holds trajectories at the same place heading the same way); every block
    keeps a box along those components plus the range of its residual norms, which bound the squared
    distance of any member to a query from below and above (:class:`_Boxes`). The velocity vectors
    ``(P, 2(T-1))`` get a tree of their own, and each position block a velocity box too. Members are
    stored as float32 offsets from their block's mean (:class:`_BlockRows`).

    A query needs the pool-wide min and max of both MSEs (for the min-max normalisation), then the m
    best scores. All queries go through three vectorised rounds; a (query, block) pair is scanned
    (float32, with a bound on its rounding error) only when the block's bound can matter:

    1. seeds: the best-bound block for each of the four extremes (and enough position blocks to hold
       m members) are scanned; they give values each extreme is sure to reach;
    2. every block whose bound can beat that value is scanned. The scanned rows that may attain an
       extreme (within their error) are rescored in float64: the four extremes are now exact, hence
       the normalisation, hence score intervals of all position rows scanned; ``s_m`` is the m-th
       best lower end;
    3. every position block whose score bound (position and velocity boxes) reaches ``s_m`` is
       scanned; the rows whose score interval reaches the new m-th best lower end are rescored in
       float64 and the m best of them are the answer.

    Float64 distances are formed as :func:`mse_matrix` forms them (centred at the pool mean) and
    scores as :func:`stes_scores` does, so the result equals ``top_m(stes_scores(query, pool), m)``
    (ties: the lower pool index counts as more similar); the only possible difference is between two
    scores within float64 rounding (~1e-12) of each other, which the two dot-product orders may
    rank differently. Pools smaller than :attr:`DENSE_BELOW` are scored densely.
    """

    DENSE_BELOW = 2048
    """Pools smaller than this are scored densely (faster than the block scan there)."""

    BOX_DIMS = 3
    """Principal directions spanned by each block's box (more: tighter boxes, costlier bounds)."""

    def __init__(self, pool_past: np.ndarray, block: int = 128):
        p = _as_traj(pool_past, "STESIndex: pool_past", 3)
        if p.shape[1] < 2:
            raise ValueError("STESIndex: need at least 2 observed steps for velocities")
        if block < 1:
            raise ValueError(f"STESIndex: block={block} must be >= 1")
        self.size, self.t_obs, self.block = len(p), p.shape[1], int(block)
        self._past = p
        if self.size < self.DENSE_BELOW:
            return
        pos, vel = _flat_features(p)
        self._ref_p, self._ref_v = pos.mean(0), vel.mean(0)  # as mse_matrix centres the pool
        self._pos, self._vel = pos - self._ref_p, vel - self._ref_v  # (P, 2T), (P, 2(T-1)) float64
        self._pos_sq, self._vel_sq = (self._pos * self._pos).sum(1), (self._vel * self._vel).sum(1)
        self._max_sq = max(float(self._pos_sq.max()), float(self._vel_sq.max()))
        self._basis_p = _principal_basis(self._pos, self.BOX_DIMS)
        self._basis_v = _principal_basis(self._vel, self.BOX_DIMS)
        cp, rp = _project(self._pos, self._basis_p)
        cv, rv = _project(self._vel, self._basis_v)
        # position blocks: their rows, their rows' velocities, a position and a velocity box
        self._p_index, self._p_safe = _blocked(kd_order(cp, self.block), self.block)
        self._p_rows = _BlockRows(self._pos, self._p_safe)
        self._pv_rows = _BlockRows(self._vel, self._p_safe)
        self._p_box = _Boxes(cp[self._p_safe], rp[self._p_safe])
        self._pv_box = _Boxes(cv[self._p_safe], rv[self._p_safe])
        # velocity blocks, for the velocity extremes
        _, self._v_safe = _blocked(kd_order(cv, self.block), self.block)
        self._v_rows = _BlockRows(self._vel, self._v_safe)
        self._v_box = _Boxes(cv[self._v_safe], rv[self._v_safe])

    @property
    def nbytes(self) -> int:
        """Bytes held by the index's own arrays (not counting the pool past it keeps)."""
        total = 0
        for value in self.__dict__.values():
            if isinstance(value, np.ndarray) and value is not self._past:
                total += value.nbytes
            elif isinstance(value, (_Boxes, _BlockRows)):
                total += sum(a.nbytes for a in value.__dict__.values() if isinstance(a, np.ndarray))
        return total

    def select(self, query_past: np.ndarray, m: int, return_scores: bool = False):
        """Exact top-``m`` by STES, ``(Q, min(m, P))`` int64 pool indices ordered least..most similar
        (and their scores, same shape, when ``return_scores``)."""
        q = _as_traj(query_past, "STESIndex.select: query_past", 3)
        if q.shape[1] != self.t_obs:
            raise ValueError(f"STESIndex.select: query has {q.shape[1]} steps, pool has {self.t_obs}")
        if m < 0:
            raise ValueError(f"STESIndex.select: m={m} must be >= 0")
        Q, k = len(q), min(m, self.size)
        if k <= 0 or Q == 0:
            empty = np.zeros((Q, max(k, 0)), np.int64)
            return (empty, np.zeros(empty.shape)) if return_scores else empty
        if self.size < self.DENSE_BELOW:
            scores = stes_scores(q, self._past)
            idx = top_m(scores, k)
            return (idx, np.take_along_axis(scores, idx, 1)) if return_scores else idx
        step = max(1, _CHUNK_ELEMS // (8 * len(self._p_index)))  # bounds the (queries, blocks) arrays
        parts = [self._select_blocks(q[s : s + step], k) for s in range(0, Q, step)]
        idx = np.concatenate([a for a, _ in parts])
        return (idx, np.concatenate([b for _, b in parts])) if return_scores else idx

    def _select_blocks(self, q: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        Q, block = len(q), self.block
        qp, qv = _flat_features(q)
        qp, qv = qp - self._ref_p, qv - self._ref_v
        qp_sq, qv_sq = (qp * qp).sum(1), (qv * qv).sum(1)
        Dp, Dv = qp.shape[1], qv.shape[1]
        cpq, rpq = _project(qp, self._basis_p)
        cvq, rvq = _project(qv, self._basis_v)
        # bounds on squared distances, with slack for float64 rounding (relative ~1e-15 there)
        slack_p = (1e-10 * (1.0 + qp_sq + self._max_sq))[:, None]
        slack_v = (1e-10 * (1.0 + qv_sq + self._max_sq))[:, None]
        lb_p, ub_p = self._p_box.bounds(cpq, rpq)
        lb_v, ub_v = self._v_box.bounds(cvq, rvq)
        lb_pv = self._pv_box.bounds(cvq, rvq, upper=False)[0]
        lb_p -= slack_p
        ub_p += slack_p
        lb_v -= slack_v
        ub_v += slack_v
        lb_pv -= slack_v
        nb, nbv = lb_p.shape[1], lb_v.shape[1]

        def scan_pos(mask):
            r, b = np.nonzero(mask)
            dp, ep = self._p_rows.scan(qp, r, b)
            dv, ev = self._pv_rows.scan(qv, r, b)
            return _Scan(r, b, dp, ep, self._p_safe), _Scan(r, b, dv, ev, self._p_safe)

        def scan_vel(mask):
            r, b = np.nonzero(mask)
            return _Scan(r, b, *self._v_rows.scan(qv, r, b), self._v_safe)

        # 1. seeds: the best-bound block(s) per extreme
        rows = np.arange(Q)
        seen_p = np.zeros((Q, nb), bool)
        n_seed = min(nb, -(-k // block) + 1)  # enough position blocks to hold k rows
        seen_p[rows, np.argmin(lb_p, axis=1)] = True
        seen_p[rows, np.argmax(ub_p, axis=1)] = True
        seen_v = np.zeros((Q, nbv), bool)
        n_seed_v = min(nbv, 3)  # the velocity minimum is the costly extreme: start from a good value
        seen_v[rows[:, None], np.argpartition(lb_v, n_seed_v - 1, axis=1)[:, :n_seed_v]] = True
        seen_v[rows, np.argmax(ub_v, axis=1)] = True
        scan_p, scan_pv = scan_pos(seen_p)
        p_scans, pv_scans = [scan_p], [scan_pv]
        v_scans = [scan_vel(seen_v), scan_pv]
        # 2. every block that can beat a seed value; then the exact extremes
        new_p = (lb_p <= _estimate(p_scans, Q, False)[:, None]) | (ub_p >= _estimate(p_scans, Q, True)[:, None])
        new_p &= ~seen_p
        new_v = (lb_v <= _estimate(v_scans, Q, False)[:, None]) | (ub_v >= _estimate(v_scans, Q, True)[:, None])
        new_v &= ~seen_v
        seen_p |= new_p
        scan_p, scan_pv = scan_pos(new_p)
        p_scans.append(scan_p)
        pv_scans.append(scan_pv)
        v_scans += [scan_vel(new_v), scan_pv]
        extreme = {}
        for name, scans, x, xsq, qx, qsq in (("p", p_scans, self._pos, self._pos_sq, qp, qp_sq),
                                             ("v", v_scans, self._vel, self._vel_sq, qv, qv_sq)):
            for largest, fill, ufunc in ((False, np.inf, np.minimum), (True, -np.inf, np.maximum)):
                qid, rws = _may_reach(scans, _estimate(scans, Q, largest), largest)
                out = np.full(Q, fill)
                ufunc.at(out, qid, _exact_sq(qx, qsq, x, xsq, qid, rws))
                extreme[name, largest] = out
        # per query: min and range of 1 / (1 + MSE) for both terms, as minmax_normalise sees them
        sp_lo, sp_hi = 1.0 / (1.0 + extreme["p", True] / Dp), 1.0 / (1.0 + extreme["p", False] / Dp)
        sv_lo, sv_hi = 1.0 / (1.0 + extreme["v", True] / Dv), 1.0 / (1.0 + extreme["v", False] / Dv)
        norm = np.stack([sp_lo, sp_hi - sp_lo, sv_lo, sv_hi - sv_lo], 1)  # (Q, 4)
        with np.errstate(divide="ignore"):  # score error per unit of squared-distance error
            gain = np.where(norm[:, 1::2] > 0, 2.0 / (np.array([Dp, Dv]) * norm[:, 1::2]), 0.0)  # (Q, 2)

        def score(dp, dv, n):  # n: (rows, 4) normalisation per row of dp, dv
            return (_unit_score(dp, Dp, n[:, 0:1], n[:, 1:2]) + _unit_score(dv, Dv, n[:, 2:3], n[:, 3:4]))

        def intervals(sp, sv):  # approximate scores of scanned position rows, -inf on padding
            s = score(sp.d.astype(np.float64), sv.d.astype(np.float64), norm[sp.r])
            s[self._p_index[sp.b] < 0] = -np.inf
            return s, gain[sp.r, 0] * sp.err + gain[sp.r, 1] * sv.err + 1e-12

        scored = [intervals(sp, sv) for sp, sv in zip(p_scans, pv_scans)]

        def add_position_scan(mask):
            scan_p, scan_pv = scan_pos(mask)
            p_scans.append(scan_p)
            scored.append(intervals(scan_p, scan_pv))

        def mth_best_lower_end():  # (Q,) m-th best lower end of the score intervals scanned so far
            return _kth_largest(np.concatenate([s - e[:, None] for s, e in scored]),
                                np.concatenate([sp.r for sp in p_scans]), Q, k)

        # 3. the unscanned position blocks of best score bound, then all whose bound reaches s_m
        ub_s = score(np.maximum(lb_p, 0.0), np.maximum(lb_pv, 0.0), norm)  # (Q, nb)
        best = np.zeros_like(seen_p)
        best[rows[:, None], np.argpartition(np.where(seen_p, -np.inf, ub_s), nb - n_seed, axis=1)[:, nb - n_seed :]] = True
        best &= ~seen_p
        seen_p |= best
        add_position_scan(best)
        add_position_scan((ub_s >= mth_best_lower_end()[:, None]) & ~seen_p)
        s_m = mth_best_lower_end()
        # rows whose score may reach s_m: exact float64 scores, then the k best per query
        qid, rws = [], []
        for sp, (s, e) in zip(p_scans, scored):
            i, j = np.nonzero(s >= (s_m[sp.r] - e)[:, None])
            qid.append(sp.r[i])
            rws.append(self._p_index[sp.b[i], j])
        qid, rws = np.concatenate(qid), np.concatenate(rws)
        val = score(_exact_sq(qp, qp_sq, self._pos, self._pos_sq, qid, rws)[:, None],
                    _exact_sq(qv, qv_sq, self._vel, self._vel_sq, qid, rws)[:, None], norm[qid])[:, 0]
        order = np.lexsort((rws, -val, qid))  # per query: best first, equal scores lower index first
        qid, rws, val = qid[order], rws[order], val[order]
        keep = np.arange(len(qid)) - np.searchsorted(qid, qid) < k
        idx, val = rws[keep].reshape(Q, k)[:, ::-1], val[keep].reshape(Q, k)[:, ::-1]
        return np.ascontiguousarray(idx), np.ascontiguousarray(val)
