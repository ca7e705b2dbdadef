"""The mirror measurement of tests/test_route_input.py for any checkpoints:
python results/exp/routeframe/mirror.py CKPT [CKPT ...] -> per checkpoint the median shift of
the expected ego endpoint (m) and the share of most-likely modes nearer their own route."""
import sys

import torch

from planner_service.model import checkpoint
from tests.test_route_input import _junction_scenes, route_follow_shift_m

torch.set_num_threads(1)
scenes = _junction_scenes()
for path in sys.argv[1:]:
    model, meta = checkpoint.load(path)
    shift, nearer = route_follow_shift_m(model, scenes)
    print(f"{path}: step {meta.get('progress', {}).get('global_step', '?')}: {len(scenes)} scenes, "
          f"median shift {shift:+.2f} m, most likely nearer its own route {nearer:.0%}")
