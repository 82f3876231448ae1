"""What a TrajICL call costs in arithmetic, counted from the shapes the network actually ran at.

:class:`NetworkMeter` watches a :class:`~testbed.predict.trajicl.model.TrajICL` while a caller uses
it: forward hooks record every matrix product the network does with its shapes, so the count covers
exactly the tokens it ran (agents cut, last layers computing only the kept tokens, empty example
slots included as they are computed). Counted, 2 FLOPs per multiply-add:

- every linear layer (embedding, RCPE, the K heads, attention in/out projections, feed-forward):
  ``2 rows in out``; a transformer layer's fused QKV projection counts its query part on the
  ``n_out`` kept tokens and its key/value part on all ``L`` tokens;
- attention: ``Q K^T`` and ``softmax(.) V``, ``2 x 2 B n_out L D`` (dense over the keys, padding
  included, as SDPA computes it).

Not counted: LayerNorm, activations, softmax, additions (a few % of the products' FLOPs at these
widths). The meter also times the network's own entry points (``encode_query``,
``predict_from_features``, ``encode_examples``), so the time a call spends outside the network
(selection, batching, Python) is the call's time minus that.

:func:`matmul_limit_ms` measures this machine's throughput at the same product shapes (``F.linear``
and ``torch.bmm`` at the recorded shapes, on a given number of threads): the time the products alone
would take, i.e. how far the whole call is from the machine's limit for this work.
"""

from __future__ import annotations

import threading
import time
from collections import Counter
from contextlib import contextmanager

import numpy as np
import torch
import torch.nn.functional as F

from testbed.predict.trajicl.model import TransformerLayer

__all__ = ["NetworkMeter", "matmul_limit_ms"]

ENTRY_POINTS = ("encode_query", "predict_from_features", "encode_examples")


class NetworkMeter:
    """Counts FLOPs and product shapes of ``model`` and times its entry points while active.

    Use ``with meter.active(): ...``; then ``flops`` (total), ``shapes`` (a Counter of
    ``("linear", rows, in, out)`` and ``("bmm", batch, n, k, m)`` products) and ``network_s`` [s]:
    the wall time during which at least one thread was inside an entry point (parts of a batch
    predicted on several threads at once count once).
    """

    def __init__(self, model: torch.nn.Module):
        self.model = model
        self._lock = threading.Lock()
        self.reset()

    def reset(self) -> None:
        self.flops = 0
        self.shapes: Counter = Counter()
        self.network_s = 0.0
        self._inside, self._since = 0, 0.0

    def _linear(self, rows: int, d_in: int, d_out: int) -> None:
        if rows:
            with self._lock:
                self.flops += 2 * rows * d_in * d_out
                self.shapes[("linear", rows, d_in, d_out)] += 1

    def _bmm(self, batch: int, n: int, k: int, m: int) -> None:
        if batch and n and m:
            with self._lock:
                self.flops += 2 * batch * n * k * m
                self.shapes[("bmm", batch, n, k, m)] += 1

    @contextmanager
    def active(self):
        handles, patched = [], []
        qkv_modules = set()
        for module in self.model.modules():
            if isinstance(module, TransformerLayer):
                qkv_modules.add(id(module.qkv))
                handles.append(module.register_forward_pre_hook(self._layer_hook, with_kwargs=True))
        for module in self.model.modules():
            if hasattr(module, "in_features") and hasattr(module, "out_features") and id(module) not in qkv_modules:
                handles.append(module.register_forward_hook(self._linear_hook))
        for name in ENTRY_POINTS:
            fn = getattr(self.model, name)
            setattr(self.model, name, self._timed(fn))
            patched.append(name)
        try:
            yield self
        finally:
            for h in handles:
                h.remove()
            for name in patched:
                delattr(self.model, name)  # back to the class's method

    def _timed(self, fn):
        def run(*args, **kwargs):
            with self._lock:
                if self._inside == 0:
                    self._since = time.perf_counter()
                self._inside += 1
            try:
                return fn(*args, **kwargs)
            finally:
                with self._lock:
                    self._inside -= 1
                    if self._inside == 0:
                        self.network_s += time.perf_counter() - self._since
        return run

    def _linear_hook(self, module, inputs, output) -> None:
        x = inputs[0]
        self._linear(int(np.prod(x.shape[:-1])), int(module.in_features), int(module.out_features))

    def _layer_hook(self, layer, args, kwargs) -> None:
        x = args[0]
        n_out = kwargs.get("n_out", args[2] if len(args) > 2 else None)
        B, L, D = x.shape
        n_out = L if n_out is None else int(n_out)
        self._linear(B * n_out, D, D)  # queries of the kept tokens
        self._linear(B * L, D, 2 * D)  # keys and values of all tokens
        H = layer.n_heads
        self._bmm(B * H, n_out, D // H, L)  # Q K^T
        self._bmm(B * H, n_out, L, D // H)  # softmax(.) V


def matmul_limit_ms(shapes: Counter, threads: int, repeats: int = 5) -> float:
    """Time [ms] the products in ``shapes`` take on ``threads`` torch threads when run alone at
    their shapes (float32, each the median of ``repeats`` runs after one warm-up), summed with their
    counts."""
    old = torch.get_num_threads()
    torch.set_num_threads(int(threads))
    gen = torch.Generator().manual_seed(0)
    total = 0.0
    try:
        with torch.inference_mode():
            for key, count in shapes.items():
                if key[0] == "linear":
                    _, rows, d_in, d_out = key
                    x, w, b = (torch.randn(rows, d_in, generator=gen), torch.randn(d_out, d_in, generator=gen),
                               torch.randn(d_out, generator=gen))
                    fn = lambda: F.linear(x, w, b)  # noqa: E731
                else:
                    _, batch, n, k, m = key
                    a, c = torch.randn(batch, n, k, generator=gen), torch.randn(batch, k, m, generator=gen)
                    fn = lambda: torch.bmm(a, c)  # noqa: E731
                fn()
                times = []
                for _ in range(repeats):
                    t = time.perf_counter()
                    fn()
                    times.append(time.perf_counter() - t)
                total += count * float(np.median(times))
    finally:
        torch.set_num_threads(old)
    return 1e3 * total
