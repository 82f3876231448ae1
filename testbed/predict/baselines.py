"""Classical predictors behind the :class:`~testbed.predict.protocol.Predictor` protocol.

All work in the world frame, batched over N pedestrians: ``predict(past (N, T_OBS, 2), mask (N,
T_OBS)) -> (N, K, T_PRED, 2)`` [m]. Masks are honoured: the "last position" is the latest observed
step (extrapolated to the present when that is not step T_OBS-1); a pedestrian with one observed step
gets zero velocity; one with no observed step gets all-zero predictions.

- :class:`ConstantVelocity` (K=1): velocity = displacement between the latest observed step and the
  observed step ``n_vel`` steps before it (or the earliest observed one within that span), divided by
  their step gap; ``n_vel=1`` (default) is the last observed step.
- :class:`CVMS` (K=20): the constant-velocity model with sampled heading (Schöller et al., "What the
  constant velocity model can teach us about pedestrian motion prediction", RA-L 2020): each mode
  rotates the CV velocity by an angle ~ N(0, sigma^2); sigma = 25 deg by default (our choice in the
  range that paper explores); seeded.
- :class:`Oracle`: the true future, from a callback or a setter; K copies.
- :class:`KnnSTES`: the futures of the K pool examples ranked most similar by STES, as displacements
  from their own last observed position, added to the target's; CVM-S fills slots the pool cannot.
- :class:`RetrievalMix`: ``n_cv`` CVM-S samples + the ``K - n_cv`` most similar examples.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from testbed import K_MODES, T_OBS, T_PRED
from testbed.data.windows import WindowSet
from testbed.predict.pool import ExamplePool
from testbed.predict.protocol import check_inputs

__all__ = ["ConstantVelocity", "CVMS", "Oracle", "KnnSTES", "RetrievalMix", "last_state", "fill_past"]


def last_state(past: np.ndarray, mask: np.ndarray, n_vel: int = 1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Latest observed state of each pedestrian.

    past ``(N, T, 2)`` [m], mask ``(N, T)``. Returns (position at step T-1 ``(N, 2)`` [m],
    velocity ``(N, 2)`` [m/step], observed ``(N,)`` bool any step observed). The velocity is
    (x_l - x_e) / (l - e) with l the latest observed step and e the earliest observed step in
    [l - n_vel, l - 1] (0 when none); the position is extrapolated from step l to step T-1.
    """
    if n_vel < 1:
        raise ValueError(f"last_state: n_vel={n_vel} must be >= 1")
    N, T = mask.shape
    observed = mask.any(1)
    steps = np.arange(T)
    last = np.where(observed, T - 1 - np.argmax(mask[:, ::-1], axis=1), 0)
    window = mask & (steps[None] >= (last - n_vel)[:, None]) & (steps[None] < last[:, None])
    has_prev = window.any(1)
    early = np.where(has_prev, np.argmax(window, axis=1), last)
    rows = np.arange(N)
    gap = np.maximum(last - early, 1)[:, None]
    vel = np.where(has_prev[:, None], (past[rows, last] - past[rows, early]) / gap, 0.0)
    pos = past[rows, last] + vel * (T - 1 - last)[:, None]
    return np.where(observed[:, None], pos, 0.0), np.where(observed[:, None], vel, 0.0), observed


def fill_past(past: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Past ``(N, T, 2)`` with unobserved steps filled by constant-velocity extrapolation from the
    observed ones (backwards before the first, forwards after the last, linear between); rows with
    no observation stay 0."""
    N, T = mask.shape
    out = past.copy()
    steps = np.arange(T, dtype=np.float64)
    for i in np.nonzero(~mask.all(1) & mask.any(1))[0]:
        obs = np.nonzero(mask[i])[0]
        if len(obs) == 1:
            out[i] = past[i, obs[0]]
            continue
        for d in range(2):
            y = np.interp(steps, obs, past[i, obs, d])
            v0 = (past[i, obs[1], d] - past[i, obs[0], d]) / (obs[1] - obs[0])
            v1 = (past[i, obs[-1], d] - past[i, obs[-2], d]) / (obs[-1] - obs[-2])
            y = np.where(steps < obs[0], past[i, obs[0], d] + v0 * (steps - obs[0]), y)
            y = np.where(steps > obs[-1], past[i, obs[-1], d] + v1 * (steps - obs[-1]), y)
            out[i, :, d] = y
    return out


class ConstantVelocity:
    """K=1 constant-velocity extrapolation; see the module docstring for the velocity estimate."""

    def __init__(self, n_vel: int = 1, t_obs: int = T_OBS, t_pred: int = T_PRED):
        self.k, self.n_vel, self.t_obs, self.t_pred = 1, n_vel, t_obs, t_pred

    def predict(self, past: np.ndarray, mask: np.ndarray) -> np.ndarray:
        past, mask = check_inputs(past, mask, self.t_obs)
        pos, vel, observed = last_state(past, mask, self.n_vel)
        h = np.arange(1, self.t_pred + 1)[None, :, None]
        out = pos[:, None] + vel[:, None] * h
        return np.where(observed[:, None, None], out, 0.0)[:, None]

    def observe(self, windows: WindowSet) -> None:
        pass

    def reset(self) -> None:
        pass


class CVMS:
    """CVM-S: K constant-velocity futures with Gaussian heading noise (sigma [deg]), seeded."""

    def __init__(self, k: int = K_MODES, sigma_deg: float = 25.0, n_vel: int = 1, seed: int = 0,
                 t_obs: int = T_OBS, t_pred: int = T_PRED):
        if k < 1 or sigma_deg < 0:
            raise ValueError(f"CVMS: need k >= 1 and sigma_deg >= 0 (got {k}, {sigma_deg})")
        self.k, self.sigma_deg, self.n_vel, self.seed = k, sigma_deg, n_vel, seed
        self.t_obs, self.t_pred = t_obs, t_pred
        self.rng = np.random.default_rng(seed)

    def sample(self, past: np.ndarray, mask: np.ndarray, k: int) -> np.ndarray:
        """``k`` heading-perturbed CV futures ``(N, k, T_PRED, 2)`` world [m] (draws from the rng)."""
        pos, vel, observed = last_state(past, mask, self.n_vel)
        ang = np.deg2rad(self.sigma_deg) * self.rng.standard_normal((len(pos), k))
        c, s = np.cos(ang), np.sin(ang)
        v = np.stack([c * vel[:, None, 0] - s * vel[:, None, 1], s * vel[:, None, 0] + c * vel[:, None, 1]], -1)
        h = np.arange(1, self.t_pred + 1)[None, None, :, None]
        out = pos[:, None, None] + v[:, :, None] * h
        return np.where(observed[:, None, None, None], out, 0.0)

    def predict(self, past: np.ndarray, mask: np.ndarray) -> np.ndarray:
        past, mask = check_inputs(past, mask, self.t_obs)
        return self.sample(past, mask, self.k)

    def observe(self, windows: WindowSet) -> None:
        pass

    def reset(self) -> None:
        self.rng = np.random.default_rng(self.seed)


class Oracle:
    """Returns the true future K times.

    future_fn(past, mask) -> ``(N, T_PRED, 2)`` world [m] (e.g. a simulator look-ahead), or call
    :meth:`set_future` before each ``predict``. Without either, ``predict`` raises RuntimeError.
    """

    def __init__(self, future_fn: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None,
                 k: int = K_MODES, t_obs: int = T_OBS, t_pred: int = T_PRED):
        self.k, self.future_fn, self.t_obs, self.t_pred = k, future_fn, t_obs, t_pred
        self._future: np.ndarray | None = None

    def set_future(self, future: np.ndarray) -> None:
        """The true futures ``(N, T_PRED, 2)`` [m] of the pedestrians of the next ``predict`` call."""
        self._future = np.asarray(future, dtype=np.float64)

    def predict(self, past: np.ndarray, mask: np.ndarray) -> np.ndarray:
        past, mask = check_inputs(past, mask, self.t_obs)
        fut = self.future_fn(past, mask) if self.future_fn is not None else self._future
        if fut is None:
            raise RuntimeError("Oracle.predict: no future given (pass future_fn or call set_future)")
        fut = np.asarray(fut, dtype=np.float64)
        if fut.shape != (len(past), self.t_pred, 2):
            raise ValueError(f"Oracle.predict: future has shape {fut.shape}, expected {(len(past), self.t_pred, 2)}")
        return np.repeat(fut[:, None], self.k, axis=1)

    def observe(self, windows: WindowSet) -> None:
        pass

    def reset(self) -> None:
        self._future = None


class KnnSTES:
    """Nearest-example predictor: the ``n_examples`` most STES-similar pool windows' futures.

    Each example's future is taken relative to its own last observed position and added to the
    target's (optionally rotated so the example's last heading matches the target's,
    ``align_heading``). Missing steps of a target's past are filled by :func:`fill_past` for the
    similarity. Slots the pool cannot fill (small pool) and pedestrians with fewer than
    ``min_observed`` observed steps get CVM-S samples. Modes are ordered most similar first.
    """

    def __init__(self, k: int = K_MODES, n_examples: int | None = None, pool: ExamplePool | None = None,
                 align_heading: bool = False, min_observed: int = 2, sigma_deg: float = 25.0, seed: int = 0,
                 t_obs: int = T_OBS, t_pred: int = T_PRED):
        self.k = k
        self.n_examples = k if n_examples is None else n_examples
        if not 0 <= self.n_examples <= k:
            raise ValueError(f"KnnSTES: n_examples={self.n_examples} must lie in [0, k={k}]")
        self.pool = pool if pool is not None else ExamplePool(t_obs=t_obs, t_pred=t_pred)
        self.align_heading, self.min_observed = align_heading, min_observed
        self.t_obs, self.t_pred = t_obs, t_pred
        self.cvms = CVMS(k=k, sigma_deg=sigma_deg, seed=seed, t_obs=t_obs, t_pred=t_pred)

    def observe(self, windows: WindowSet) -> None:
        self.pool.add(windows)

    def reset(self) -> None:
        self.pool.reset()
        self.cvms.reset()

    def examples(self, past: np.ndarray, mask: np.ndarray, m: int) -> tuple[np.ndarray, np.ndarray]:
        """(futures ``(N, m, T_PRED, 2)`` world [m] placed at each target, valid ``(N, m)`` bool), most
        similar first."""
        N = len(past)
        out = np.zeros((N, m, self.t_pred, 2))
        valid = np.zeros((N, m), bool)
        ok = mask.sum(1) >= self.min_observed
        if m == 0 or len(self.pool) == 0 or not ok.any():
            return out, valid
        rows = np.nonzero(ok)[0]
        filled = fill_past(past[rows], mask[rows])
        idx = self.pool.stes_index().select(filled, m)[:, ::-1]  # most similar first
        pool_past, pool_fut = self.pool.past.astype(np.float64), self.pool.future.astype(np.float64)
        disp = pool_fut[idx] - pool_past[idx, -1][:, :, None]  # (n, j, T_PRED, 2)
        if self.align_heading:
            ex_v = pool_past[idx, -1] - pool_past[idx, -2]  # (n, j, 2)
            q_v = filled[:, -1] - filled[:, -2]
            ang = np.arctan2(q_v[:, None, 1], q_v[:, None, 0]) - np.arctan2(ex_v[..., 1], ex_v[..., 0])
            still = (np.linalg.norm(ex_v, axis=-1) < 1e-6) | (np.linalg.norm(q_v, axis=-1) < 1e-6)[:, None]
            ang = np.where(still, 0.0, ang)
            c, s = np.cos(ang)[..., None], np.sin(ang)[..., None]
            disp = np.stack([c * disp[..., 0] - s * disp[..., 1], s * disp[..., 0] + c * disp[..., 1]], -1)
        pos, _, _ = last_state(past[rows], mask[rows])
        j = idx.shape[1]
        out[rows, :j] = pos[:, None, None] + disp
        valid[rows, :j] = True
        return out, valid

    def predict(self, past: np.ndarray, mask: np.ndarray) -> np.ndarray:
        past, mask = check_inputs(past, mask, self.t_obs)
        ex, valid = self.examples(past, mask, self.n_examples)
        cv = self.cvms.sample(past, mask, self.k)
        out = cv.copy()
        out[:, : self.n_examples] = np.where(valid[..., None, None], ex, cv[:, : self.n_examples])
        return out


class RetrievalMix(KnnSTES):
    """``n_cv`` CVM-S samples and ``k - n_cv`` most similar examples (default 10 + 10)."""

    def __init__(self, k: int = K_MODES, n_cv: int = 10, **kw):
        if not 0 <= n_cv <= k:
            raise ValueError(f"RetrievalMix: n_cv={n_cv} must lie in [0, k={k}]")
        super().__init__(k=k, n_examples=k - n_cv, **kw)
