"""Exact STES top-m over a large, fixed pool (:class:`STESIndex`): a block k-d tree with bounds,
so that a query scans only the blocks that can hold its extremes or its best examples, and the
result equals the dense :func:`testbed.predict.selection.stes_select` exactly.

Two searches over the same blocks give the same answers: a compiled one per query
(:mod:`testbed.predict.stes_kernels`, with numba; queries on all cores) and a
vectorised numpy one (without numba, or with ``TESTBED_NUMBA=0``)."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from testbed import compiled_kernels
from testbed.parallel import default_workers, thread_pool
from testbed.predict.selection import CHUNK_ELEMS, as_trajectories, flat_features, stes_scores, top_m

__all__ = ["STESIndex", "kd_order", "compiled_available"]

_MODULE = "testbed.predict.stes_kernels"


def compiled_available() -> bool:
    """Whether :class:`STESIndex` searches with the compiled kernels by default: numba is installed and
    the environment variable ``TESTBED_NUMBA`` is not ``0`` (:mod:`testbed.compiled_kernels`)."""
    return compiled_kernels.load(_MODULE) is not None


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

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(centre, half, rlo, rhi), as the compiled search takes them."""
        return self.centre, self.half, self.rlo, self.rhi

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

    With numba (and ``compiled`` not False) each query instead runs its own branch and bound over the
    same blocks and bounds in compiled code, scanning in float64 only the blocks whose bound can
    still change its extremes or its top m (:func:`testbed.predict.stes_kernels.stes_top_k`); the
    answer is the same. ``tree=False`` (compiled only) skips the tree: every query scans every row
    in compiled code, which costs more per query but almost nothing to build, for a pool that
    changes between two queries (:meth:`testbed.predict.pool.ExamplePool.stes_index` chooses);
    pools smaller than :attr:`DENSE_BELOW` are scanned so too.
    """

    DENSE_BELOW = 2048
    """Pools smaller than this are scored densely (faster than the block scan there): by the numpy
    reference, or with numba by the compiled scan of every row."""

    BOX_DIMS = 3
    """Principal directions spanned by each block's box (more: tighter boxes, costlier bounds)."""

    def __init__(self, pool_past: np.ndarray, block: int = 128, compiled: bool | None = None,
                 threads: int | None = None, tree: bool = True):
        p = as_trajectories(pool_past, "STESIndex: pool_past", 3)
        if p.shape[1] < 2:
            raise ValueError("STESIndex: need at least 2 observed steps for velocities")
        if block < 1:
            raise ValueError(f"STESIndex: block={block} must be >= 1")
        if compiled and not compiled_available():
            raise ValueError("STESIndex: compiled=True needs numba importable and TESTBED_NUMBA != 0")
        self.size, self.t_obs, self.block = len(p), p.shape[1], int(block)
        self.compiled = compiled_available() if compiled is None else bool(compiled)
        self.threads = max(1, int(threads)) if threads is not None else default_workers()
        self.tree = bool(tree) and self.size >= self.DENSE_BELOW
        self._past = p
        if self.size == 0 or (self.size < self.DENSE_BELOW and not self.compiled):
            return
        if not self.tree and not self.compiled:
            raise ValueError("STESIndex: tree=False needs the compiled search (numba)")
        pos, vel = flat_features(p)
        self._ref_p, self._ref_v = pos.mean(0), vel.mean(0)  # as mse_matrix centres the pool
        self._pos, self._vel = pos - self._ref_p, vel - self._ref_v  # (P, 2T), (P, 2(T-1)) float64
        self._pos_sq, self._vel_sq = (self._pos * self._pos).sum(1), (self._vel * self._vel).sum(1)
        self._max_sq = max(float(self._pos_sq.max()), float(self._vel_sq.max()))
        if not self.tree:  # the compiled scan of every row reads the vectors transposed
            self._pos_t, self._vel_t = np.ascontiguousarray(self._pos.T), np.ascontiguousarray(self._vel.T)
            del self._pos, self._vel
            return
        self._basis_p = _principal_basis(self._pos, self.BOX_DIMS)
        self._basis_v = _principal_basis(self._vel, self.BOX_DIMS)
        cp, rp = _project(self._pos, self._basis_p)
        cv, rv = _project(self._vel, self._basis_v)
        # position blocks: their rows, their rows' velocities, a position and a velocity box
        self._p_index, self._p_safe = _blocked(kd_order(cp, self.block), self.block)
        self._p_box = _Boxes(cp[self._p_safe], rp[self._p_safe])
        self._pv_box = _Boxes(cv[self._p_safe], rv[self._p_safe])
        # velocity blocks, for the velocity extremes
        v_index, self._v_safe = _blocked(kd_order(cv, self.block), self.block)
        self._v_box = _Boxes(cv[self._v_safe], rv[self._v_safe])
        if self.compiled:  # float64 rows in block order (the compiled search scans them exactly)
            ps, vs = self._p_safe.ravel(), self._v_safe.ravel()
            self._kernel_arrays = (
                np.ascontiguousarray(self._pos[ps]), self._pos_sq[ps], np.ascontiguousarray(self._vel[ps]),
                self._vel_sq[ps], np.ascontiguousarray(self._p_index.ravel()), self._p_box.arrays(),
                self._pv_box.arrays(), np.ascontiguousarray(self._vel[vs]), self._vel_sq[vs],
                np.ascontiguousarray(v_index.ravel()), self._v_box.arrays())
            del self._pos, self._vel  # the kernel reads its block-ordered copies only
        else:  # float32 block rows for the vectorised scans
            self._p_rows = _BlockRows(self._pos, self._p_safe)
            self._pv_rows = _BlockRows(self._vel, self._p_safe)
            self._v_rows = _BlockRows(self._vel, self._v_safe)

    @property
    def nbytes(self) -> int:
        """Bytes held by the index's own arrays (not counting the pool past it keeps; views counted once)."""
        arrays = []
        for value in self.__dict__.values():
            if isinstance(value, (_Boxes, _BlockRows)):
                value = tuple(value.__dict__.values())
            for a in value if isinstance(value, tuple) else (value,):
                for x in a if isinstance(a, tuple) else (a,):
                    if isinstance(x, np.ndarray):
                        arrays.append(x)
        seen, total = {id(self._past)}, 0
        for x in arrays:
            base = x if x.base is None else x.base
            if id(base) not in seen:
                seen.add(id(base))
                total += base.nbytes
        return total

    def select(self, query_past: np.ndarray, m: int, return_scores: bool = False):
        """Exact top-``m`` by STES, ``(Q, min(m, P))`` int64 pool indices ordered least..most similar
        (and their scores, same shape, when ``return_scores``)."""
        q = as_trajectories(query_past, "STESIndex.select: query_past", 3)
        if q.shape[1] != self.t_obs:
            raise ValueError(f"STESIndex.select: query has {q.shape[1]} steps, pool has {self.t_obs}")
        if m < 0:
            raise ValueError(f"STESIndex.select: m={m} must be >= 0")
        Q, k = len(q), min(m, self.size)
        if k <= 0 or Q == 0:
            empty = np.zeros((Q, max(k, 0)), np.int64)
            return (empty, np.zeros(empty.shape)) if return_scores else empty
        if self.size < self.DENSE_BELOW and not self.compiled:
            scores = stes_scores(q, self._past)
            idx = top_m(scores, k)
            return (idx, np.take_along_axis(scores, idx, 1)) if return_scores else idx
        if self.compiled:
            return self._select_compiled(q, k, return_scores)
        step = max(1, CHUNK_ELEMS // (8 * len(self._p_index)))  # bounds the (queries, blocks) arrays
        parts = [self._select_blocks(q[s : s + step], k) for s in range(0, Q, step)]
        idx = np.concatenate([a for a, _ in parts])
        return (idx, np.concatenate([b for _, b in parts])) if return_scores else idx

    def _select_compiled(self, q: np.ndarray, k: int, return_scores: bool):
        qp, qv = flat_features(q)
        qp, qv = np.ascontiguousarray(qp - self._ref_p), np.ascontiguousarray(qv - self._ref_v)
        qp_sq, qv_sq = (qp * qp).sum(1), (qv * qv).sum(1)
        if not self.tree:
            return self._threaded(len(q), k, return_scores, lambda s, idx, val: compiled_kernels.load(_MODULE).stes_scan_all(
                qp[s], qp_sq[s], qv[s], qv_sq[s], k, self._pos_t, self._pos_sq, self._vel_t, self._vel_sq, idx, val))
        cpq, rpq = _project(qp, self._basis_p)
        cvq, rvq = _project(qv, self._basis_v)
        slack_p = 1e-10 * (1.0 + qp_sq + self._max_sq)  # as in _select_blocks
        slack_v = 1e-10 * (1.0 + qv_sq + self._max_sq)
        return self._threaded(len(q), k, return_scores, lambda s, idx, val: compiled_kernels.load(_MODULE).stes_top_k(
            qp[s], qp_sq[s], qv[s], qv_sq[s], cpq[s], rpq[s], cvq[s], rvq[s], slack_p[s], slack_v[s], k,
            *self._kernel_arrays, self.block, idx, val))

    def _threaded(self, Q: int, k: int, return_scores: bool, kernel):
        """Run ``kernel(slice, idx, val)`` (best first into ``(n, k)`` outputs) on slices of the Q
        queries on :attr:`threads` plain threads (the kernels release the GIL; no OpenMP pool beside
        torch's to spin); returns the selection least similar first."""
        idx, val = np.empty((Q, k), np.int64), np.empty((Q, k))
        n = min(self.threads, Q)
        cuts = np.linspace(0, Q, n + 1).astype(int)
        jobs = [slice(a, b) for a, b in zip(cuts[:-1], cuts[1:])]
        if n <= 1:
            kernel(jobs[0], idx, val)
        else:
            list(thread_pool("stes", n).map(lambda s: kernel(s, idx[s], val[s]), jobs))
        idx, val = np.ascontiguousarray(idx[:, ::-1]), np.ascontiguousarray(val[:, ::-1])  # least similar first
        return (idx, val) if return_scores else idx

    def _select_blocks(self, q: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        Q, block = len(q), self.block
        qp, qv = flat_features(q)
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
