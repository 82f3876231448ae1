"""The numba kernels behind :mod:`testbed.sim.compiled` (imported only when numba is installed;
see there for why they give numpy's bytes)."""

import numba
import numpy as np

__all__ = ["pair_exponent", "pair_forces", "steer", "clearance_grid"]

_jit = numba.njit(cache=True, nogil=True, fastmath=False, error_model="numpy")


@_jit
def _minimum(a, b):  # np.minimum: a if smaller, NaN passed on, else (ties too) b
    return a if (a < b or a != a) else b


@_jit
def _maximum(a, b):  # np.maximum: a if larger, NaN passed on, else (ties too) b
    return a if (a > b or a != a) else b


@_jit
def pair_exponent(x, v, pair_index, k, scaled_radius_sum, anticipation, anticipate, scale, out):
    """The repulsion's exponent per pair (before the exponential), into ``out`` ``(k,)``."""
    for e in range(k):
        i = pair_index[e]
        j = pair_index[k + e]
        d0 = x[i, 0] - x[j, 0]
        d1 = x[i, 1] - x[j, 1]
        d2 = v[i, 0] * anticipation - v[j, 0] * anticipation  # -y = (v_i - v_j) * anticipation
        d3 = v[i, 1] * anticipation - v[j, 1] * anticipation
        dist = np.sqrt(d0 * d0 + d1 * d1)
        y2 = d2 * d2 + d3 * d3
        e0 = d0 + d2
        e1 = d1 + d3
        b = np.sqrt(e0 * e0 + e1 * e1)
        b = b + dist
        if anticipate:
            b = b * b
            b = b - y2
            b = np.sqrt(_maximum(b, 0.0))
        b = b * scale
        b = b + scaled_radius_sum[e]
        out[e] = _minimum(b, 0.0)


@_jit
def pair_forces(x, heading, pair_index, k, mag_in, cutoff, half, base, evade, evasion_scale, sides, sided,
           scratch, acc):
    """Forces of the pairs summed per pedestrian into ``acc`` ``(n, 2)``: side i's terms in pair
    order, then side j's (``np.bincount`` over ``pair_index`` = ped_i then ped_j)."""
    n = acc.shape[0]
    for a in range(n):
        acc[a, 0] = 0.0
        acc[a, 1] = 0.0
    for e in range(k):
        i = pair_index[e]
        j = pair_index[k + e]
        d0 = x[i, 0] - x[j, 0]
        d1 = x[i, 1] - x[j, 1]
        dist = np.sqrt(d0 * d0 + d1 * d1)
        mag = mag_in[e] * (1.0 if dist <= cutoff else 0.0)
        dist = _maximum(dist, 1e-9)
        u0 = d0 / dist
        u1 = d1 / dist
        hxi, hyi = heading[i, 0], heading[i, 1]
        hxj, hyj = heading[j, 0], heading[j, 1]
        cos_i = -(hxi * u0 + hyi * u1)  # j ahead of i: > 0
        cos_j = hxj * u0 + hyj * u1  # i ahead of j: > 0
        w_i = cos_i * half + base
        w_j = cos_j * -half + -base
        w_i = w_i * mag
        w_j = w_j * mag
        fxi = u0 * w_i
        fxj = u0 * w_j
        fyi = u1 * w_i
        fyj = u1 * w_j
        if evade:
            side = _minimum(hxi * hxj + hyi * hyj, 0.0)
            ahead = _minimum(cos_i, cos_j)
            side = side * (1.0 if ahead > 0.0 else 0.0)
            side = side * mag
            side = side * evasion_scale
            side_i = side
            side_j = side
            if sided:
                side_i = side * sides[0, e]
                side_j = side * sides[1, e]
            fxi = fxi + hyi * side_i
            fxj = fxj + hyj * side_j
            fyi = fyi - hxi * side_i
            fyj = fyj - hxj * side_j
        acc[i, 0] += fxi
        acc[i, 1] += fyi
        scratch[0, e] = fxj
        scratch[1, e] = fyj
    for e in range(k):
        j = pair_index[k + e]
        acc[j, 0] += scratch[0, e]
        acc[j, 1] += scratch[1, e]


@_jit
def clearance_grid(p, lo_x, lo_y, hi_x, hi_y, gx0, gy0, inv, cells_x, cells_y, field, exact_within,
                    dist, normals, sampled, near):
    """Bounds edge (gaps left, right, bottom, top; the first of equal ones) and grid cell per
    point; the grid value where it is closer, except for the near ones (listed in ``near``).
    Returns how many are near, or -1 for points the numpy path must take."""
    k = 0
    for a in range(p.shape[0]):
        x = p[a, 0]
        y = p[a, 1]
        if not (abs(x) < 1e15 and abs(y) < 1e15):  # NaN too
            return -1
        d = x - lo_x
        nx, ny = 1.0, 0.0
        g = hi_x - x
        if g < d:
            d, nx, ny = g, -1.0, 0.0
        g = y - lo_y
        if g < d:
            d, nx, ny = g, 0.0, 1.0
        g = hi_y - y
        if g < d:
            d, nx, ny = g, 0.0, -1.0
        ix = int((x - gx0) * inv)  # numpy's astype(int64): truncation
        iy = int((y - gy0) * inv)
        ix = min(max(ix, 0), cells_x - 1)
        iy = min(max(iy, 0), cells_y - 1)
        row = iy * cells_x + ix
        d_obs = field[row, 0]
        sampled[a, 0] = d_obs
        sampled[a, 1] = field[row, 1]
        sampled[a, 2] = field[row, 2]
        if d_obs < exact_within:
            near[k] = a
            k += 1
        elif d_obs < d:
            d, nx, ny = d_obs, field[row, 1], field[row, 2]
        dist[a] = d
        normals[a, 0] = nx
        normals[a, 1] = ny
    return k


@_jit
def steer(goal, v, inverse_tau, interaction, max_accel, radii, d_wall, n_wall, dt, guard, margin, out):
    for a in range(v.shape[0]):
        ax = (goal[a, 0] - v[a, 0]) * inverse_tau[a, 0] + interaction[a, 0]
        ay = (goal[a, 1] - v[a, 1]) * inverse_tau[a, 1] + interaction[a, 1]
        norm = ax * ax
        norm += ay * ay
        norm = np.sqrt(norm)
        if norm > max_accel:  # clip_norm
            scale = max_accel / norm
            ax = ax * scale
            ay = ay * scale
        if guard:  # wall_guard
            nx = n_wall[a, 0]
            ny = n_wall[a, 1]
            toward_now = -(v[a, 0] * nx + v[a, 1] * ny)
            gap_next = d_wall[a] - radii[a] - _maximum(toward_now, 0.0) * dt
            px = v[a, 0] + ax * dt
            py = v[a, 1] + ay * dt
            toward = -(px * nx + py * ny)
            allowed = _maximum(gap_next - margin, 0.0) / dt
            excess = toward - allowed
            if excess > 0:
                ax = ax + (excess / dt) * nx
                ay = ay + (excess / dt) * ny
        out[a, 0] = ax
        out[a, 1] = ay


@_jit
def separate(pos, pair_index, k, radius_sum, tol, passes, active, moved, ever, si, sj):
    """:meth:`testbed.sim.simulator.Simulator._separate_people` on ``pos`` ``(n, 2)`` (in place):
    each pass tests its pairs at the positions before it, sums each side's pushes in pair order
    (the bincounts), then moves everyone by the difference; the next pass takes the pairs with a
    side that moved. ``ever`` ``(n,)``: who moved. Returns how many passes moved someone."""
    n = pos.shape[0]
    for e in range(k):
        active[e] = True
    for a in range(n):
        ever[a] = False
    moving = 0
    for _ in range(passes):
        for a in range(n):
            si[a, 0] = 0.0
            si[a, 1] = 0.0
            sj[a, 0] = 0.0
            sj[a, 1] = 0.0
            moved[a] = False
        hits = 0
        for e in range(k):
            if not active[e]:
                continue
            i = pair_index[e]
            j = pair_index[k + e]
            d0 = pos[i, 0] - pos[j, 0]
            d1 = pos[i, 1] - pos[j, 1]
            dist = np.sqrt(d0 * d0 + d1 * d1)
            excess = radius_sum[e] - tol - dist
            if excess > 0:
                hits += 1
                if dist < 1e-9:  # coincident centres: along x
                    p0 = (0.5 * excess) * 1.0
                    p1 = (0.5 * excess) * 0.0
                else:
                    f = 0.5 * excess / _maximum(dist, 1e-9)
                    p0 = f * d0
                    p1 = f * d1
                si[i, 0] += p0
                si[i, 1] += p1
                sj[j, 0] += p0
                sj[j, 1] += p1
                moved[i] = True
                moved[j] = True
        if hits == 0:
            break
        moving += 1
        for a in range(n):
            pos[a, 0] += si[a, 0] - sj[a, 0]
            pos[a, 1] += si[a, 1] - sj[a, 1]
            if moved[a]:
                ever[a] = True
        for e in range(k):
            if active[e]:
                active[e] = moved[pair_index[e]] or moved[pair_index[k + e]]
    return moving


@_jit
def sample_directions(points, which, stack, cells, ox, oy, inverse, fx_max, fy_max, ix_max, iy_max, nx, o1, o2, o3,
                      out):
    """:func:`testbed.sim.routing.sample_directions` (bilinear, renormalised) into ``out`` ``(n, 2)``;
    stack ``(R * ny * nx, 2)`` float32, cells = ny * nx, o1..o3 the corners' row offsets.
    Returns False for points that are not finite (the numpy path takes those)."""
    rows = stack.shape[0]
    for a in range(points.shape[0]):
        x = points[a, 0]
        y = points[a, 1]
        if not (abs(x) < 1e15 and abs(y) < 1e15):
            return False
        fx = _minimum(_maximum((x - ox) * inverse - 0.5, 0.0), fx_max)
        fy = _minimum(_maximum((y - oy) * inverse - 0.5, 0.0), fy_max)
        cx = min(int(fx), ix_max)
        cy = min(int(fy), iy_max)
        tx = fx - cx
        ty = fy - cy
        i00 = cx + cy * nx + which[a] * cells
        r00, r10, r01, r11 = i00, i00 + o1, i00 + o2, i00 + o3
        if r00 < 0:  # numpy's take wraps negative rows
            r00 += rows
        if r10 < 0:
            r10 += rows
        if r01 < 0:
            r01 += rows
        if r11 < 0:
            r11 += rows
        one_minus_tx = 1 - tx
        lx = np.float64(stack[r00, 0]) * one_minus_tx
        lx += np.float64(stack[r10, 0]) * tx
        ly = np.float64(stack[r00, 1]) * one_minus_tx
        ly += np.float64(stack[r10, 1]) * tx
        hx = np.float64(stack[r01, 0]) * one_minus_tx
        hx += np.float64(stack[r11, 0]) * tx
        hy = np.float64(stack[r01, 1]) * one_minus_tx
        hy += np.float64(stack[r11, 1]) * tx
        one_minus_ty = 1 - ty
        lx *= one_minus_ty
        ly *= one_minus_ty
        hx *= ty
        hy *= ty
        lx += hx
        ly += hy
        norm = np.sqrt(lx * lx + ly * ly)
        if norm > 1e-9:
            out[a, 0] = lx / norm
            out[a, 1] = ly / norm
        else:
            out[a, 0] = 0.0
            out[a, 1] = 0.0
    return True


@_jit
def headings(v, direction, out):
    """:func:`testbed.sim.steering._headings` into ``out`` ``(n, 2)``."""
    for a in range(v.shape[0]):
        speed = v[a, 0] * v[a, 0]
        speed += v[a, 1] * v[a, 1]
        speed = np.sqrt(speed)
        if speed > 0.1:
            out[a, 0] = v[a, 0] / speed
            out[a, 1] = v[a, 1] / speed
        else:
            out[a, 0] = direction[a, 0]
            out[a, 1] = direction[a, 1]


@_jit
def wall_brace(acc, radii, wall_distance, wall_normal, wall_range, inverse_range, wall_cutoff, exponent):
    """The first half of the wall terms of :func:`testbed.sim.steering.interaction_force`: within
    ``wall_range`` of a wall the part of ``acc`` pointing into it is dropped (in place); the wall
    repulsion's exponent per person into ``exponent``. Returns whether anyone is within ``wall_cutoff``."""
    near = False
    for a in range(acc.shape[0]):
        gap = wall_distance[a] - radii[a]
        if gap < wall_range:
            into = acc[a, 0] * wall_normal[a, 0]
            into += acc[a, 1] * wall_normal[a, 1]
            into = _minimum(into, 0.0)
            acc[a, 0] = acc[a, 0] - into * wall_normal[a, 0]
            acc[a, 1] = acc[a, 1] - into * wall_normal[a, 1]
        exponent[a] = _minimum(-gap, 0.0) * inverse_range
        if wall_distance[a] < wall_cutoff:
            near = True
    return near


@_jit
def wall_push(acc, wall_distance, wall_normal, wall_cutoff, strength, magnitude):
    """The second half: ``acc`` += strength * exp(exponent) along the normal within ``wall_cutoff``."""
    for a in range(acc.shape[0]):
        if wall_distance[a] < wall_cutoff:
            m = strength * magnitude[a]
            acc[a, 0] = acc[a, 0] + m * wall_normal[a, 0]
            acc[a, 1] = acc[a, 1] + m * wall_normal[a, 1]
