"""How different are the ego's K modes (the paper's planner chooses among them)? On the val
split of a store, per checkpoint: the spread of the modes' 4 s progress and final speed, and in
how many scenes some mode brakes (final speed < half the current speed, the ego moving > 3 m/s)
or keeps speed within 1 m/s.
    python results/expert_iteration/mode_spread.py STORE_DIR CKPT [CKPT ...]"""
import sys

import numpy as np
import torch

from planner_service.data.store import Store
from planner_service.model import checkpoint
from planner_service.model.features import to_tensors

torch.set_num_threads(1)
st = Store(sys.argv[1], "val")
idx = np.arange(len(st))
sc = st.features.scale_m
print(f"{len(idx)} val scenes")
print("| checkpoint | progress range m (median) | final speed range m/s (median) | some mode brakes % | "
      "most likely mode brakes % | P(braking modes) |")
print("|---|---:|---:|---:|---:|---:|")
for ck in sys.argv[2:]:
    m, _ = checkpoint.load(ck)
    m.eval()
    prog, vfin, logit = [], [], []
    for s in range(0, len(idx), 64):
        b = st.batch(idx[s:s + 64])
        with torch.no_grad():
            p = m(to_tensors({k: torch.as_tensor(v) for k, v in b.items()}))
        prog.append(p.mean[:, 0, :, -1, 0].numpy() * sc)
        v0 = b["veh"][:, 0, 3:4] * sc
        vfin.append(np.concatenate([v0, v0 + p.mean[:, 0, :, -1, 3].numpy() * sc], 1))
        logit.append(p.logits[:, 0].numpy())
    prog, vfin, logit = np.concatenate(prog), np.concatenate(vfin), np.concatenate(logit)
    v0, vk = vfin[:, 0], vfin[:, 1:]
    moving = v0 > 3.0
    brakes = vk < 0.5 * v0[:, None]
    pr = np.exp(logit - logit.max(1, keepdims=True))
    pr /= pr.sum(1, keepdims=True)
    ml = logit.argmax(1)
    print(f"| `{ck.split('/')[-1]}` | {np.median(np.ptp(prog, 1)):.1f} | {np.median(np.ptp(vk, 1)):.2f} | "
          f"{brakes[moving].any(1).mean():.1%} | {brakes[np.arange(len(ml)), ml][moving].mean():.1%} | "
          f"{(pr * brakes)[moving].sum(1).mean():.2f} |")
