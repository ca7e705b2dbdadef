"""PlanT (Renz et al. 2022), the paper's sixth baseline: `model` (the network and its
checkpoints), `train` (imitation on the sample store; `p2dbm train-plant`),
`planner` (`PlanTPlanner`, `make_plant`). torch is imported by these modules, not by this one."""
