"""Predictors: the protocol, classical baselines, example selection and the example pool.

Choosing a predictor is a registry lookup: ``make_predictor("cvm_s", seed=1)``. TrajICL is
registered lazily (importing it pulls in torch): ``make_predictor("trajicl", ...)`` imports
``testbed.predict.trajicl.predictor.TrajICLPredictor``.
"""

from __future__ import annotations

import importlib
from typing import Callable

from testbed.predict.baselines import CVMS, ConstantVelocity, KnnSTES, RetrievalMix, Oracle
from testbed.predict.pool import ExamplePool
from testbed.predict.protocol import Predictor

__all__ = [
    "Predictor",
    "ConstantVelocity",
    "CVMS",
    "Oracle",
    "KnnSTES",
    "RetrievalMix",
    "ExamplePool",
    "PREDICTORS",
    "make_predictor",
    "register_predictor",
]

PREDICTORS: dict[str, Callable | str] = {
    "cv": ConstantVelocity,
    "cvm_s": CVMS,
    "oracle": Oracle,
    "knn_stes": KnnSTES,
    "mix": RetrievalMix,
    "trajicl": "testbed.predict.trajicl.predictor:TrajICLPredictor",  # lazy: imports torch
}
"""Name -> predictor class (or ``"module:attr"`` imported on first use)."""


def register_predictor(name: str, factory: Callable | str) -> None:
    """Add a predictor under ``name``: a callable returning a Predictor, or ``"module:attr"``."""
    PREDICTORS[name] = factory


def make_predictor(name: str, **kwargs) -> Predictor:
    """Build the predictor registered under ``name`` with keyword arguments ``kwargs``."""
    from testbed.errors import UserError

    try:
        factory = PREDICTORS[name]
    except KeyError:
        raise UserError(f"unknown predictor {name!r}; known: {', '.join(sorted(PREDICTORS))}") from None
    if isinstance(factory, str):
        module, attr = factory.split(":")
        factory = getattr(importlib.import_module(module), attr)
    return factory(**kwargs)
