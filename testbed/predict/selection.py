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

import numpy as np

__all__ = [
    "PGS_REDUCTIONS",
    "mse_matrix",
    "minmax_normalise",
    "stes_scores",
    "stes_select",
    "pgs_scores",
    "pgs_select",
    "random_select",
    "top_m",
    "STESIndex",
]

PGS_REDUCTIONS = ("min_similarity", "max_similarity")
_CHUNK_ELEMS = 8_000_000  # bound on temporary elements per block of work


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
    d = (a0 * a0).sum(1)[:, None] + (b0 * b0).sum(1)[None, :] - 2.0 * (a0 @ b0.T)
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
    (least similar first). Entries of -inf are never chosen over finite ones. Ties: lower index is
    treated as more similar (placed later)."""
    Q, n = scores.shape
    k = min(m, n)
    if k <= 0:
        return np.zeros((Q, 0), np.int64)
    if k < n:
        part = np.argpartition(-scores, k - 1, axis=1)[:, :k]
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


def pgs_scores(query_past: np.ndarray, pred: np.ndarray, cand_past: np.ndarray, cand_future: np.ndarray,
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
        raise ValueError(f"pgs_scores: reduce={reduce!r}, expected one of {PGS_REDUCTIONS}")
    q = _as_traj(query_past, "pgs_scores: query_past", 3)
    y = _as_traj(pred, "pgs_scores: pred", 4)
    cp = _as_traj(cand_past, "pgs_scores: cand_past", 4)
    cf = _as_traj(cand_future, "pgs_scores: cand_future", 4)
    Q, K = y.shape[:2]
    C = cp.shape[1]
    if q.shape[0] != Q or cp.shape[:2] != (Q, C) or cf.shape[:2] != (Q, C):
        raise ValueError(f"pgs_scores: inconsistent shapes query {q.shape}, pred {y.shape}, "
                         f"cand_past {cp.shape}, cand_future {cf.shape}")
    if cp.shape[2] != q.shape[1] or cf.shape[2] != y.shape[2]:
        raise ValueError("pgs_scores: candidate past/future steps differ from query past/prediction steps")
    if cand_valid is not None:
        cand_valid = np.asarray(cand_valid, dtype=bool)
        if cand_valid.shape != (Q, C):
            raise ValueError(f"pgs_scores: cand_valid has shape {cand_valid.shape}, expected {(Q, C)}")
    full_q = np.concatenate([np.broadcast_to(q[:, None], (Q, K) + q.shape[1:]), y], axis=2)  # (Q, K, T, 2)
    full_c = np.concatenate([cp, cf], axis=2)  # (Q, C, T, 2)
    qp, qv = _flat_features(full_q)  # (Q, K, D)
    cpos, cvel = _flat_features(full_c)  # (Q, C, D)
    out = np.empty((Q, C))
    T = full_c.shape[2]
    step = max(1, _CHUNK_ELEMS // max(1, K * C * T * 2))
    for s in range(0, Q, step):
        sl = slice(s, s + step)
        dp = ((qp[sl, :, None, :] - cpos[sl, None, :, :]) ** 2).mean(-1)  # (q, K, C)
        dv = ((qv[sl, :, None, :] - cvel[sl, None, :, :]) ** 2).mean(-1)
        valid = None if cand_valid is None else cand_valid[sl, None, :]
        sk = minmax_normalise(1.0 / (1.0 + dp), valid) + minmax_normalise(1.0 / (1.0 + dv), valid)
        out[sl] = sk.min(axis=1) if reduce == "min_similarity" else sk.max(axis=1)
    return out


def pgs_select(query_past: np.ndarray, pred: np.ndarray, cand_index: np.ndarray, pool_past: np.ndarray,
               pool_future: np.ndarray, m: int, reduce: str = "min_similarity") -> np.ndarray:
    """Re-rank candidates (e.g. the STES top-C) by PG-ES and keep the top ``m``.

    cand_index: ``(Q, C)`` int pool indices, -1 = empty slot; pool_past ``(P, T_OBS, 2)``,
    pool_future ``(P, T_PRED, 2)`` world [m]. Returns ``(Q, min(m, C))`` int64 POOL indices ordered
    least..most similar; slots that could only be filled with empty candidates are -1 (at the front).
    """
    cand_index = np.asarray(cand_index, dtype=np.int64)
    if cand_index.ndim != 2:
        raise ValueError(f"pgs_select: cand_index has shape {cand_index.shape}, expected (Q, C)")
    valid = cand_index >= 0
    safe = np.where(valid, cand_index, 0)
    pool_past = np.asarray(pool_past, dtype=np.float64)
    pool_future = np.asarray(pool_future, dtype=np.float64)
    if valid.any() and cand_index.max() >= len(pool_past):
        raise ValueError(f"pgs_select: candidate index {cand_index.max()} outside pool of {len(pool_past)}")
    if cand_index.shape[1] == 0 or len(pool_past) == 0:
        return np.full((cand_index.shape[0], 0 if cand_index.shape[1] == 0 else min(m, cand_index.shape[1])),
                       -1, np.int64)
    s = pgs_scores(query_past, pred, pool_past[safe], pool_future[safe], reduce, cand_valid=valid)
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


class _Blocks:
    """Feature vectors ``(P, D)`` cut into blocks of ``block`` rows along a Morton curve of ``key``
    ``(P, k)``; each block keeps its rows, squared norms, centroid and radius (a bounding ball)."""

    def __init__(self, x: np.ndarray, key: np.ndarray, block: int):
        P = len(x)
        order = _morton_order(key)
        nb = max(1, -(-P // block))
        self.order = np.concatenate([order, np.full(nb * block - P, -1, np.int64)]).reshape(nb, block)
        self.valid = self.order >= 0
        self.data = x[np.where(self.valid, self.order, 0)]  # (nb, block, D)
        self.sq = (self.data**2).sum(-1)
        n = np.maximum(self.valid.sum(1), 1)[:, None]
        self.centre = (self.data * self.valid[..., None]).sum(1) / n
        self.centre_sq = (self.centre**2).sum(1)
        dist = np.sqrt(np.where(self.valid, ((self.data - self.centre[:, None]) ** 2).sum(-1), 0.0))
        self.radius = dist.max(1) * (1 + 1e-9) + 1e-9  # slack for rounding in the bounds

    def centre_dist(self, qx: np.ndarray, qsq: np.ndarray) -> np.ndarray:
        """``(Q, nb)`` Euclidean distance of each query to each block centroid."""
        return np.sqrt(np.maximum(qsq[:, None] + self.centre_sq[None] - 2.0 * qx @ self.centre.T, 0.0))

    def sq_dist(self, qx, qsq, rows, blocks, data=None, data_sq=None) -> np.ndarray:
        """Squared distances (sums) of query ``rows`` to every member of ``blocks`` -> (n, block)."""
        data = self.data if data is None else data
        data_sq = self.sq if data_sq is None else data_sq
        dot = np.einsum("nd,nbd->nb", qx[rows], data[blocks])
        d = qsq[rows, None] + data_sq[blocks] - 2.0 * dot
        np.maximum(d, 0.0, out=d)
        return d

    def extreme(self, qx: np.ndarray, qsq: np.ndarray, largest: bool) -> np.ndarray:
        """Exact min (or max) over all rows of the squared distance to each query -> (Q,).

        Blocks are scanned in order of their bound (most promising first), doubling the number
        scanned per round, until no unscanned block's bound can beat the best value found."""
        Q = len(qx)
        nb = len(self.order)
        cd = self.centre_dist(qx, qsq)
        if largest:  # maximise: bound = upper bound; work with negated values to minimise
            bound = -((cd + self.radius) ** 2)
        else:
            bound = np.maximum(cd - self.radius, 0.0) ** 2
        rank = np.argsort(bound, axis=1)
        best = np.full(Q, np.inf)
        scanned = np.zeros(Q, np.int64)
        target = np.full(Q, min(nb, 2))
        active = np.arange(Q)
        while len(active):
            r, b = _next_blocks(rank, active, scanned, target)
            d = self.sq_dist(qx, qsq, r, b)
            d = np.where(self.valid[b], -d if largest else d, np.inf).min(1)
            np.minimum.at(best, r, d)
            more = scanned[active] < nb
            nxt = np.where(more, bound[active, rank[active, np.minimum(scanned[active], nb - 1)]], np.inf)
            active = active[more & (nxt < best[active])]
            target[active] = np.minimum(nb, 2 * scanned[active])
        return -best if largest else best


def _next_blocks(rank: np.ndarray, active: np.ndarray, scanned: np.ndarray, target: np.ndarray):
    """(query rows, block ids) for ranks [scanned, target) of each active query; advances ``scanned``."""
    counts = target[active] - scanned[active]
    r = np.repeat(active, counts)
    offs = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
    b = rank[r, scanned[r] + offs]
    scanned[active] = target[active]
    return r, b


def _morton_order(key: np.ndarray, bits: int = 10) -> np.ndarray:
    """Row indices of ``key`` (P, k) sorted along a Morton (Z-order) curve of its quantised columns."""
    P, k = key.shape
    if P == 0:
        return np.zeros(0, np.int64)
    lo, hi = key.min(0), key.max(0)
    q = ((key - lo) / np.where(hi > lo, hi - lo, 1.0) * (2**bits - 1)).astype(np.uint64)
    code = np.zeros(P, np.uint64)
    for bit in range(bits):
        for d in range(k):
            code |= ((q[:, d] >> np.uint64(bit)) & np.uint64(1)) << np.uint64(k * bit + d)
    return np.argsort(code, kind="stable")


class STESIndex:
    """Exact STES top-m over a fixed pool, fast for large pools (built once, queried many times).

    How it stays exact without scoring all Q x P pairs: the pool's position vectors (2T dims) are cut
    into blocks of nearby trajectories (Morton order of the mean position) and, separately, its
    velocity vectors (2(T-1) dims) into blocks of similar mean velocity; each block keeps a bounding
    ball. The triangle inequality bounds every member's distance to a query from the ball, so per query

    1. the exact min and max of MSE_p and MSE_v over the pool (the min-max normalisation needs all
       four) scan only blocks whose bound can beat the best value of the most promising block;
    2. with the normalisation known, each position block gets an upper bound of the summed score
       (its velocity ball bounds the velocity term); blocks are scanned best bound first, doubling
       the number scanned, until the m-th best exact score is >= every remaining bound.

    All (query, block) pairs of a phase are scored in one vectorised gather. Results equal
    ``top_m(stes_scores(...), m)`` up to float rounding (ties may pick different equal-score rows).
    """

    DENSE_BELOW = 4096
    """Pools smaller than this are scored densely (faster than the block scan there)."""

    def __init__(self, pool_past: np.ndarray, block: int = 64):
        p = _as_traj(pool_past, "STESIndex: pool_past", 3)
        if p.shape[1] < 2:
            raise ValueError("STESIndex: need at least 2 observed steps for velocities")
        self.size, self.t_obs = len(p), p.shape[1]
        self._past = p
        pos, vel = _flat_features(p)
        self._ref_p = pos.mean(0) if len(p) else np.zeros(pos.shape[1])
        self._ref_v = vel.mean(0) if len(p) else np.zeros(vel.shape[1])
        pos, vel = pos - self._ref_p, vel - self._ref_v
        self.pblocks = _Blocks(pos, p.mean(1), block)
        self.vblocks = _Blocks(vel, p[:, -1] - p[:, 0], block)
        # velocities in position-block order, with their own bounding balls, for the scoring phase
        safe = np.where(self.pblocks.valid, self.pblocks.order, 0)
        self.pvel = vel[safe]
        self.pvel_sq = (self.pvel**2).sum(-1)
        w = self.pblocks.valid[..., None]
        self.pvel_c = (self.pvel * w).sum(1) / np.maximum(self.pblocks.valid.sum(1), 1)[:, None]
        self.pvel_r = np.sqrt(np.where(self.pblocks.valid, ((self.pvel - self.pvel_c[:, None]) ** 2).sum(-1),
                                       0.0)).max(1) * (1 + 1e-9) + 1e-9

    def select(self, query_past: np.ndarray, m: int, return_scores: bool = False):
        """Exact top-``m`` by STES, ``(Q, min(m, P))`` int64 pool indices ordered least..most similar
        (and their scores, same shape, when ``return_scores``)."""
        q = _as_traj(query_past, "STESIndex.select: query_past", 3)
        if q.shape[1] != self.t_obs:
            raise ValueError(f"STESIndex.select: query has {q.shape[1]} steps, pool has {self.t_obs}")
        Q, k = len(q), min(m, self.size)
        if k <= 0:
            empty = np.zeros((Q, 0), np.int64)
            return (empty, np.zeros((Q, 0))) if return_scores else empty
        if self.size < self.DENSE_BELOW:
            scores = stes_scores(q, self._past)
            idx = top_m(scores, k)
            return (idx, np.take_along_axis(scores, idx, 1)) if return_scores else idx
        return self._select_blocks(q, k, return_scores)

    def _select_blocks(self, q: np.ndarray, k: int, return_scores: bool):
        Q = len(q)
        qp, qv = _flat_features(q)
        qp, qv = qp - self._ref_p, qv - self._ref_v
        qp_sq, qv_sq = (qp**2).sum(1), (qv**2).sum(1)
        Dp, Dv = qp.shape[1], qv.shape[1]
        pb, vb = self.pblocks, self.vblocks
        # 1. exact extremes of both MSEs -> per-query normalisation
        sp_hi = 1 / (1 + pb.extreme(qp, qp_sq, False) / Dp)
        sp_lo = 1 / (1 + pb.extreme(qp, qp_sq, True) / Dp)
        sv_hi = 1 / (1 + vb.extreme(qv, qv_sq, False) / Dv)
        sv_lo = 1 / (1 + vb.extreme(qv, qv_sq, True) / Dv)
        ap = np.where(sp_hi > sp_lo, 2 / np.where(sp_hi > sp_lo, sp_hi - sp_lo, 1), 0.0)[:, None]
        av = np.where(sv_hi > sv_lo, 2 / np.where(sv_hi > sv_lo, sv_hi - sv_lo, 1), 0.0)[:, None]
        sp_lo, sv_lo = sp_lo[:, None], sv_lo[:, None]

        def score(dp_sum, dv_sum, rows):
            a_p, a_v = ap[rows], av[rows]
            sp = np.where(a_p > 0, a_p * (1 / (1 + dp_sum / Dp) - sp_lo[rows]) - 1, 0.0)
            sv = np.where(a_v > 0, a_v * (1 / (1 + dv_sum / Dv) - sv_lo[rows]) - 1, 0.0)
            return sp + sv

        # 2. block upper bounds of the score, then best-first scanning with doubling
        cdp = pb.centre_dist(qp, qp_sq)
        cdv = np.sqrt(np.maximum(qv_sq[:, None] + (self.pvel_c**2).sum(1)[None] - 2 * qv @ self.pvel_c.T, 0))
        ub = score(np.maximum(cdp - pb.radius, 0) ** 2, np.maximum(cdv - self.pvel_r, 0) ** 2, np.arange(Q))
        nb, block = pb.order.shape
        rank = np.argsort(-ub, axis=1)
        scanned = np.zeros(Q, np.int64)
        target = np.full(Q, min(nb, -(-k // block) + 1))
        best_val = np.full((Q, k), -np.inf)
        best_idx = np.full((Q, k), -1, np.int64)
        active = np.arange(Q)
        while len(active):
            counts = target[active] - scanned[active]
            r, b = _next_blocks(rank, active, scanned, target)
            dps = pb.sq_dist(qp, qp_sq, r, b)
            dvs = pb.sq_dist(qv, qv_sq, r, b, self.pvel, self.pvel_sq)
            s = np.where(pb.valid[b], score(dps, dvs, r), -np.inf)  # (n, block)
            # merge into each query's running top-k: rows of the same query are contiguous in r
            starts = np.searchsorted(r, active)
            n_blk = counts.max()
            grid_s = np.full((len(active), n_blk * block), -np.inf)
            grid_i = np.full((len(active), n_blk * block), -1, np.int64)
            slot = np.arange(len(r)) - np.repeat(starts, counts)
            row_of = np.repeat(np.arange(len(active)), counts)
            cols = (slot[:, None] * block + np.arange(block)[None]).ravel()
            grid_s[np.repeat(row_of, block), cols] = s.ravel()
            grid_i[np.repeat(row_of, block), cols] = pb.order[b].ravel()
            all_s = np.concatenate([best_val[active], grid_s], axis=1)
            all_i = np.concatenate([best_idx[active], grid_i], axis=1)
            part = np.argpartition(-all_s, k - 1, axis=1)[:, :k]
            best_val[active] = np.take_along_axis(all_s, part, 1)
            best_idx[active] = np.take_along_axis(all_i, part, 1)
            kth = best_val[active].min(1)
            more = scanned[active] < nb
            nxt = np.where(more, ub[active, rank[active, np.minimum(scanned[active], nb - 1)]], -np.inf)
            go = more & (nxt >= kth)
            active = active[go]
            target[active] = np.minimum(nb, 2 * scanned[active])
        order = np.lexsort((-best_idx, best_val), axis=1)
        idx, vals = np.take_along_axis(best_idx, order, 1), np.take_along_axis(best_val, order, 1)
        return (idx, vals) if return_scores else idx
