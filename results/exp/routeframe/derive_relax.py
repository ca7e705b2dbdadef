"""cpu_multimodal_routeframe.pt's weights with model.ego_route_relax_s = 1.5 (no training):
python results/exp/routeframe/derive_relax.py"""
import json

import torch

src = "planner_service/checkpoints/cpu_multimodal_routeframe.pt"
b = torch.load(src, weights_only=True)
m = json.loads(b["meta_json"])
m["model"]["ego_route_relax_s"] = 1.5
m["derived"] = {"from": src, "change": "model.ego_route_relax_s = 1.5 (no training)"}
torch.save({"state_dict": b["state_dict"], "meta_json": json.dumps(m)},
           "planner_service/checkpoints/cpu_multimodal_routeframe_relax.pt")
