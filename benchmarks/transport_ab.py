"""A/B of the planner round trip against another source tree, under the same load.

    git worktree add /tmp/old <commit>    (or unpack `git archive <commit>`)
    python benchmarks/transport_ab.py /tmp/old [--rounds 40] [--block 50] [--client own|this]

Both sides serve `p2dbm serve --planner bench_echo` (the other tree's own service code: its
benchmarks/bench_transport.py --serve), each in its own process over tcp loopback, and are
called in alternating blocks of `--block` calls (a 39.5 KB scene of 50 vehicles and 1,000 road
points, a new seq every call), so both see the same machine load. The first round is warm-up.

--client own (default): each tree also runs its **own client** (RemotePlanner, encode, reply
decode) in a driver process of its own, started with that tree on PYTHONPATH: the end-to-end
round trip of `p2dbm bench transport`, old against new.
--client this: one client of this tree calls both services (the service side alone).

Prints p50/p90/p99 in ms, and with --client own the CPU time per call of the client's thread,
the client process and the service process (not inflated by preemption, unlike wall time on a
busy machine). Numbers, not assertions.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _scene():
    try:
        from fixtures.scenes import synthetic_scene
    except ImportError:  # older trees kept it in the wire module
        from planner_service.wire import synthetic_scene
    return synthetic_scene("bench", seq=1, vehicles=50, road=1000)


def _serve_cmd(root: Path, port: int, ns: str, instance: str) -> list[str]:
    return [sys.executable, str(root / "benchmarks" / "bench_transport.py"), "--serve", "serve",
            "--planner", "bench_echo", "--namespace", ns, "--connect", f"tcp/127.0.0.1:{port}",
            "--workers", "1", "--instance", instance]


def _env(root: Path) -> dict[str, str]:
    return dict(os.environ, PYTHONPATH=str(root))


def _proc_cpu(pid: int) -> float:
    """User + system CPU seconds of a process, all its threads (Linux /proc)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return float("nan")
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _drive(root: Path) -> int:
    """A driver process: this tree's client and service; `go N` on stdin -> N timed calls (JSON, s)."""
    sys.path.insert(0, str(root))
    from bridge.client import Discovery, RemotePlanner
    from planner_service import transport

    port = transport.free_port()
    ns = f"ab{port}"
    session, _ = transport.open_session(listen=[f"tcp/127.0.0.1:{port}"])
    proc = subprocess.Popen(_serve_cmd(root, port, ns, "x"), stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, cwd=root, env=_env(root))
    discovery = Discovery(session, ns)
    try:
        if not discovery.wait_for("bench_echo", 60.0):
            print(json.dumps({"error": "service did not come up"}), flush=True)
            return 1
        rp = RemotePlanner(session, discovery, "bench_echo", ns, timeout_s=5.0)
        scene = _scene()
        rp.reset("bench", 0)
        seq = 0
        print(json.dumps({"ready": True}), flush=True)
        for line in sys.stdin:
            out = []
            cpu0 = time.thread_time(), _proc_cpu(os.getpid()), _proc_cpu(proc.pid)
            for _ in range(int(line.split()[1])):
                seq += 1
                scene.seq = seq
                t = time.perf_counter()
                rp.plan(scene)
                out.append(time.perf_counter() - t)
            cpu1 = time.thread_time(), _proc_cpu(os.getpid()), _proc_cpu(proc.pid)
            print(json.dumps({"wall": out, "cpu": [b - a for a, b in zip(cpu0, cpu1)]}), flush=True)
    finally:
        proc.terminate()
        proc.wait(5)
        discovery.close()
        transport.close_session(session)
    return 0


def _report(times: dict[str, list[float]], trees: dict[str, Path], cpu: dict[str, list[float]] | None = None) -> None:
    import numpy as np

    for name, xs in times.items():
        a = np.asarray(xs) * 1e3
        print(f"{name} ({trees[name]}): n={len(a)} p50 {np.percentile(a, 50):.3f} "
              f"p90 {np.percentile(a, 90):.3f} p99 {np.percentile(a, 99):.3f} ms")
        if cpu:
            c = [x / len(a) * 1e6 for x in cpu[name]]
            print(f"    CPU per call: client thread {c[0]:.0f} us, client process {c[1]:.0f} us, "
                  f"service process {c[2]:.0f} us (processes: at the kernel's tick resolution, summed over blocks)")


def _own_clients(trees: dict[str, Path], rounds: int, block: int) -> tuple[dict, dict]:
    drivers = {name: subprocess.Popen([sys.executable, str(Path(__file__).resolve()), "--drive", str(root)],
                                      stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, cwd=root,
                                      env=_env(root)) for name, root in trees.items()}
    try:
        for name, d in drivers.items():
            msg = json.loads(d.stdout.readline() or '{"error": "driver exited"}')  # type: ignore[union-attr]
            if "ready" not in msg:
                raise SystemExit(f"{name}: {msg.get('error')}")
        times: dict[str, list[float]] = {name: [] for name in trees}
        cpu: dict[str, list[float]] = {name: [0.0, 0.0, 0.0] for name in trees}
        for rnd in range(rounds + 1):
            for name, d in drivers.items():
                d.stdin.write(f"go {block}\n")  # type: ignore[union-attr]
                d.stdin.flush()  # type: ignore[union-attr]
                got = json.loads(d.stdout.readline())  # type: ignore[union-attr]
                if rnd > 0:
                    times[name] += got["wall"]
                    cpu[name] = [a + b for a, b in zip(cpu[name], got["cpu"])]
        return times, cpu
    finally:
        for d in drivers.values():
            d.stdin.close()  # type: ignore[union-attr]
            d.wait(15)


def _this_client(trees: dict[str, Path], rounds: int, block: int) -> tuple[dict, None]:
    sys.path.insert(0, str(ROOT))
    from bridge.client import Discovery, RemotePlanner
    from planner_service import transport

    port = transport.free_port()
    session, _ = transport.open_session(listen=[f"tcp/127.0.0.1:{port}"])
    procs = [subprocess.Popen(_serve_cmd(root, port, "ab", name), stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL, cwd=root, env=_env(root)) for name, root in trees.items()]
    discovery = Discovery(session, "ab")
    try:
        t0 = time.monotonic()
        while len(discovery.instances("bench_echo")) < 2:
            if time.monotonic() - t0 > 60:
                raise SystemExit("the two services did not come up within 60 s")
            time.sleep(0.05)
        scene = _scene()
        planners = {}
        for name in trees:
            rp = RemotePlanner(session, discovery, "bench_echo", "ab", timeout_s=5.0)
            rp._current, rp._used = name, [name]  # pin the instance
            rp.reset(f"bench-{name}", 0)
            planners[name] = rp
        times: dict[str, list[float]] = {name: [] for name in trees}
        seq = 0
        for rnd in range(rounds + 1):
            for name, rp in planners.items():
                for _ in range(block):
                    seq += 1
                    scene.seq, scene.run_id = seq, f"bench-{name}"
                    t = time.perf_counter()
                    rp.plan(scene)
                    if rnd > 0:
                        times[name].append(time.perf_counter() - t)
        return times, None
    finally:
        for proc in procs:
            proc.terminate()
            proc.wait(5)
        discovery.close()
        transport.close_session(session)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("other", type=Path, help="the other source tree (its benchmarks/bench_transport.py serves)")
    p.add_argument("--rounds", type=int, default=40, help="blocks per side (default 40)")
    p.add_argument("--block", type=int, default=50, help="calls per block (default 50)")
    p.add_argument("--client", choices=("own", "this"), default="own",
                   help="own: each tree's own client in its own process (default); this: this tree's client for both")
    args = p.parse_args(argv)
    trees = {"old": args.other.resolve(), "new": ROOT}
    run = _own_clients if args.client == "own" else _this_client
    times, cpu = run(trees, args.rounds, args.block)
    _report(times, trees, cpu)
    return 0


if __name__ == "__main__":
    if len(sys.argv) > 2 and sys.argv[1] == "--drive":
        sys.exit(_drive(Path(sys.argv[2])))
    sys.exit(main())
