"""TrajICL network configuration: one frozen dataclass and named presets.

Presets:

- ``paper``: the authors' release (d=128, 4 heads, FFN 1024, 6 temporal + 3 social + 3 in-context
  layers, post-norm), about 4.2 M parameters.
- ``cpu``: small enough to train on a 2-core CPU in about an hour (d=64, FFN 256, 2 + 1 + 2 layers,
  pre-norm, at most 8 agents per window, coordinates scaled by 4 m), 256,712 parameters.
- ``medium``: between the two, for several CPU hours on diverse scenes (d=96, 4 heads, FFN 384,
  3 temporal + 2 social + 4 in-context layers, pre-norm, no dropout, RCPE hidden 48, 16 agents per
  window as in the paper, coordinates scaled by 4 m), 1,018,264 parameters. The extra in-context
  layers are where the examples are read; 16 agents keep the paper's social context.
- ``tiny``: for tests (d=32, 1 + 1 + 1 layers).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Mapping

from testbed import K_MODES, T_OBS, T_PRED
from testbed.config import config_from_mapping
from testbed.errors import UserError

__all__ = ["TrajICLConfig", "PRESETS", "preset", "ACTIVATIONS", "TEMPORAL_FRAMES"]

ACTIVATIONS = ("leaky_relu", "relu", "gelu")
TEMPORAL_FRAMES = ("primary", "agent")


@dataclass(frozen=True)
class TrajICLConfig:
    """Shape and size of the TrajICL network.

    d_model: feature width D of every token.
    n_heads: attention heads in every transformer layer (must divide d_model).
    d_ffn: hidden width of the transformer feed-forward blocks.
    n_temporal_layers: per-agent transformer layers over an agent's T_OBS + T_PRED tokens.
    n_social_layers: transformer layers over all agents' tokens of one window.
    n_icl_layers: in-context predictor layers over [example tokens..., query tokens].
    norm_first: pre-norm (True) trains more stably when small; the release is post-norm (False).
    activation: feed-forward activation; the paper uses Leaky ReLU.
    dropout: dropout inside the transformer layers during training.
    rcpe_hidden: hidden width of the relative context position encoding MLP.
    rcpe_scale_m: ex_rel is divided by this [m] before the RCPE MLP (keeps inputs O(1)).
    coord_scale_m: positions are divided by this [m] before the embedding and the heads' outputs
        multiplied by it (a reparametrisation that keeps inputs and outputs O(1); 1 = none).
    use_rcpe, use_srpe: switch the two example position encodings (for ablations).
    max_agents: windows are cut to the primary and its nearest max_agents - 1 neighbours
        (attention over all agents' tokens costs O((N * T)^2)).
    example_token_stride: the in-context predictor reads every s-th encoded token of each example,
        counted back from its last future step (1: all T_OBS + T_PRED, as in the paper; 3: 7 of 21;
        21: the last one only). Each encoded token has already attended to the example's whole
        window, so fewer tokens keep most of its content and shorten the predictor's sequence
        (T + M * T tokens at s = 1, the largest attention of a call with examples).
    temporal_frame: where the temporal layers see an agent's positions from. ``"primary"`` (the
        paper): every agent centred on the primary's last observed position. ``"agent"``: each agent
        centred on its OWN last observed position, and an MLP of each token's position in the
        primary's frame (divided by coord_scale_m) added to the encoded tokens before the social
        layers (:class:`~testbed.predict.trajicl.model.SocialPositionEncoding`). The same information;
        but an agent's temporal encoding no longer depends on whose window it is in, so a batch of
        queries from one instant encodes each person once instead of once per window that holds
        them (``encode_query(..., agents=...)``): 50 people at 8 agents per window, 8x fewer
        temporal sequences. The primary's tokens are the same in both frames.
    mode_scores: add a mode-score head (:class:`~testbed.predict.trajicl.model.ModeScoreHead`) that
        gives each of the K modes a logit of being the one nearest the true future (not in the
        paper, whose winner-takes-all modes carry no probabilities). It reads the network's output
        without a gradient into it, so the predicted modes are the same with or without it; PG-ES
        can then take its guide from the likely modes (``pg_reduce="scored_similarity"``).
    k_modes, t_obs, t_pred: output modes and window lengths (the paper's 20, 9, 12).
    """

    d_model: int = 128
    n_heads: int = 4
    d_ffn: int = 1024
    n_temporal_layers: int = 6
    n_social_layers: int = 3
    n_icl_layers: int = 3
    norm_first: bool = False
    activation: str = "leaky_relu"
    dropout: float = 0.1
    rcpe_hidden: int = 64
    rcpe_scale_m: float = 10.0
    coord_scale_m: float = 1.0
    use_rcpe: bool = True
    use_srpe: bool = True
    max_agents: int = 16
    example_token_stride: int = 1
    temporal_frame: str = "primary"
    mode_scores: bool = False
    k_modes: int = K_MODES
    t_obs: int = T_OBS
    t_pred: int = T_PRED

    def __post_init__(self) -> None:
        positive = ("d_model", "n_heads", "d_ffn", "rcpe_hidden", "max_agents", "example_token_stride", "k_modes",
                    "t_obs", "t_pred")
        for name in positive:
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise UserError(f"TrajICLConfig.{name} must be a positive integer, got {value!r}")
        for name in ("n_temporal_layers", "n_social_layers", "n_icl_layers"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 0:
                raise UserError(f"TrajICLConfig.{name} must be a non-negative integer, got {value!r}")
        if self.d_model % self.n_heads:
            raise UserError(f"TrajICLConfig.n_heads={self.n_heads} does not divide d_model={self.d_model}")
        if self.d_model % 2:
            raise UserError(f"TrajICLConfig.d_model must be even (sinusoidal SRPE), got {self.d_model}")
        if self.activation not in ACTIVATIONS:
            raise UserError(f"TrajICLConfig.activation must be one of {ACTIVATIONS}, got {self.activation!r}")
        if self.temporal_frame not in TEMPORAL_FRAMES:
            raise UserError(f"TrajICLConfig.temporal_frame must be one of {TEMPORAL_FRAMES}, "
                            f"got {self.temporal_frame!r}")
        if not 0.0 <= self.dropout < 1.0:
            raise UserError(f"TrajICLConfig.dropout must be in [0, 1), got {self.dropout!r}")
        if not self.coord_scale_m > 0:
            raise UserError(f"TrajICLConfig.coord_scale_m must be > 0 [m], got {self.coord_scale_m!r}")
        if not self.rcpe_scale_m > 0:
            raise UserError(f"TrajICLConfig.rcpe_scale_m must be > 0 [m], got {self.rcpe_scale_m!r}")

    @property
    def t_total(self) -> int:
        """Tokens per agent: T_OBS past + T_PRED future."""
        return self.t_obs + self.t_pred

    @property
    def example_token_steps(self) -> tuple[int, ...]:
        """Steps (0 .. t_total - 1, ascending) of the example tokens the in-context predictor reads."""
        return tuple(range(self.t_total - 1, -1, -self.example_token_stride))[::-1]

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], *, source: str = "config") -> "TrajICLConfig":
        """Build from a mapping (TOML table, checkpoint JSON); unknown keys are an error naming ``source``."""
        return config_from_mapping(cls, data, source, what="TrajICL config field")


PRESETS: dict[str, TrajICLConfig] = {
    "paper": TrajICLConfig(),
    "cpu": TrajICLConfig(d_model=64, n_heads=4, d_ffn=256, n_temporal_layers=2, n_social_layers=1,
                         n_icl_layers=2, norm_first=True, dropout=0.0, rcpe_hidden=32, max_agents=8,
                         coord_scale_m=4.0),
    "medium": TrajICLConfig(d_model=96, n_heads=4, d_ffn=384, n_temporal_layers=3, n_social_layers=2,
                            n_icl_layers=4, norm_first=True, dropout=0.0, rcpe_hidden=48, max_agents=16,
                            coord_scale_m=4.0),
    "tiny": TrajICLConfig(d_model=32, n_heads=2, d_ffn=64, n_temporal_layers=1, n_social_layers=1,
                          n_icl_layers=1, norm_first=True, dropout=0.0, rcpe_hidden=16, max_agents=6,
                          coord_scale_m=4.0),
}


def preset(name: str, **overrides: Any) -> TrajICLConfig:
    """A named preset (``paper``, ``medium``, ``cpu``, ``tiny``), optionally with some fields replaced."""
    if name not in PRESETS:
        raise UserError(f"unknown TrajICL preset {name!r}; choose one of {sorted(PRESETS)}")
    base = PRESETS[name].to_dict()
    base.update(overrides)
    return TrajICLConfig.from_dict(base, source=f"preset {name!r}")
