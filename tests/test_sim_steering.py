"""Social force against a brute-force per-pair reference of the documented formulas; wall guard."""

import numpy as np

from testbed.sim.steering import Agents, SocialForceParams, social_force, wall_guard


def _reference(ag: Agents, p: SocialForceParams, d_wall, n_wall, others=None):
    """Loop over ordered pairs, written from the steering module docstring."""
    n = len(ag.positions)
    xs = list(ag.positions) + ([] if others is None else list(others[0]))
    rs = list(ag.radii) + ([] if others is None else list(others[1]))
    vs = list(ag.velocities) + ([] if others is None else list(others[2]))
    acc = np.zeros((n, 2))
    heads = []
    for a in range(n):
        sp = np.linalg.norm(ag.velocities[a])
        heads.append(ag.velocities[a] / sp if sp > 0.1 else ag.direction[a])
    heads += [np.zeros(2)] * (len(xs) - n)
    for a in range(n):
        inter = np.zeros(2)
        for b in range(len(xs)):
            if b == a:
                continue
            d_vec = xs[a] - xs[b]
            d = np.linalg.norm(d_vec)
            if d > p.cutoff:
                continue
            nab = d_vec / d
            y = (vs[b] - vs[a]) * p.anticipation
            eff = 0.5 * np.sqrt((d + np.linalg.norm(d_vec - y)) ** 2 - y @ y)
            mag = p.ped_strength * np.exp(min(rs[a] + rs[b] - eff, 0.0) / p.ped_range)
            cos_a = heads[a] @ (-nab)
            inter += mag * (p.anisotropy + (1 - p.anisotropy) * (1 + cos_a) / 2) * nab
            right = np.array([heads[a][1], -heads[a][0]])
            if b >= n:  # the robot ahead
                inter += p.evasion * mag * max(cos_a, 0.0) ** 2 * right
            else:
                cos_b = heads[b] @ nab
                if cos_a > 0 and cos_b > 0:
                    inter += p.evasion * mag * np.clip(-(heads[a] @ heads[b]), 0, 1) * right
        if d_wall[a] - ag.radii[a] < p.wall_range and inter @ n_wall[a] < 0:
            inter -= (inter @ n_wall[a]) * n_wall[a]  # not pushed into the wall
        if d_wall[a] < p.wall_cutoff:
            inter += p.wall_strength * np.exp(min(ag.radii[a] - d_wall[a], 0.0) / p.wall_range) * n_wall[a]
        acc[a] = (ag.speed[a] * ag.direction[a] - ag.velocities[a]) / ag.tau[a] + inter
    for g in set(ag.group[ag.group >= 0].tolist()):
        members = np.flatnonzero(ag.group == g)
        c = ag.positions[members].mean(axis=0)
        for a in members:
            to_c = c - ag.positions[a]
            dc = np.linalg.norm(to_c)
            if len(members) > 1 and dc > p.group_spread:
                acc[a] += p.group_strength * (dc - p.group_spread) * to_c / dc
    norm = np.linalg.norm(acc, axis=1, keepdims=True)
    return np.where(norm > p.max_accel, acc * p.max_accel / norm, acc)


def test_social_force_matches_pairwise_reference():
    rng = np.random.default_rng(0)
    n = 40
    pos = rng.uniform(0, 6, (n, 2))
    vel = rng.normal(0, 0.8, (n, 2))
    vel[:3] = 0.0  # some people standing: heading falls back to the routing direction
    ang = rng.uniform(0, 2 * np.pi, n)
    ag = Agents(pos, vel, rng.uniform(0.2, 0.3, n), np.stack([np.cos(ang), np.sin(ang)], 1),
                rng.uniform(0.8, 1.6, n), rng.uniform(0.3, 0.7, n), np.array([0, 0, 1, 1, 1] + [-1] * (n - 5)))
    d_wall = rng.uniform(0.2, 2.0, n)
    n_wall = np.stack([np.cos(ang * 3), np.sin(ang * 3)], 1)
    robot = (np.array([[3.0, 3.0]]), np.array([0.35]), np.array([[0.5, -0.2]]))
    params = SocialForceParams(noise=0.0, max_accel=50.0)
    got = social_force(ag, params, d_wall, n_wall, rng, *robot)
    np.testing.assert_allclose(got, _reference(ag, params, d_wall, n_wall, robot), rtol=1e-9, atol=1e-9)
    clipped = SocialForceParams(noise=0.0, max_accel=2.0)
    got = social_force(ag, clipped, d_wall, n_wall, rng, *robot)
    assert np.linalg.norm(got, axis=1).max() <= 2.0 + 1e-9
    np.testing.assert_allclose(got, _reference(ag, clipped, d_wall, n_wall, robot), rtol=1e-9, atol=1e-9)


def test_wall_guard_stops_the_next_move_short_of_the_wall():
    dt = 0.1
    vel = np.array([[-1.5, 0.0], [-0.2, 0.0], [1.0, 0.0]])  # wall on the left (normal +x)
    gap_plus_r = np.array([0.40, 0.40, 0.30])  # distance to the wall [m]
    radii = np.full(3, 0.25)
    normal = np.tile([1.0, 0.0], (3, 1))
    acc = np.array([[-2.0, 0.0], [0.0, 0.0], [-1.0, 0.0]])
    out = wall_guard(vel, acc, radii, gap_plus_r, normal, dt)
    gap_after_this_move = gap_plus_r - radii - np.maximum(-vel[:, 0], 0) * dt
    next_move = -(vel + out * dt)[:, 0] * dt
    assert np.all(next_move <= np.maximum(gap_after_this_move, 0) + 1e-12)
    np.testing.assert_array_equal(out[1:], acc[1:])  # slow or moving away: untouched
