"""Model, feature and training configs, and the named presets (`cpu`, `paper`).

Numbers cite the paper (III-B, III-C) or, as "reference", the authors' released implementation
(its model and training settings).
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

VARIANTS = ("multimodal", "unimodal", "cvae")


@dataclass(frozen=True)
class FeatureConfig:
    """What the featurizer keeps of a Scene (shared by training and inference)."""

    max_vehicles: int = 32
    """Vehicles kept per scene, ego first then nearest (reference: 30)."""
    max_road: int = 320
    """Road points kept: the union of every kept vehicle's `road_neighbours` nearest."""
    road_neighbours: int = 50
    """Each vehicle attends to its 50 nearest road points (reference 2.2, num_local_pts)."""
    route_points: int = 4
    """Route tokens the ego sees (decoder only): points ~10, 20, 30, 40 m ahead."""
    route_stride: int = 5
    """Take every `route_stride`-th route point ahead (2 m spacing -> 10 m apart)."""
    scale_m: float = 50.0
    """Distances, sizes and speeds are divided by this (reference 0, max_token_distance)."""
    radius_m: float = 50.0
    """Attention is masked beyond this distance between query and token (paper III-B)."""
    horizon: int = 8
    """Future steps H (0.5 s each, 4 s): of the labels and of the model's forecasts (the one
    place it is set: ModelConfig has no horizon of its own)."""
    step_s: float = 0.5

    def __post_init__(self) -> None:
        if self.max_vehicles < 1 or self.max_road < self.road_neighbours or self.road_neighbours < 1:
            raise ValueError("FeatureConfig: need max_vehicles >= 1 and max_road >= road_neighbours >= 1")
        if self.horizon < 1 or self.step_s <= 0 or self.scale_m <= 0 or self.radius_m <= 0:
            raise ValueError("FeatureConfig: horizon, step_s, scale_m, radius_m must be positive")


@dataclass(frozen=True)
class ModelConfig:
    """The P2DBM forecasting network (paper III-B; reference 2.1)."""

    variant: str = "multimodal"
    dim: int = 128
    """Embedding width D."""
    heads: int = 8
    enc_layers: int = 4
    dec_layers: int = 4
    ff_mult: int = 4
    """Feed-forward width = ff_mult * dim (reference: 512 = 4 * 128)."""
    modes: int = 8
    """K behaviour modes (1 for unimodal and cvae)."""
    rel_hidden: int = 16
    """Width of the relative-pose MLP's hidden layer h_ij: the only per-pair work."""
    latent: int = 32
    """CVAE latent size (reference 5)."""
    posterior_layers: int = 4
    dropout: float = 0.1
    std_min: float = 0.01
    """Predicted std = std_min + exp(log_std) (reference 2.5)."""
    route_in_encoder: bool = False
    """The ego also attends to the route tokens in every encoder layer (so its encoding, and
    through it every mode query, carries the route), not only in the decoder. False (the
    default, and what checkpoints made before this flag load as) = decoder only."""
    ego_route_frame: bool = False
    """The ego's modes are read in the route's frame: per step, progress along the route
    polyline of its route tokens, lateral offset from it, yaw offset, speed (route_frame.py;
    ours, beyond the paper). A mode that only moves forward follows the route by construction.
    False (the default, and what older checkpoints load as) = the paper's per-step deltas."""
    ego_route_relax_s: float = 0.0
    """With ego_route_frame: the ego's lateral offset from the route at t = 0 decays with this
    time constant (s) in every mode (on top of the learned offsets), so a mode that drifted off
    the route returns to it; 0 (the default) = the offset is held. The demonstrators stay on
    the route, so the data cannot teach the correction."""
    ego_adapter: int = 0
    """Width of a residual MLP on the ego's mode queries after every decoder layer (ours, for
    the expert iteration): its own weights, which no other vehicle's pass reads, so with
    `p2dbm train --train-only ego-modes` the ego's modes learn while everything the others'
    forecasts use stays frozen. Zero-initialised output (a new adapter changes nothing). 0 (the
    default, and what older checkpoints load as) = none."""
    ego_logit_adapter: int = 0
    """Width of a residual MLP on the ego's mode queries before the logit head only (ours): with
    `--train-only ego-logits` the ego's mode probabilities learn (e.g. the search's choices,
    `--ego-target choice`) while every trajectory, the ego's included, stays the model's. 0 = none."""

    def __post_init__(self) -> None:
        if self.variant not in VARIANTS:
            raise ValueError(f"variant {self.variant!r}; valid: {', '.join(VARIANTS)}")
        if self.dim % self.heads:
            raise ValueError("dim must be divisible by heads")
        if self.variant != "multimodal" and self.modes != 1:
            raise ValueError(f"variant {self.variant} has modes = 1")
        if self.ego_route_relax_s < 0:
            raise ValueError("ego_route_relax_s must be >= 0 (0: hold the offset)")
        for k in ("ego_adapter", "ego_logit_adapter"):
            if getattr(self, k) < 0 or (getattr(self, k) and self.variant != "multimodal"):
                raise ValueError(f"{k} must be >= 0, and is for multimodal models only")
        if min(self.enc_layers, self.dec_layers, self.modes, self.rel_hidden) < 1:
            raise ValueError("layers, modes, rel_hidden must be >= 1")

    @property
    def head_dim(self) -> int:
        return self.dim // self.heads


@dataclass(frozen=True)
class TrainConfig:
    """Optimisation (reference 3.2)."""

    batch_size: int = 96
    epochs: int = 100
    lr: float = 2e-4
    betas: tuple[float, float] = (0.9, 0.95)
    weight_decay: float = 0.1
    """On nn.Linear weights only."""
    grad_clip: float = 1.0
    kl_weight: float = 0.01
    """CVAE only (reference 5)."""
    seed: int = 0

    def __post_init__(self) -> None:
        if self.batch_size < 1 or self.epochs < 1 or self.lr <= 0:
            raise ValueError("TrainConfig: batch_size, epochs, lr must be positive")


@dataclass(frozen=True)
class Preset:
    model: ModelConfig
    train: TrainConfig
    features: FeatureConfig = field(default_factory=FeatureConfig)


# The paper's merge model (reference 2.1: D = 128, 4 + 4 layers, 8 heads, ~1.87 M params,
# batch 96, 100 epochs) and a CPU-sized one for this 2-core machine.
PRESETS: dict[str, Preset] = {
    "paper": Preset(ModelConfig(dim=128, heads=8, enc_layers=4, dec_layers=4),
                    TrainConfig(batch_size=96, epochs=100)),
    "cpu": Preset(ModelConfig(dim=64, heads=4, enc_layers=2, dec_layers=2, posterior_layers=2, dropout=0.0),
                  TrainConfig(batch_size=64, epochs=12, lr=1e-3)),
}


def preset(name: str, variant: str = "multimodal", **train_overrides: Any) -> Preset:
    """The named preset with the variant applied (K = 1 for unimodal and cvae)."""
    if name not in PRESETS:
        raise ValueError(f"unknown preset {name!r}; valid: {', '.join(PRESETS)}")
    p = PRESETS[name]
    model = dataclasses.replace(p.model, variant=variant, modes=p.model.modes if variant == "multimodal" else 1)
    train = dataclasses.replace(p.train, **{k: v for k, v in train_overrides.items() if v is not None})
    return Preset(model, train, p.features)


def from_dict(cls: type, d: dict[str, Any]) -> Any:
    names = {f.name for f in dataclasses.fields(cls)}
    kw = {k: (tuple(v) if isinstance(v, list) else v) for k, v in d.items() if k in names}
    return cls(**kw)
