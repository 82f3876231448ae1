"""Social force steering: the accelerations pedestrians give themselves.

Model (Helbing & Molnar 1995, Phys. Rev. E 51, 4282; exponential pedestrian and wall terms as in
Helbing, Farkas & Vicsek 2000, Nature 407, 487), all per unit mass [m/s^2]:

- goal: ``(v0 * e - v) / tau``, e the routing direction, v0 the preferred speed, tau the relaxation time;
- pedestrian j on i: ``A exp(min(r_i + r_j - b_ij, 0) / B) n_ij * (lam + (1 - lam)(1 + cos phi_ij) / 2)``,
  n_ij the unit vector from j to i and phi_ij the angle between i's heading and the direction to j
  (people react less to those behind them); b_ij is the distance d_ij, or with ``anticipation``
  the velocity-dependent ellipse of the "elliptical specification II" (Johansson, Helbing & Shukla
  2007, Adv. Complex Syst. 10, 271), so people react earlier to those they approach;
- wall: ``A_w exp(min(r_i - d_iw, 0) / B_w) n_iw``, d_iw the distance to the nearest obstacle surface;
  within ``B_w`` of a wall, the part of the pedestrian and evasion terms pointing into it is dropped
  (a modelling choice of ours: people brace against being pushed into walls);
- group cohesion (Moussaid et al. 2010, PLoS ONE 5, e10047, simplified): attraction ``k_g (c - x)``
  to the group's centroid c once farther than ``group_spread`` from it;
- evasion: oncoming pairs each get a sideways push to their right, ``evasion`` times their repulsion
  (and so does a pedestrian with the robot ahead)
  (a keep-right convention, in the spirit of the "pass on the right" bias observed by Moussaid et
  al. 2009, Proc. R. Soc. B 276, 2755);
- a small Gaussian fluctuation that breaks symmetric deadlocks (Helbing's "fluctuation term").

Left out: the body compression and sliding-friction forces of the 2000 model (the pymunk contact
solver resolves contacts instead), explicit time-to-collision prediction (Zanlungo, Karamouzas), the
attraction to other people or objects of the 1995 model, gaze-based group formation,
speed-dependent personal space, and a speed limit (the goal term's relaxation bounds speed).
The repulsions saturate at contact (overlap is the contact solver's job) and the total is clipped
to ``max_accel``, so the explicit 0.1 s substeps stay stable.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree


__all__ = ["SocialForceParams", "Agents", "social_force", "interaction_force", "goal_force", "clip_norm",
           "neighbour_pairs", "wall_guard"]


@dataclass(frozen=True)
class SocialForceParams:
    """Parameters of the social force model, per unit mass.

    ped_strength: A, repulsion at contact [m/s^2]; larger spreads people out and slows dense crowds.
    ped_range: B, decay length of pedestrian repulsion [m].
    anisotropy: lambda in [0, 1], weight of people behind (1: isotropic).
    wall_strength: A_w, wall repulsion at contact [m/s^2].
    wall_range: B_w, decay length of wall repulsion [m].
    cutoff: neighbours farther than this (centre distance) are ignored [m].
    wall_cutoff: obstacles farther than this from a centre are ignored [m].
    group_strength: k_g, group cohesion gain [1/s^2].
    group_spread: distance from the group centroid [m] beyond which cohesion acts.
    noise: standard deviation of the fluctuation [m/s^2].
    evasion: sideways push of oncoming pairs, as a fraction of their repulsion; both step to their
        right (a keep-right convention), which seeds lane formation and dissolves head-on deadlocks.
    anticipation: time step Delta t [s] of the elliptical specification II: repulsion acts on the
        semi-minor axis of an ellipse stretched by the relative velocity times this, so people react
        earlier to what approaches them (0: circular, distance-only repulsion).
    max_accel: the total steering acceleration is clipped to this norm [m/s^2]; keeps the explicit
        integration at 0.1 s substeps stable (contacts are the physics engine's job, not this one's).
    """

    ped_strength: float = 5.0
    ped_range: float = 0.15
    anisotropy: float = 0.3
    wall_strength: float = 6.0
    wall_range: float = 0.15
    cutoff: float = 2.0
    wall_cutoff: float = 1.0
    group_strength: float = 1.0
    group_spread: float = 0.7
    noise: float = 0.1
    evasion: float = 1.5
    anticipation: float = 0.5
    max_accel: float = 8.0

    def __post_init__(self) -> None:
        for name in ("ped_range", "wall_range", "cutoff", "wall_cutoff", "max_accel"):
            if not getattr(self, name) > 0:
                raise ValueError(f"SocialForceParams.{name} must be > 0 [m], got {getattr(self, name)}")
        for name in ("ped_strength", "wall_strength", "group_strength", "group_spread", "noise", "evasion", "anticipation"):
            if getattr(self, name) < 0:
                raise ValueError(f"SocialForceParams.{name} must be >= 0, got {getattr(self, name)}")
        if not 0.0 <= self.anisotropy <= 1.0:
            raise ValueError(f"SocialForceParams.anisotropy must be in [0, 1], got {self.anisotropy}")


@dataclass
class Agents:
    """What steering needs about the pedestrians, by slot (N of them).

    positions, velocities: ``(N, 2)`` [m], [m/s]; radii ``(N,)`` [m]; direction ``(N, 2)`` unit
    routing direction; speed ``(N,)`` preferred speed now [m/s] (0 while standing);
    tau ``(N,)`` relaxation time [s]; group ``(N,)`` int, -1 for people walking alone.
    """

    positions: np.ndarray
    velocities: np.ndarray
    radii: np.ndarray
    direction: np.ndarray
    speed: np.ndarray
    tau: np.ndarray
    group: np.ndarray


def neighbour_pairs(positions: np.ndarray, radius: float) -> np.ndarray:
    """All pairs ``(K, 2)`` int, i < j, of ``positions`` ``(N, 2)`` [m] closer than ``radius`` [m]."""
    if len(positions) < 2:
        return np.zeros((0, 2), np.int64)
    return cKDTree(positions).query_pairs(radius, output_type="ndarray")


def interaction_force(
    agents: Agents,
    params: SocialForceParams,
    wall_distance: np.ndarray,
    wall_normal: np.ndarray,
    rng: np.random.Generator,
    others_positions: np.ndarray | None = None,
    others_radii: np.ndarray | None = None,
    others_velocities: np.ndarray | None = None,
    pairs: np.ndarray | None = None,
) -> np.ndarray:
    """Everything but the goal term: pedestrian, robot, wall, group and fluctuation accelerations,
    ``(N, 2)`` [m/s^2], not clipped (see :func:`social_force` for the sum).

    wall_distance ``(N,)`` [m], wall_normal ``(N, 2)``: :meth:`ObstacleField.clearance` of the positions.
    others_positions ``(M, 2)`` [m], others_radii ``(M,)`` [m], others_velocities ``(M, 2)`` [m/s]
    (zero if omitted): extra discs the pedestrians avoid (a visible robot) but that get no force.
    pairs ``(K, 2)``: candidate neighbour pairs (i < j) over pedestrians then others, e.g. from
    :func:`neighbour_pairs` with a radius a bit above ``cutoff``, reused over several substeps;
    computed here when omitted. Pairs farther apart than ``cutoff`` are ignored.
    """
    p = params
    x, v, r = agents.positions, agents.velocities, agents.radii
    n = len(x)
    if n == 0:
        return np.zeros((0, 2))
    acc = np.zeros((n, 2))

    speed_now = np.sqrt(np.einsum("ij,ij->i", v, v))[:, None]
    heading = np.where(speed_now > 0.1, v / np.maximum(speed_now, 1e-12), agents.direction)

    m = 0 if others_positions is None else len(others_positions)
    # Packed per-disc state, gathered once per pair side: x, y, vx, vy, hx, hy, r.
    state = np.empty((n + m, 7))
    state[:n, 0:2], state[:n, 2:4], state[:n, 4:6], state[:n, 6] = x, v, heading, r
    if m:
        state[n:, 0:2] = np.asarray(others_positions, float).reshape(-1, 2)
        state[n:, 2:4] = 0.0 if others_velocities is None else np.asarray(others_velocities, float).reshape(-1, 2)
        state[n:, 4:6] = 0.0  # the robot has no heading: it never "sees" anyone
        state[n:, 6] = np.asarray(others_radii, float).reshape(-1)
    if pairs is None:
        pairs = neighbour_pairs(state[:, 0:2], p.cutoff)
    if len(pairs):
        i, j = pairs[:, 0], pairs[:, 1]  # i < j, so i is always a pedestrian
        si, sj = state[i], state[j]
        dx, dy = si[:, 0] - sj[:, 0], si[:, 1] - sj[:, 1]
        dist = np.sqrt(dx * dx + dy * dy)
        inv = 1.0 / np.maximum(dist, 1e-9)
        nx, ny = dx * inv, dy * inv  # unit vector from j to i
        if p.anticipation > 0:
            # Elliptical specification II: the semi-minor axis b of the ellipse through x_i with foci
            # x_j and x_j + y, y = (v_j - v_i) * anticipation, replaces the distance.
            yx = (sj[:, 2] - si[:, 2]) * p.anticipation
            yy = (sj[:, 3] - si[:, 3]) * p.anticipation
            ex, ey = dx - yx, dy - yy
            span = dist + np.sqrt(ex * ex + ey * ey)
            eff = 0.5 * np.sqrt(np.maximum(span * span - (yx * yx + yy * yy), 0.0))
        else:
            eff = dist
        mag = p.ped_strength * np.exp(np.minimum(si[:, 6] + sj[:, 6] - eff, 0.0) * (1.0 / p.ped_range))
        mag *= dist <= p.cutoff
        hxi, hyi, hxj, hyj = si[:, 4], si[:, 5], sj[:, 4], sj[:, 5]
        cos_i = -(hxi * nx + hyi * ny)  # j ahead of i: cos_i > 0
        cos_j = hxj * nx + hyj * ny  # i ahead of j: cos_j > 0 (0 for the robot)
        lam = p.anisotropy
        half = 0.5 * (1 - lam)
        wi = mag * (lam + half + half * cos_i)
        wj = mag * (lam + half + half * cos_j)
        fix, fiy, fjx, fjy = wi * nx, wi * ny, wj * nx, wj * ny
        if p.evasion > 0:
            # Oncoming pedestrians (headings opposed, each ahead of the other) both step to their
            # right; a pedestrian with the robot ahead steps right around it.
            oncoming = np.maximum(-(hxi * hxj + hyi * hyj), 0.0) * ((cos_i > 0) & (cos_j > 0))
            if m:
                oncoming = np.where(j >= n, np.maximum(cos_i, 0.0) ** 2, oncoming)
            side = p.evasion * mag * oncoming
            fix += side * hyi
            fiy -= side * hxi
            fjx -= side * hyj
            fjy += side * hxj
        total = n + m
        acc[:, 0] += (np.bincount(i, fix, minlength=total) - np.bincount(j, fjx, minlength=total))[:n]
        acc[:, 1] += (np.bincount(i, fiy, minlength=total) - np.bincount(j, fjy, minlength=total))[:n]

    # People do not let others' repulsion or their own evasion push them into a wall: within
    # ``wall_range`` of one, the part of the interaction pointing into it is dropped.
    touching = np.flatnonzero(wall_distance - r < p.wall_range)
    if touching.size:
        into = np.einsum("ij,ij->i", acc[touching], wall_normal[touching])
        acc[touching] -= np.minimum(into, 0.0)[:, None] * wall_normal[touching]
    near = wall_distance < p.wall_cutoff
    if near.any():
        mag_w = p.wall_strength * np.exp(np.minimum(r[near] - wall_distance[near], 0.0) / p.wall_range)
        acc[near] += mag_w[:, None] * wall_normal[near]

    in_group = agents.group >= 0
    if p.group_strength > 0 and in_group.any():
        g = agents.group[in_group]
        labels, inv, counts = np.unique(g, return_inverse=True, return_counts=True)
        xg = x[in_group]
        cx = np.bincount(inv, xg[:, 0]) / counts
        cy = np.bincount(inv, xg[:, 1]) / counts
        to_c = np.stack([cx[inv], cy[inv]], axis=1) - xg
        dist_c = np.linalg.norm(to_c, axis=1)
        pull = (counts[inv] > 1) & (dist_c > p.group_spread)
        scale = np.where(pull, p.group_strength * (dist_c - p.group_spread) / np.maximum(dist_c, 1e-9), 0.0)
        acc[in_group] += scale[:, None] * to_c

    if p.noise > 0:
        acc += rng.normal(0.0, p.noise, size=acc.shape)
    return acc


def goal_force(agents: Agents) -> np.ndarray:
    """Relaxation towards the preferred velocity, ``(v0 e - v) / tau``, ``(N, 2)`` [m/s^2]."""
    return (agents.speed[:, None] * agents.direction - agents.velocities) / agents.tau[:, None]


def clip_norm(acc: np.ndarray, max_norm: float) -> np.ndarray:
    """``acc`` ``(N, 2)`` with each row's norm clipped to ``max_norm`` (in place, returned)."""
    norm = np.sqrt(np.einsum("ij,ij->i", acc, acc))
    over = norm > max_norm
    if over.any():
        acc[over] *= (max_norm / norm[over])[:, None]
    return acc


def social_force(
    agents: Agents,
    params: SocialForceParams,
    wall_distance: np.ndarray,
    wall_normal: np.ndarray,
    rng: np.random.Generator,
    others_positions: np.ndarray | None = None,
    others_radii: np.ndarray | None = None,
    others_velocities: np.ndarray | None = None,
    pairs: np.ndarray | None = None,
) -> np.ndarray:
    """Steering acceleration of every pedestrian, ``(N, 2)`` [m/s^2]: goal term plus
    :func:`interaction_force` (same arguments), clipped to ``params.max_accel``."""
    if len(agents.positions) == 0:
        return np.zeros((0, 2))
    inter = interaction_force(agents, params, wall_distance, wall_normal, rng, others_positions,
                              others_radii, others_velocities, pairs)
    return clip_norm(goal_force(agents) + inter, params.max_accel)


def wall_guard(velocities: np.ndarray, acc: np.ndarray, radii: np.ndarray, wall_distance: np.ndarray,
               wall_normal: np.ndarray, dt: float, margin: float = 0.005) -> np.ndarray:
    """Add the acceleration that keeps each body from running into its nearest obstacle.

    The physics engine detects contacts only once shapes overlap, so a body walking or pushed at
    1.3 m/s into a wall would sink up to 13 cm into it during one 0.1 s substep before the solver
    pushes it back. Chipmunk moves bodies with their current velocity first and then applies the
    forces to the velocity, so this substep's move is fixed; the guard limits the velocity after
    the substep so that the next move towards the wall closes at most the gap that will remain
    minus ``margin`` [m]. Arrays ``(N, 2)`` / ``(N,)``; returns the corrected ``acc``.
    """
    toward_now = -np.einsum("ij,ij->i", velocities, wall_normal)
    gap_next = wall_distance - radii - np.maximum(toward_now, 0.0) * dt
    v_pred = velocities + acc * dt
    toward = -np.einsum("ij,ij->i", v_pred, wall_normal)
    allowed = np.maximum(gap_next - margin, 0.0) / dt
    excess = toward - allowed
    hit = excess > 0
    if hit.any():
        acc = acc.copy()
        acc[hit] += (excess[hit] / dt)[:, None] * wall_normal[hit]
    return acc
