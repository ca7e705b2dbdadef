"""PlanT (Renz et al. 2022, "PlanT: Explainable Planning Transformers via Object-Level
Representations"), the paper's sixth baseline, on this project's features.

A transformer encoder over object-level tokens: a learned [CLS] token, the vehicles (boxes:
x, y, yaw, speed, length, width in the ego frame; the ego is vehicle 0) within
`FeatureConfig.radius_m` of the ego, and the route points ahead. The [CLS] output seeds a GRU
that writes the ego's future waypoint by waypoint, each step a change added to the last
(PlanT's decoder; its input is the previous waypoint and the target point, here the farthest
route token). As in PlanT the tokens carry no position embedding (a set) and each token type
has its own learned embedding. Ours beyond PlanT: the ego is a token (PlanT leaves it out and
gives the PID controller its speed), so that the model can predict the ego's speed; no
traffic light flag (the suite's merges have no lights).

Input: the featurizer's batch (planner_service.model.features, torch tensors), of which only
veh [B, A, 7], veh_mask [B, A], route [B, Q, 4], route_mask [B, Q] are read. Output: the
ego's future [B, H, 4] in the units of the store's `fut`: (x/scale, y/scale, yaw,
(v - v0)/scale) at 0.5 s ... H * 0.5 s, in the ego frame; H = FeatureConfig.horizon.
"""
from __future__ import annotations

import dataclasses
import io
import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from torch import nn

from planner_service.model.checkpoint import CheckpointError
from planner_service.model.config import FeatureConfig, from_dict

KIND = "plant"  # meta["kind"] of a PlanT checkpoint


@dataclass(frozen=True)
class PlanTConfig:
    """PlanT's network. The tokens and the horizon are the FeatureConfig's (the store's): up to
    max_vehicles vehicles within radius_m (50 m), route_points route tokens, H = horizon steps
    of step_s (8 x 0.5 s)."""

    d_model: int = 128
    """Token width D (PlanT-medium uses BERT-medium's 512; 128 suits this CPU)."""
    layers: int = 4
    heads: int = 4
    ff_mult: int = 4
    """Feed-forward width = ff_mult * d_model (BERT's ratio)."""
    dropout: float = 0.1
    """PlanT's embd_pdrop; also the encoder layers' dropout."""
    gru_hidden: int = 64
    """The GRU decoder's state, from the [CLS] output (PlanT: 64 + the light flag)."""

    def __post_init__(self) -> None:
        if min(self.d_model, self.layers, self.heads, self.ff_mult, self.gru_hidden) < 1:
            raise ValueError("PlanTConfig: d_model, layers, heads, ff_mult, gru_hidden must be >= 1")
        if self.d_model % self.heads:
            raise ValueError("PlanTConfig: d_model must be divisible by heads")
        if not 0 <= self.dropout < 1:
            raise ValueError("PlanTConfig: dropout must be in [0, 1)")


class PlanT(nn.Module):
    def __init__(self, cfg: PlanTConfig = PlanTConfig(), fc: FeatureConfig = FeatureConfig()):
        super().__init__()
        self.cfg, self.fc = cfg, fc
        D = cfg.d_model
        self.veh_emb = nn.Linear(7, D)  # x, y, cos yaw, sin yaw, speed, length, width
        self.route_emb = nn.Linear(5, D)  # x, y, cos yaw, sin yaw, lane width
        self.type_emb = nn.Parameter(torch.zeros(3, D))  # ego, other vehicle, route
        self.cls = nn.Parameter(torch.zeros(1, 1, D))
        self.drop = nn.Dropout(cfg.dropout)
        layer = nn.TransformerEncoderLayer(D, cfg.heads, cfg.ff_mult * D, cfg.dropout, activation="gelu",
                                           batch_first=True)
        self.encoder = nn.TransformerEncoder(layer, cfg.layers, enable_nested_tensor=False)
        self.wp_head = nn.Linear(D, cfg.gru_hidden)
        self.gru = nn.GRUCell(4 + 2, cfg.gru_hidden)  # previous waypoint (x, y, yaw, dv), target (x, y)
        self.wp_out = nn.Linear(cfg.gru_hidden, 4)
        self.apply(_init_weights)
        nn.init.normal_(self.type_emb, std=0.02)
        nn.init.normal_(self.cls, std=0.02)

    def tokens(self, batch: dict) -> tuple[torch.Tensor, torch.Tensor]:
        """-> (tokens [B, 1 + A + Q, D], valid [B, 1 + A + Q]): [CLS], vehicles, route."""
        veh, vm = batch["veh"], batch["veh_mask"].bool()  # [B, A, 7], [B, A]
        route, rm = batch["route"], batch["route_mask"].bool()  # [B, Q, 4], [B, Q]
        B, A = vm.shape
        vm = vm & (torch.hypot(veh[..., 0], veh[..., 1]) * self.fc.scale_m <= self.fc.radius_m)
        v = torch.cat([veh[..., :2], veh[..., 2:3].cos(), veh[..., 2:3].sin(), veh[..., 3:6]], -1)  # [B, A, 7]
        r = torch.cat([route[..., :2], route[..., 2:3].cos(), route[..., 2:3].sin(), route[..., 3:4]], -1)  # [B, Q, 5]
        v = torch.where(vm[..., None], v, torch.zeros((), dtype=v.dtype))  # padding rows never reach the net
        r = torch.where(rm[..., None], r, torch.zeros((), dtype=r.dtype))
        kind = torch.ones(A, dtype=torch.long, device=veh.device)
        kind[0] = 0  # vehicle 0 is the ego
        tv = self.veh_emb(v) + self.type_emb[kind]  # [B, A, D]
        tr = self.route_emb(r) + self.type_emb[2]  # [B, Q, D]
        x = torch.cat([self.cls.expand(B, 1, -1), tv, tr], 1)
        valid = torch.cat([torch.ones_like(vm[:, :1]), vm, rm], 1)
        return x, valid

    def forward(self, batch: dict) -> torch.Tensor:
        """The ego's future [B, H, 4] (module docstring)."""
        x, valid = self.tokens(batch)
        x = self.encoder(self.drop(x), src_key_padding_mask=~valid)  # [B, T, D]
        h = self.wp_head(x[:, 0])  # [B, G] from [CLS]
        route, rm = batch["route"], batch["route_mask"].bool()
        last = (rm.sum(1) - 1).clamp(min=0)  # route tokens are sorted by distance: the farthest valid
        target = route[torch.arange(len(route), device=route.device), last, :2]  # [B, 2]
        target = torch.where(rm.any(1, keepdim=True), target, torch.zeros((), dtype=target.dtype))
        wp = torch.zeros(len(h), 4, dtype=h.dtype, device=h.device)
        out = []
        for _ in range(self.fc.horizon):
            h = self.gru(torch.cat([wp, target], 1), h)
            wp = wp + self.wp_out(h)
            out.append(wp)
        return torch.stack(out, 1)  # [B, H, 4]


def _init_weights(m: nn.Module) -> None:
    """PlanT's (BERT's) initialisation: normal(0, 0.02) weights, zero biases."""
    if isinstance(m, nn.Linear):
        nn.init.normal_(m.weight, std=0.02)
        if m.bias is not None:
            nn.init.zeros_(m.bias)


def save_plant(path: Path, model: PlanT, meta: dict[str, Any], train_state: dict | None = None) -> None:
    """Atomic write of {"state_dict", "meta_json"(, "train_state")}: tensors, numbers and
    strings only, so `load_plant` reads it with torch.load(weights_only=True)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    meta = {**meta, "kind": KIND, "plant": dataclasses.asdict(model.cfg), "features": dataclasses.asdict(model.fc)}
    blob = {"state_dict": model.state_dict(), "meta_json": json.dumps(meta)}
    if train_state is not None:
        blob["train_state"] = train_state
    tmp = path.with_suffix(path.suffix + ".tmp")
    torch.save(blob, tmp)
    os.replace(tmp, path)


def read_blob(path: Path, data: bytes | None = None) -> dict:
    """The safe-loaded checkpoint dict with "meta" parsed. CheckpointError (one line) if the
    file is missing, unreadable or not a PlanT checkpoint."""
    path = Path(path)
    if data is None and not path.is_file():
        raise CheckpointError(f"PlanT checkpoint {path} not found: train one with "
                              f"`p2dbm train-plant --data DIR --out {path}`")
    try:
        blob = torch.load(path if data is None else io.BytesIO(data), map_location="cpu", weights_only=True)
        blob["meta"] = json.loads(blob["meta_json"])
    except Exception as e:  # torch/pickle/json/key errors all mean the same to a user
        raise CheckpointError(f"checkpoint {path} is corrupt ({type(e).__name__}: {str(e)[:120]}); "
                              "retrain it with `p2dbm train-plant`") from None
    if blob["meta"].get("kind") != KIND:
        raise CheckpointError(f"checkpoint {path} is not a PlanT checkpoint (a P2DBM one? those load with "
                              "the p2dbm and il planners)")
    return blob


def load_plant(path: Path, data: bytes | None = None) -> tuple[PlanT, dict[str, Any]]:
    """-> (model in eval mode, meta); `data`: the file's bytes, when already read."""
    blob = read_blob(path, data)
    meta = blob["meta"]
    try:
        model = PlanT(from_dict(PlanTConfig, meta["plant"]), from_dict(FeatureConfig, meta["features"]))
        model.load_state_dict(blob["state_dict"])
    except Exception as e:  # config/key/shape errors
        raise CheckpointError(f"checkpoint {path} does not fit PlanT ({type(e).__name__}: {str(e)[:120]})") from None
    return model.eval(), meta
