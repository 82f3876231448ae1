"""The numba kernel behind :class:`testbed.predict.stes_index.STESIndex`'s compiled search
(imported only when numba is installed).

One query at a time (the caller runs slices of the queries on threads: the kernel releases the
GIL), branch and bound over the index's blocks: every block
has a lower and an upper bound on the squared distance of its members to the query (boxes along a
few principal directions plus the range of the residual norms, see ``_Boxes``); a block is scanned,
in float64, only when its bound can still change the answer. Distances are formed as
:func:`testbed.predict.selection.mse_matrix` forms them (``|q|^2 + |x|^2 - 2 q.x`` of vectors centred
at the pool mean, clipped at 0, divided by the dimension) and scores as
:func:`~testbed.predict.selection.stes_scores` and ``minmax_normalise`` do, operation by operation.
"""

import numba
import numpy as np

__all__ = ["stes_top_k"]

_jit = numba.njit(cache=True, nogil=True, fastmath=False, error_model="numpy")
_SCORE_MARGIN = 1e-9  # a score bound counts as reached within this (scores lie in [-2, 2])


@_jit
def _box_bounds(centre, half, rlo, rhi, qc, qr, slack, lb, ub, upper):
    """Lower (and when ``upper``, upper) bounds ``(nb,)`` of the squared distance of a query with box
    coordinates ``qc`` ``(k,)`` and residual norm ``qr`` to each block's members, less/plus ``slack``
    (loops over blocks innermost, so that they vectorise)."""
    k, nb = centre.shape
    for b in range(nb):
        g = max(max(rlo[b] - qr, qr - rhi[b]), 0.0)
        lb[b] = g * g - slack
    if upper:
        for b in range(nb):
            f = qr + rhi[b]
            ub[b] = f * f + slack
    for j in range(k):
        c, h, x = centre[j], half[j], qc[j]
        for b in range(nb):
            a = abs(x - c[b])
            g = max(a - h[b], 0.0)
            lb[b] += g * g
        if upper:
            for b in range(nb):
                f = abs(x - c[b]) + h[b]
                ub[b] += f * f


@_jit
def _sq(q, q_sq, rows, rows_sq, r):
    """Squared distance of query ``q`` to row ``r`` of ``rows`` as mse_matrix forms it (before / D)."""
    dot = 0.0
    for t in range(q.shape[0]):
        dot += q[t] * rows[r, t]
    d = (q_sq + rows_sq[r]) - 2.0 * dot
    return d if d > 0.0 else 0.0


@_jit
def _extreme(q, q_sq, rows, rows_sq, index, block, bound, largest):
    """The pool-wide min (or max when ``largest``) squared distance of the query, over blocks whose
    ``bound`` (lower for the min, upper for the max) can beat the best value found so far."""
    nb = bound.shape[0]
    first = 0
    for b in range(nb):  # seed: the block of best bound
        if (bound[b] > bound[first]) if largest else (bound[b] < bound[first]):
            first = b
    best = -np.inf if largest else np.inf
    for step in range(nb + 1):
        b = first if step == 0 else step - 1
        if step > 0 and b == first:
            continue
        if (bound[b] < best) if largest else (bound[b] > best):
            continue
        for j in range(block):
            r = b * block + j
            if index[r] < 0:
                continue
            d = _sq(q, q_sq, rows, rows_sq, r)
            if (d > best) if largest else (d < best):
                best = d
    return best


@_jit
def _unit(d, dim, lo, span):
    """minmax_normalise of 1 / (1 + MSE) for a squared distance ``d``: ``lo``, ``span`` = min and
    range of 1 / (1 + MSE) over the pool."""
    s = 1.0 / (1.0 + d / dim)
    if span > 0:
        return 2.0 * (s - lo) / span - 1.0
    return 0.0


@_jit
def _insert(val, idx, count, s, i):
    """Insert score ``s`` of pool row ``i`` into the best-first list ``val``/``idx`` (``count`` used
    slots; equal scores: the lower index first); returns the new count."""
    k = val.shape[0]
    pos = count
    while pos > 0 and (s > val[pos - 1] or (s == val[pos - 1] and i < idx[pos - 1])):
        pos -= 1
    if pos >= k:
        return count
    end = min(count, k - 1)
    for t in range(end, pos, -1):
        val[t] = val[t - 1]
        idx[t] = idx[t - 1]
    val[pos] = s
    idx[pos] = i
    return min(count + 1, k)


@_jit
def stes_top_k(qp, qp_sq, qv, qv_sq, cpq, rpq, cvq, rvq, slack_p, slack_v, k,
               p_pos, p_pos_sq, p_vel, p_vel_sq, p_index, p_box, pv_box,
               v_vel, v_vel_sq, v_index, v_box, block, out_idx, out_val):
    """Exact STES top-``k`` of every query into ``out_idx``/``out_val`` ``(Q, k)``, best first.

    qp, qv ``(Q, Dp)``, ``(Q, Dv)``: centred position and velocity vectors of the queries; *_sq their
    squared norms; cpq, rpq / cvq, rvq: their box coordinates and residual norms; slack_*: rounding
    slack of the bounds. p_pos, p_vel ``(nb * block, D)``: the pool rows in position-block order
    (index -1 = padding), v_vel: in velocity-block order; *_box: (centre, half, rlo, rhi) of a block
    kind.
    """
    Q = qp.shape[0]
    Dp, Dv = qp.shape[1], qv.shape[1]
    nb, nbv = p_box[0].shape[1], v_box[0].shape[1]
    for q in range(Q):
        lb_p, ub_p = np.empty(nb), np.empty(nb)
        lb_pv = np.empty(nb)
        lb_v, ub_v = np.empty(nbv), np.empty(nbv)
        _box_bounds(p_box[0], p_box[1], p_box[2], p_box[3], cpq[q], rpq[q], slack_p[q], lb_p, ub_p, True)
        _box_bounds(pv_box[0], pv_box[1], pv_box[2], pv_box[3], cvq[q], rvq[q], slack_v[q], lb_pv, lb_pv, False)
        _box_bounds(v_box[0], v_box[1], v_box[2], v_box[3], cvq[q], rvq[q], slack_v[q], lb_v, ub_v, True)
        p_min = _extreme(qp[q], qp_sq[q], p_pos, p_pos_sq, p_index, block, lb_p, False)
        p_max = _extreme(qp[q], qp_sq[q], p_pos, p_pos_sq, p_index, block, ub_p, True)
        v_min = _extreme(qv[q], qv_sq[q], v_vel, v_vel_sq, v_index, block, lb_v, False)
        v_max = _extreme(qv[q], qv_sq[q], v_vel, v_vel_sq, v_index, block, ub_v, True)
        sp_lo, sp_hi = 1.0 / (1.0 + p_max / Dp), 1.0 / (1.0 + p_min / Dp)
        sv_lo, sv_hi = 1.0 / (1.0 + v_max / Dv), 1.0 / (1.0 + v_min / Dv)
        sp_span, sv_span = sp_hi - sp_lo, sv_hi - sv_lo
        # score bound per position block (scores fall as distances grow)
        ub_s = np.empty(nb)
        for b in range(nb):
            ub_s[b] = (_unit(max(lb_p[b], 0.0), Dp, sp_lo, sp_span) + _unit(max(lb_pv[b], 0.0), Dv, sv_lo, sv_span)
                       + _SCORE_MARGIN)
        val, idx = out_val[q], out_idx[q]
        count = 0
        scanned = np.zeros(nb, np.bool_)
        for c in range(-nb, nb):  # first (c < 0) seeds: the best-bound blocks until k rows are held;
            if c < 0:             # then every other block whose bound reaches the k-th best score
                if count >= k:
                    continue
                b, best = -1, -np.inf
                for e in range(nb):
                    if not scanned[e] and ub_s[e] > best:
                        b, best = e, ub_s[e]
                if b < 0:
                    break
            elif scanned[c] or ub_s[c] < val[k - 1]:
                continue
            else:
                b = c
            scanned[b] = True
            for j in range(block):
                r = b * block + j
                i = p_index[r]
                if i < 0:
                    continue
                s = (_unit(_sq(qp[q], qp_sq[q], p_pos, p_pos_sq, r), Dp, sp_lo, sp_span)
                     + _unit(_sq(qv[q], qv_sq[q], p_vel, p_vel_sq, r), Dv, sv_lo, sv_span))
                if count < k or s > val[k - 1] or (s == val[k - 1] and i < idx[k - 1]):
                    count = _insert(val, idx, count, s, i)


@_jit
def _dots(q, rows_t, out):
    """``out[r] = q . rows_t[:, r]``, summed over the dimensions in order (rows innermost: vectorised)."""
    P = rows_t.shape[1]
    for r in range(P):
        out[r] = 0.0
    for t in range(rows_t.shape[0]):
        x, row = q[t], rows_t[t]
        for r in range(P):
            out[r] += x * row[r]


@_jit
def stes_scan_all(qp, qp_sq, qv, qv_sq, k, pos_t, pos_sq, vel_t, vel_sq, out_idx, out_val):
    """Exact STES top-``k`` of every query by a scan of every pool row (for pools that change
    between queries: nothing to build), into ``out_idx``/``out_val`` ``(Q, k)``, best first.
    pos_t ``(Dp, P)``, vel_t ``(Dv, P)``: the centred pool vectors, transposed; *_sq their squared
    norms; the queries as in :func:`stes_top_k`."""
    Q, P = qp.shape[0], pos_t.shape[1]
    Dp, Dv = qp.shape[1], qv.shape[1]
    dp, dv = np.empty(P), np.empty(P)
    for q in range(Q):
        _dots(qp[q], pos_t, dp)
        _dots(qv[q], vel_t, dv)
        p_min, p_max, v_min, v_max = np.inf, -np.inf, np.inf, -np.inf
        for r in range(P):
            d = (qp_sq[q] + pos_sq[r]) - 2.0 * dp[r]
            d = d if d > 0.0 else 0.0
            dp[r] = d
            p_min, p_max = min(p_min, d), max(p_max, d)
            d = (qv_sq[q] + vel_sq[r]) - 2.0 * dv[r]
            d = d if d > 0.0 else 0.0
            dv[r] = d
            v_min, v_max = min(v_min, d), max(v_max, d)
        sp_lo, sp_hi = 1.0 / (1.0 + p_max / Dp), 1.0 / (1.0 + p_min / Dp)
        sv_lo, sv_hi = 1.0 / (1.0 + v_max / Dv), 1.0 / (1.0 + v_min / Dv)
        sp_span, sv_span = sp_hi - sp_lo, sv_hi - sv_lo
        val, idx = out_val[q], out_idx[q]
        count = 0
        for r in range(P):
            s = _unit(dp[r], Dp, sp_lo, sp_span) + _unit(dv[r], Dv, sv_lo, sv_span)
            if count < k or s > val[k - 1]:  # rows come in index order: a tie never displaces
                count = _insert(val, idx, count, s, r)
