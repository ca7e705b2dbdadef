"""Does the most likely ego mode move where the search planned to move from a standstill?
    python results/expert_iteration/standstill.py STORE_DIR CKPT [CKPT ...]
STORE_DIR: a sample store with ego_plan (train --ego-target's data), its val split is read."""
import sys

import numpy as np
import torch

from planner_service.data.store import Store
from planner_service.model import checkpoint
from planner_service.model.features import to_tensors

torch.set_num_threads(1)
st = Store(sys.argv[1], "val")
b = st.batch(np.arange(len(st)))
sc = st.features.scale_m
stand = b["veh"][:, 0, 3] * sc < 0.5  # the ego stands (< 0.5 m/s)
plan_moves = (b["ego_plan"][:, -1, 0] * sc > 2.0) & b["ego_plan_mask"][:, -1]  # the search planned > 2 m in 4 s
s = stand & plan_moves
print(f"{len(stand)} scenes; the ego stands in {stand.sum()}; of those the search planned to move in {s.sum()}")
tb = to_tensors({k: torch.as_tensor(v) for k, v in b.items()})
for ck in sys.argv[2:]:
    m, _ = checkpoint.load(ck)
    m.eval()
    with torch.no_grad():
        p = m(tb)
    k = p.logits[:, 0].argmax(-1)
    moves = p.mean[:, 0, :, -1, 0].numpy() * sc > 2.0  # [B, K] each ego mode's 4 s progress > 2 m
    ml = moves[np.arange(len(k)), k.numpy()]
    pm = (p.logits[:, 0].softmax(-1).numpy() * moves).sum(1)
    print(f"{ck}: the most likely mode moves in {ml[s].sum()}/{s.sum()}, some mode in {moves.any(1)[s].sum()}, "
          f"P(moving modes) {pm[s].mean():.2f}; moving scenes: the most likely mode moves in {ml[~stand].mean():.1%}")
