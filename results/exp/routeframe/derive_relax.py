"""A route-frame checkpoint's weights with model.ego_route_relax_s set (no training):
python results/exp/routeframe/derive_relax.py [SRC DST [RELAX_S]]
(no arguments: cpu_multimodal_routeframe.pt -> cpu_multimodal_routeframe_relax.pt, 1.5 s)"""
import json
import sys

import torch

src, dst = (sys.argv[1:3] if len(sys.argv) >= 3 else
            ("results/checkpoints/cpu_multimodal_routeframe.pt",
             "planner_service/checkpoints/cpu_multimodal_routeframe_relax.pt"))
relax_s = float(sys.argv[3]) if len(sys.argv) > 3 else 1.5
b = torch.load(src, weights_only=True)
m = json.loads(b["meta_json"])
m["model"]["ego_route_relax_s"] = relax_s
m["derived"] = {"from": src, "change": f"model.ego_route_relax_s = {relax_s} (no training)"}
torch.save({"state_dict": b["state_dict"], "meta_json": json.dumps(m)}, dst)
