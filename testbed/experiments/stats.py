"""Statistics of the prediction protocol: per-identity means, bootstrap intervals, paired differences.

A query window belongs to one identity (a pedestrian of one scene); a person followed for many
windows would otherwise weigh as much as many people. Every summary therefore gives

- the per-window mean (each query window counts once), and
- the per-identity mean (each identity's windows averaged first, then identities averaged) with a
  95% percentile bootstrap interval over identities (identities resampled with replacement).

Two predictors scored on the same queries are compared by the paired per-identity difference
(A minus B, per identity, then averaged) and its bootstrap interval; when the interval holds 0 the
two are a ``tie`` at that level. Bootstrap draws are seeded (same inputs, same intervals).
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np

__all__ = ["identity_means", "bootstrap_ci", "summarise_errors", "paired_difference", "sha256_file",
           "N_BOOT", "PROTOCOL"]

N_BOOT = 2000
PROTOCOL = {
    "split": "identities (every track with an observation) sorted by first appearance, ties by id; the "
             "earliest 80% are the example pool, the windows of the latest 20% are the queries",
    "causal": "before the queries whose present is t the predictors observe the pool windows that ended by t",
    "examples": "an example is the agents' pasts plus the primary's future (neighbours' futures masked)",
    "metrics": "minADE_K / minFDE_K [m] over K modes; per-window mean and per-identity mean with a 95% "
               "percentile bootstrap interval over identities (2000 draws, seed 0)",
    "stochastic": "CVM-S, kNN-STES, mix and random examples: per-query errors averaged over the listed seeds",
    "paired": "A minus B per identity, averaged, 95% bootstrap interval over identities; 'tie' when it holds 0",
}
"""What a results JSON's numbers mean (written into every one)."""


def identity_means(values: np.ndarray, ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(unique identities, mean of ``values`` per identity) for per-query ``values`` ``(Q,)``."""
    ids = np.asarray(ids)
    uniq, inv = np.unique(ids, return_inverse=True, axis=0) if ids.ndim > 1 else np.unique(ids, return_inverse=True)
    inv = inv.ravel()
    sums = np.bincount(inv, weights=np.asarray(values, np.float64), minlength=len(uniq))
    return uniq, sums / np.bincount(inv, minlength=len(uniq))


def bootstrap_ci(per_identity: np.ndarray, n_boot: int = N_BOOT, seed: int = 0, level: float = 0.95) -> tuple[float, float]:
    """Percentile bootstrap interval of the mean of ``per_identity`` (resampling its entries)."""
    x = np.asarray(per_identity, np.float64)
    if len(x) == 0:
        return float("nan"), float("nan")
    rng = np.random.default_rng(seed)
    means = x[rng.integers(0, len(x), (n_boot, len(x)))].mean(axis=1)
    lo, hi = np.quantile(means, [(1 - level) / 2, 1 - (1 - level) / 2])
    return float(lo), float(hi)


def summarise_errors(values: np.ndarray, ids: np.ndarray, seed: int = 0) -> dict:
    """Per-window mean, per-identity mean and its 95% bootstrap interval, counts."""
    values = np.asarray(values, np.float64)
    if len(values) == 0:
        return {"per_window": float("nan"), "per_identity": float("nan"), "ci95": [float("nan")] * 2,
                "n_windows": 0, "n_identities": 0}
    _, per_id = identity_means(values, ids)
    return {"per_window": float(values.mean()), "per_identity": float(per_id.mean()),
            "ci95": list(bootstrap_ci(per_id, seed=seed)), "n_windows": int(len(values)),
            "n_identities": int(len(per_id))}


def paired_difference(a: np.ndarray, b: np.ndarray, ids: np.ndarray, seed: int = 0) -> dict:
    """A minus B on the same queries: per-window mean difference, per-identity mean difference with
    its 95% bootstrap interval, relative difference of the per-identity means, and the verdict
    (``"A lower"``, ``"B lower"`` or ``"tie"``)."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    if a.shape != b.shape:
        raise ValueError(f"paired_difference: {a.shape} and {b.shape} are not the same queries")
    out = summarise_errors(a - b, ids, seed=seed)
    _, ia = identity_means(a, ids)
    _, ib = identity_means(b, ids)
    lo, hi = out["ci95"]
    out["relative"] = float(ia.mean() / ib.mean() - 1) if len(ib) and ib.mean() else float("nan")
    out["verdict"] = "A lower" if hi < 0 else ("B lower" if lo > 0 else "tie")
    return out


def sha256_file(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()
