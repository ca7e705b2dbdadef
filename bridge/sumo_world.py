"""Every libsumo call of the project lives here.

libsumo allows one simulation per process and is not thread-safe: one `SumoWorld` at a time
per process; parallel episodes use processes. Poses returned are bounding-box centres in
SUMO's world frame with yaw in radians (x east, counter-clockwise), not SUMO's front bumper
and navigational degrees.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from planner_service.geometry import boxes_overlap

EGO_ID = "ego"
CONTEXT_RADIUS_M = 60.0  # front-bumper distance; covers 50 m between centres plus a car length
PERSON_INSERT_CLEARANCE_M = 8.0  # a person appearing this close to the ego's box is not inserted (a stopping distance)


class SumoError(RuntimeError):
    """SUMO refused something (bad network, ego not insertable, ...); the message says what."""


@dataclass
class VehicleState:
    """Vehicles near the ego at one tick (world frame). Arrays [N]; ids are SUMO's strings."""

    ids: list[str]
    x: np.ndarray
    y: np.ndarray
    yaw: np.ndarray
    speed: np.ndarray
    length: np.ndarray
    width: np.ndarray
    speed_limit: np.ndarray


def _libsumo():
    import libsumo  # lazy: libsumo (the sim extra) loads SUMO; nothing happens at import time

    return libsumo


DEFAULT_SPEED_LIMIT_MPS = 13.89  # 50 km/h: a vehicle that never reported a valid limit


def sanitize_speed_limit(last: dict[str, float], vid: str, allowed_mps: float) -> float:
    """A valid limit (> 0 and finite) is remembered in `last` and returned; an invalid one
    (SUMO's INVALID_DOUBLE off the lanes) is replaced by the vehicle's last valid limit."""
    if math.isfinite(allowed_mps) and allowed_mps > 0:
        last[vid] = allowed_mps
        return allowed_mps
    return last.get(vid, DEFAULT_SPEED_LIMIT_MPS)


def nav_deg_to_yaw(angle_deg: float) -> float:
    return math.radians(90.0 - angle_deg)


class SumoWorld:
    """A running headless SUMO simulation (libsumo)."""

    def __init__(self, sumo_args: list[str]):
        self.ls = _libsumo()
        try:
            self.ls.start(["sumo", *sumo_args])
        except Exception as e:  # libsumo raises FatalTraCIError / TraCIException with SUMO's text
            raise SumoError(f"SUMO did not start: {e}") from None
        self._vars = None
        self._limits: dict[str, float] = {}  # last valid speed limit per vehicle
        self.persons_dropped: list[str] = []  # persons removed as they appeared on the ego
        self.dt_s = float(self.ls.simulation.getDeltaT())

    # ---- time ----
    def step(self) -> None:
        self.ls.simulationStep()
        if self._vars is not None:  # the ego is in the world
            self._drop_persons_inserted_on_ego()

    def _drop_persons_inserted_on_ego(self) -> None:
        """SUMO inserts a person at its departure position without looking at the ego (a car
        it only moves there): a pedestrian appearing on top of the ego, or within
        PERSON_INSERT_CLEARANCE_M of its box (less than a stopping distance), would be an
        unavoidable crash that no driver caused (driveway_exit: persons depart where the
        driveway crosses the sidewalk; in seed 112 one appeared 1.7 m from the ego's centre, in
        seed 120 5.5 m ahead of it, walking into its path). Such a person is removed as it
        appears, as SUMO itself inserts vehicles only into free gaps."""
        departed = self.ls.simulation.getDepartedPersonIDList()
        if not departed or EGO_ID not in self.ls.vehicle.getIDList():
            return
        x, y, yaw, _ = self.ego_pose()
        v = self.ls.vehicle
        grow = 2 * PERSON_INSERT_CLEARANCE_M
        ego = np.array([[x, y, yaw, v.getLength(EGO_ID) + grow, v.getWidth(EGO_ID) + grow]])
        p = self.ls.person
        for pid in departed:
            px, py = p.getPosition(pid)  # the front, as for vehicles
            pyaw, length = nav_deg_to_yaw(p.getAngle(pid)), p.getLength(pid)
            box = [px - length / 2 * math.cos(pyaw), py - length / 2 * math.sin(pyaw), pyaw, length, p.getWidth(pid)]
            if boxes_overlap(ego, np.array([box]))[0]:
                p.remove(pid)
                self.persons_dropped.append(pid)

    def time_s(self) -> float:
        return float(self.ls.simulation.getTime())

    def close(self) -> None:
        try:
            self.ls.close()
        except Exception:
            pass

    # ---- the ego ----
    def add_ego(self, route_id: str, depart_lane: int, depart_pos_m: float, sumo_driven: bool = False,
                max_wait_s: float = 20.0) -> None:
        """Insert the ego now; raises SumoError if SUMO cannot place it (occupied spot, bad lane)."""
        v = self.ls.vehicle
        try:
            v.add(EGO_ID, route_id, typeID="ego", departLane=str(depart_lane), departPos=f"{depart_pos_m:.2f}", departSpeed="0")
        except Exception as e:
            raise SumoError(f"ego could not be added: {e}") from None
        for _ in range(int(max_wait_s / self.dt_s)):  # SUMO inserts it once its spot is free
            self.step()
            if EGO_ID in v.getIDList():
                break
        else:
            raise SumoError(f"ego could not be inserted: its start position stayed blocked for {max_wait_s:g} s "
                            "(try another seed or depart position)")
        if not sumo_driven:
            v.setSpeedMode(EGO_ID, 32)
            v.setLaneChangeMode(EGO_ID, 0)
        tc = self.ls.constants
        self._vars = [tc.VAR_POSITION, tc.VAR_ANGLE, tc.VAR_SPEED, tc.VAR_LENGTH, tc.VAR_WIDTH, tc.VAR_ALLOWED_SPEED]
        v.subscribeContext(EGO_ID, tc.CMD_GET_VEHICLE_VARIABLE, CONTEXT_RADIUS_M, self._vars)

    def ego_present(self) -> bool:
        return EGO_ID in self.ls.vehicle.getIDList()

    def ego_pose(self) -> tuple[float, float, float, float]:
        """(x centre, y centre, yaw, speed) of the ego as SUMO has it."""
        v = self.ls.vehicle
        fx, fy = v.getPosition(EGO_ID)
        yaw = nav_deg_to_yaw(v.getAngle(EGO_ID))
        half = v.getLength(EGO_ID) / 2
        return fx - half * math.cos(yaw), fy - half * math.sin(yaw), yaw, float(v.getSpeed(EGO_ID))

    def place_ego(self, x_m: float, y_m: float, yaw_rad: float, speed_mps: float, length_m: float) -> None:
        """Put the ego's box centre at (x, y) with heading yaw; SUMO maps it to the nearest lane
        (keepRoute=2: anywhere), drivers then see it as a leader / foe."""
        fx = x_m + length_m / 2 * math.cos(yaw_rad)
        fy = y_m + length_m / 2 * math.sin(yaw_rad)
        v = self.ls.vehicle
        v.moveToXY(EGO_ID, "", -1, fx, fy, 90.0 - math.degrees(yaw_rad), 2)
        v.setSpeed(EGO_ID, max(speed_mps, 0.0))

    def ego_lane(self) -> str:
        return self.ls.vehicle.getLaneID(EGO_ID)

    def ego_allowed_speed(self) -> float:
        return float(self.ls.vehicle.getAllowedSpeed(EGO_ID))

    def ego_next_signal(self) -> tuple[float, str] | None:
        """(distance from the ego's front to the stop line, link state) of the next traffic
        light on the ego's lanes ahead, or None (no light ahead, or the ego is off every lane)."""
        try:
            nxt = self.ls.vehicle.getNextTLS(EGO_ID)
        except Exception:  # libsumo raises TraCIException for a vehicle it cannot place on a lane
            return None
        return (float(nxt[0][2]), str(nxt[0][3])) if nxt else None

    def ego_edge_left_m(self, edge_id: str) -> float:
        """How far the ego's front is from the end of edge `edge_id` if it is on that edge, else inf."""
        v = self.ls.vehicle
        lane = v.getLaneID(EGO_ID)
        if not lane or lane.rpartition("_")[0] != edge_id:
            return math.inf
        return float(self.ls.lane.getLength(lane) - v.getLanePosition(EGO_ID))

    # ---- what is around ----
    def vehicles_near_ego(self) -> VehicleState:
        """The ego (first) and every vehicle of the ego's context subscription."""
        tc = self.ls.constants
        res = self.ls.vehicle.getContextSubscriptionResults(EGO_ID) or {}
        ids = [EGO_ID] + sorted(k for k in res if k != EGO_ID)
        n = len(ids)
        out = {k: np.zeros(n) for k in ("x", "y", "yaw", "speed", "length", "width", "speed_limit")}
        for i, vid in enumerate(ids):
            r = res.get(vid)
            if r is None:  # the ego before its first subscription result
                r = {var: self._get(vid, var) for var in self._vars}
            fx, fy = r[tc.VAR_POSITION]
            yaw = nav_deg_to_yaw(r[tc.VAR_ANGLE])
            length = r[tc.VAR_LENGTH]
            out["x"][i] = fx - length / 2 * math.cos(yaw)
            out["y"][i] = fy - length / 2 * math.sin(yaw)
            out["yaw"][i] = yaw
            out["speed"][i] = r[tc.VAR_SPEED]
            out["length"][i] = length
            out["width"][i] = r[tc.VAR_WIDTH]
            out["speed_limit"][i] = self._speed_limit(vid, r[tc.VAR_ALLOWED_SPEED])
        return VehicleState(ids=ids, **out)

    def _speed_limit(self, vid: str, allowed_mps: float) -> float:
        """SUMO reports -1073741824 (INVALID_DOUBLE) for a vehicle placed off every lane (our ego
        after moveToXY beside the road): keep its last valid limit instead, so the planner never
        sees a negative limit (it collapsed every ego mode into one)."""
        return sanitize_speed_limit(self._limits, vid, allowed_mps)

    def _get(self, vid: str, var: int):
        tc, v = self.ls.constants, self.ls.vehicle
        return {
            tc.VAR_POSITION: v.getPosition, tc.VAR_ANGLE: v.getAngle, tc.VAR_SPEED: v.getSpeed,
            tc.VAR_LENGTH: v.getLength, tc.VAR_WIDTH: v.getWidth, tc.VAR_ALLOWED_SPEED: v.getAllowedSpeed,
        }[var](vid)

    def ego_collisions(self) -> list[str]:
        """Ids of whatever SUMO reports the ego collided with during the last step."""
        hits = []
        for c in self.ls.simulation.getCollisions():
            if c.collider == EGO_ID:
                hits.append(c.victim)
            elif c.victim == EGO_ID:
                hits.append(c.collider)
        return hits

    def pedestrians_near(self, x: float, y: float, radius_m: float) -> np.ndarray:
        """[N, 6] x, y, yaw, speed, length, width (world frame) of persons within radius_m."""
        p = self.ls.person
        rows = []
        for pid in p.getIDList():
            px, py = p.getPosition(pid)
            if (px - x) ** 2 + (py - y) ** 2 > radius_m**2:
                continue
            yaw = nav_deg_to_yaw(p.getAngle(pid))
            length, width = p.getLength(pid), p.getWidth(pid)
            rows.append((px - length / 2 * math.cos(yaw), py - length / 2 * math.sin(yaw), yaw, p.getSpeed(pid), length, width))
        return np.asarray(rows, float).reshape(-1, 6)

    def pedestrian_ids_near(self, x: float, y: float, radius_m: float) -> list[str]:
        """The SUMO ids of `pedestrians_near`'s rows, in the same order."""
        p = self.ls.person
        return [pid for pid in p.getIDList() if (p.getPosition(pid)[0] - x) ** 2 + (p.getPosition(pid)[1] - y) ** 2
                <= radius_m**2]

    def is_person(self, sumo_id: str) -> bool:
        return sumo_id in self.ls.person.getIDList()

    def light_states(self, tls_ids: list[str]) -> dict[str, str]:
        tl = self.ls.trafficlight
        return {t: tl.getRedYellowGreenState(t) for t in tls_ids}
