"""Transformer layers with boolean key-padding masks, safe for sequences with no valid key.

The masks here are always boolean (True = valid token), never additive float masks (the release
passed a float mask, which PyTorch adds to the attention logits instead of masking). A sequence whose
keys are all padding would give NaN in softmax; such rows attend to every key instead (their output
is meaningless but finite) and the callers discard them.

A layer may compute outputs for only the first ``n_out`` tokens while attending to all of them:
the last layer of a stack whose caller keeps only some tokens need not compute the others.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from testbed.predict.trajicl.config import TrajICLConfig

__all__ = ["TransformerLayer", "TransformerStack"]


def _activation(name: str, inplace: bool = False):
    if name == "leaky_relu":
        return F.leaky_relu_ if inplace else F.leaky_relu
    if name == "relu":
        return F.relu_ if inplace else F.relu
    return (lambda x: x.copy_(F.gelu(x))) if inplace else F.gelu


class TransformerLayer(nn.Module):
    """Self-attention + feed-forward block (pre- or post-norm), batch first.

    forward(x ``(B, L, D)``, valid ``(B, L)`` bool or None, n_out) -> ``(B, n_out, D)``: outputs for
    the first ``n_out`` tokens (all L by default), each attending to every valid token.
    """

    def __init__(self, config: TrajICLConfig) -> None:
        super().__init__()
        d = config.d_model
        self.n_heads = config.n_heads
        self.norm_first = config.norm_first
        self.dropout = config.dropout
        self.qkv = nn.Linear(d, 3 * d)
        self.out = nn.Linear(d, d)
        self.ffn_in = nn.Linear(d, config.d_ffn)
        self.ffn_out = nn.Linear(config.d_ffn, d)
        self.norm_attn = nn.LayerNorm(d)
        self.norm_ffn = nn.LayerNorm(d)
        self.act = _activation(config.activation)
        self.act_ = _activation(config.activation, inplace=True)

    def _attention(self, x: torch.Tensor, valid: torch.Tensor | None, n_out: int) -> torch.Tensor:
        B, L, D = x.shape
        H = self.n_heads
        weight = getattr(self.qkv, "weight", None)
        if isinstance(weight, torch.Tensor) and n_out < L:  # project queries of the kept tokens only
            w_q, w_kv = weight.split([D, 2 * D])
            b_q, b_kv = self.qkv.bias.split([D, 2 * D])
            q = F.linear(x[:, :n_out], w_q, b_q)  # (B, Lq, D)
            kv = F.linear(x, w_kv, b_kv)  # (B, L, 2D)
        else:  # one product (also the path of a quantised self.qkv, which has no weight tensor)
            qkv = self.qkv(x)
            q, kv = qkv[:, :n_out, :D], qkv[:, :, D:]
        q = q.reshape(B, n_out, H, D // H).transpose(1, 2)  # (B, H, Lq, D/H)
        k, v = kv.reshape(B, L, 2, H, D // H).permute(2, 0, 3, 1, 4)  # (B, H, L, D/H) each
        mask = None if valid is None else valid[:, None, None, :]  # (B, 1, 1, L), True = attend
        p = self.dropout if self.training else 0.0
        y = F.scaled_dot_product_attention(q, k, v, attn_mask=mask, dropout_p=p)  # (B, H, Lq, D/H)
        return self.out(y.transpose(1, 2).reshape(B, n_out, D))

    def _ffn(self, x: torch.Tensor) -> torch.Tensor:
        if not torch.is_grad_enabled():  # inference: the activation in place (one buffer fewer)
            return self.ffn_out(self.act_(self.ffn_in(x)))
        return self.ffn_out(F.dropout(self.act(self.ffn_in(x)), self.dropout, self.training))

    def forward(self, x: torch.Tensor, valid: torch.Tensor | None = None, n_out: int | None = None) -> torch.Tensor:
        n_out = x.shape[1] if n_out is None else n_out
        if not torch.is_grad_enabled() and not self.training:  # inference: residual sums in place (same bits)
            if self.norm_first:
                h = self._attention(self.norm_attn(x), valid, n_out)
                h += x[:, :n_out]
                out = self._ffn(self.norm_ffn(h))
                out += h
                return out
            h = self._attention(x, valid, n_out)
            h += x[:, :n_out]
            h = self.norm_attn(h)
            out = self._ffn(h)
            out += h
            return self.norm_ffn(out)
        drop = lambda y: F.dropout(y, self.dropout, self.training)  # noqa: E731
        if self.norm_first:
            h = x[:, :n_out] + drop(self._attention(self.norm_attn(x), valid, n_out))
            return h + drop(self._ffn(self.norm_ffn(h)))
        h = self.norm_attn(x[:, :n_out] + drop(self._attention(x, valid, n_out)))
        return self.norm_ffn(h + drop(self._ffn(h)))


class TransformerStack(nn.Module):
    """``n_layers`` TransformerLayers (+ a final LayerNorm when pre-norm).

    forward(x ``(B, L, D)``, valid ``(B, L)`` bool, n_out) -> ``(B, n_out, D)``; only the last layer is
    cut to the first ``n_out`` tokens. Rows with no valid token attend to all tokens (no NaN).
    """

    def __init__(self, config: TrajICLConfig, n_layers: int) -> None:
        super().__init__()
        self.layers = nn.ModuleList(TransformerLayer(config) for _ in range(n_layers))
        self.final_norm = nn.LayerNorm(config.d_model) if (config.norm_first and n_layers) else nn.Identity()

    def forward(self, x: torch.Tensor, valid: torch.Tensor | None = None, n_out: int | None = None) -> torch.Tensor:
        n_out = x.shape[1] if n_out is None else n_out
        if not self.layers:
            return x[:, :n_out]
        if valid is not None:
            valid = valid | ~valid.any(dim=1, keepdim=True)  # all-padding rows attend to everything
            if bool(valid.all()):
                valid = None  # lets SDPA take its unmasked fast path
        for i, layer in enumerate(self.layers):
            x = layer(x, valid, n_out if i == len(self.layers) - 1 else None)
        return self.final_norm(x)
