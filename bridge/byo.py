"""Bring your own network: any SUMO .net.xml with a drivable route becomes a Scenario.

Traffic: Poisson flows along the ego's own route on the passenger lanes of its start edge
beside the ego's lane (`rate_vps` each), the simple flow spec of `p2dbm run --net ... --flow-rate`.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np


def byo_scenario(net_file: Path, from_edge: str | None, to_edge: str | None, rate_vps: float, time_limit_s: float):
    """A Scenario for `net_file` from `from_edge` to `to_edge`. ValueError / FileNotFoundError
    with a one-line reason for a missing file, unknown edges or a route with no path."""
    import sumolib  # noqa: PLC0415

    import sumo_scenarios  # noqa: PLC0415

    net_file = Path(net_file)
    if not net_file.is_file():
        raise FileNotFoundError(f"network file {net_file} does not exist")
    if not from_edge or not to_edge:
        raise ValueError("--net needs --from EDGE and --to EDGE")
    try:
        net = sumolib.net.readNet(str(net_file))
    except Exception as e:  # sumolib raises plain exceptions on broken XML
        raise ValueError(f"{net_file} is not a readable SUMO network ({type(e).__name__})") from None
    for e in (from_edge, to_edge):
        if not net.hasEdge(e):
            sample = ", ".join(sorted(x.getID() for x in net.getEdges())[:8])
            raise ValueError(f"edge {e!r} is not in {net_file.name} (edges include: {sample}, ...)")
    path, _ = net.getShortestPath(net.getEdge(from_edge), net.getEdge(to_edge), vClass="passenger")
    if not path:
        raise ValueError(f"no drivable path from {from_edge} to {to_edge} in {net_file.name}")
    route = tuple(e.getID() for e in path)
    last = path[-1].getLanes()[0].getShape()
    goal = tuple(float(v) for v in np.asarray(last[-1]) - 0.1 * (np.asarray(last[-1]) - np.asarray(last[0])))
    lanes = [ln.getIndex() for ln in path[0].getLanes() if ln.allows("passenger")]
    ego_lane = lanes[0]
    # traffic on the other lanes of the start edge (a standing ego cannot be inserted into a
    # lane with a continuous stream); on a one-lane start edge it shares the lane.
    flow_lanes = [i for i in lanes if i != ego_lane] or lanes
    flows = tuple(sumo_scenarios.Flow(route=route, depart_lane=i, rate_vps=rate_vps) for i in flow_lanes)
    return sumo_scenarios.Scenario(
        name=f"byo:{net_file.stem}", description=f"{net_file.name} from {from_edge} to {to_edge}",
        folder=net_file.parent, net_file=net_file, ego_route=route, ego_depart_lane=ego_lane,
        ego_depart_pos_m=min(5.0, path[0].getLength() / 2), goal_xy_m=goal, merge_xy_m=goal,
        time_limit_s=time_limit_s, warmup_s=20.0, flows=flows)
