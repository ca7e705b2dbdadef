"""How often is the ego's most likely mode the one the search chose? On the val split of a
store with ego_choice (a p2dbm driver's collection), per checkpoint (whose K modes must be the
driver's model's: the teacher, or a model trained from it with --train-only ego-logits).
    python results/expert_iteration/choice_agreement.py STORE_DIR CKPT [CKPT ...]"""
import sys

import numpy as np
import torch

from planner_service.data.store import Store
from planner_service.model import checkpoint
from planner_service.model.features import to_tensors

torch.set_num_threads(1)
st = Store(sys.argv[1], "val")
idx = np.arange(len(st))
print(f"{len(idx)} val scenes")
print("| checkpoint | most likely ego mode = the search's choice | P(chosen mode), mean |")
print("|---|---:|---:|")
for ck in sys.argv[2:]:
    m, _ = checkpoint.load(ck)
    m.eval()
    hit, prob, n = 0, 0.0, 0
    for s in range(0, len(idx), 64):
        b = st.batch(idx[s:s + 64])
        c = b["ego_choice"]
        ok = c[:, 1] == m.cfg.modes
        with torch.no_grad():
            lg = m(to_tensors({k: torch.as_tensor(v) for k, v in b.items()})).logits[:, 0]
        pr = lg.softmax(-1).numpy()
        hit += int((lg.argmax(-1).numpy() == c[:, 0])[ok].sum())
        prob += float(pr[np.arange(len(c)), np.clip(c[:, 0], 0, None)][ok].sum())
        n += int(ok.sum())
    print(f"| `{ck.split('/')[-1]}` | {hit / max(n, 1):.1%} ({n}) | {prob / max(n, 1):.2f} |")
