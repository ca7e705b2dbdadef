"""`p2dbm replay FILE.mcap --planner NAME`: re-run a planner on recorded scenes, diff its targets.

An offline regression check: the same deterministic planner reproduces its recorded targets
exactly (exit 0); any difference beyond --tol exits 1. The planner runs in this process."""
from __future__ import annotations

import argparse
import json
import os

from bridge.recording import read_recording
from planner_service import planners, wire
from planner_service.errors import UserError

MCAP_MAGIC = b"\x89MCAP0\r\n"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("recording", metavar="FILE.mcap", help="made by `p2dbm run --record`")
    parser.add_argument("--planner", required=True, help="registered planner to re-run")
    parser.add_argument("--checkpoint", default=None, help="checkpoint for a learned planner")
    parser.add_argument("--tol", type=float, default=0.0, help="largest difference that still passes (default 0: exact)")
    parser.add_argument("--json", action="store_true", help="print the report as JSON")


def replay(path: str, planner_name: str, checkpoint: str | None = None) -> dict:
    """Report: counts and the max |difference| per target field, recorded vs re-planned."""
    kw = {"checkpoint": checkpoint} if checkpoint else {}
    runs: dict[str, object] = {}
    replanned: dict[tuple[str, int], object] = {}
    recorded: dict[tuple[str, int], object] = {}
    for kind, msg in read_recording(path):
        if kind == "scene":
            planner = runs.get(msg.run_id)
            if planner is None or msg.seq == 0:
                planner = runs[msg.run_id] = planners.make(planner_name, **kw)
                planner.reset(msg.run_id, msg.seed)
            replanned[(msg.run_id, msg.seq)] = planner.plan(msg)
        elif kind == "target":
            recorded[(msg.run_id, msg.seq)] = msg
    both = sorted(set(replanned) & set(recorded))
    fields = {"dx_m": "x_m", "dy_m": "y_m", "dyaw_rad": "yaw_rad", "dspeed_mps": "speed_mps"}
    max_diff = {k: 0.0 for k in fields}
    differing, first = 0, None
    for key in both:
        a, b = recorded[key], replanned[key]
        d = {k: abs(float(getattr(a, f)) - float(getattr(b, f))) for k, f in fields.items()}
        for k, v in d.items():
            max_diff[k] = max(max_diff[k], v)
        if any(d.values()) or a.mode != b.mode:
            differing += 1
            first = key[1] if first is None else first
    return {"recording": path, "planner": planner_name, "scenes": len(replanned), "compared": len(both),
            "differing": differing, "first_differing_seq": first, "max_abs": {k: round(v, 9) for k, v in max_diff.items()}}


def main(args: argparse.Namespace) -> int:
    if not os.path.isfile(args.recording):
        raise UserError(f"recording {args.recording!r} not found")
    with open(args.recording, "rb") as f:
        if f.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
            raise UserError(f"{args.recording} is not an MCAP recording (made by `p2dbm run --record FILE.mcap`)")
    try:
        report = replay(args.recording, args.planner, args.checkpoint)
    except ValueError as e:  # unknown planner, or a recording that breaks the contract
        raise UserError(str(e)) from None
    except wire.WireError as e:
        raise UserError(f"{args.recording}: {e}") from None
    except Exception as e:  # noqa: BLE001 (a broken file: mcap and struct raise their own errors)
        if type(e).__module__.split(".")[0] not in ("mcap", "struct") and not isinstance(e, (EOFError, OSError)):
            raise
        raise UserError(f"{args.recording}: broken MCAP recording ({type(e).__name__}: {e})") from None
    if args.json:
        print(json.dumps(report))
    else:
        m = report["max_abs"]
        print(f"{report['recording']}: {report['compared']} targets re-planned with {report['planner']}: "
              f"{report['differing']} differ; max |dx| {m['dx_m']:.6g} m, |dy| {m['dy_m']:.6g} m, "
              f"|dyaw| {m['dyaw_rad']:.6g} rad, |dspeed| {m['dspeed_mps']:.6g} m/s")
    if report["compared"] == 0:
        raise UserError(f"{args.recording}: no recorded targets to compare")
    return 0 if max(report["max_abs"].values()) <= args.tol and (args.tol > 0 or report["differing"] == 0) else 1
