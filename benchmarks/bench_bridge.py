"""Bridge steps per second: the real `hil bridge` process stepping SUMO at 1 ms, receiving one command
per follower per step and publishing every state over ZMQ, for 3, 8 and 32 vehicles, libsumo against
TraCI in the same run (issue 4's goal: >= 5,000 steps/s with 32 vehicles via libsumo), with the
vehicles commanding every 10 ms (the scenario default, world.control_period_ms) and every 1 ms.

The vehicles are played by this process: after the handshake it queues every command of the run at
once, so the bridge never waits for a peer and its steps/s (from bridge.json, start-up excluded) is
its own cost. Baseline in the same run: bare libsumo stepping the same platoon with one setSpeed and
three reads per vehicle per step, no protocol, no sockets.

    python benchmarks/bench_bridge.py [--steps 3000]
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import zmq

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from hil.launcher import free_tcp_address  # noqa: E402
from sumo_bridge.protocol import Command, encode_command, encode_ready  # noqa: E402


def scenario_text(n: int, steps: int, interface: str) -> str:
    lines = [f'name = "bench{n}"', "[run]", f"duration_ms = {steps}", "peer_timeout_s = 60.0", "[world]",
             'kind = "sumo"', f'interface = "{interface}"', "trajectory_every_ms = 10", "[[platoons]]",
             f"vehicles = {list(range(1, n + 1))}", f"gaps_m = {[10.0] * (n - 1)}", f"leader_start_m = {20 + 15 * n}",
             'leader_profile = "paper_highway"']
    lines += [f"[[vehicles]]\nid = {i}" for i in range(1, n + 1)]
    return "\n".join(lines) + "\n"


def bridge_steps_per_s(n: int, steps: int, interface: str, work: Path, period: int) -> float:
    path = work / f"bench-{n}-{interface}-{period}.toml"
    path.write_text(scenario_text(n, steps, interface).replace("[world]\n", f"[world]\ncontrol_period_ms = {period}\n"))
    state, command = free_tcp_address(), free_tcp_address()
    out = work / f"out-{n}-{interface}"
    log = work / f"bridge-{n}-{interface}.log"
    with log.open("w") as handle:  # a file, not a pipe nobody reads: SUMO's warnings could fill it
        proc = subprocess.Popen([sys.executable, "-m", "hil.cli", "bridge", str(path), "--out", str(out),
                                 "--bridge-state", state, "--bridge-command", command, "--no-emulator"],
                                stdout=subprocess.DEVNULL, stderr=handle)
    context = zmq.Context()
    sub = context.socket(zmq.SUB)
    sub.setsockopt(zmq.SUBSCRIBE, b"")
    sub.setsockopt(zmq.RCVHWM, 0)
    sub.connect(state)
    dealers = []
    for v in range(1, n + 1):
        d = context.socket(zmq.DEALER)
        d.setsockopt(zmq.ROUTING_ID, f"node-{v}".encode())
        d.setsockopt(zmq.SNDHWM, 0)
        d.setsockopt(zmq.LINGER, 0)
        d.connect(command)
        dealers.append(d)
    # Encoded up front, so the queue fills far faster than the bridge drains it.
    queued = [(d, encode_command(Command(k, v, None if v == 1 else 0.1)))
              for k in range(0, steps - 1, period) for v, d in enumerate(dealers, start=1)]
    try:
        if not sub.poll(120_000):
            raise RuntimeError(f"bridge never synced: {log.read_text()}")
        sub.recv()
        for d in dealers:
            d.send(encode_ready())
        while b"state" not in sub.recv():  # state_0: every ready counted, the clock starts
            pass
        for d, message in queued:
            d.send(message)
        proc.wait(timeout=600)
    finally:
        for s in (sub, *dealers):
            s.close(0)
        context.term()
        if proc.poll() is None:
            proc.kill()
    summary = json.loads((out / "bridge.json").read_text())
    if summary["status"] != "completed":
        raise RuntimeError(f"bridge {summary['status']}: {summary['message']}; {log.read_text()[-2000:]}")
    return summary["steps_per_s"]


def bare_libsumo_steps_per_s(n: int, steps: int, work: Path) -> float:
    """SUMO alone: one setSpeed and three reads (speed, position, acceleration) per vehicle per step."""
    import libsumo

    from sumo_bridge.network import FORWARD_EDGE, Placement, build_highway, sumo_id, write_routes

    net = build_highway(work / f"bare{n}", 1500.0, 2)
    routes = write_routes(work / f"bare{n}" / "r.rou.xml",
                          [Placement(v, (FORWARD_EDGE,), 20 + 15 * n - 15 * (v - 1), 0, 10.0) for v in range(1, n + 1)],
                          5.0)
    libsumo.start(["sumo", "-n", str(net), "-r", str(routes), "--step-length", "0.001", "--no-step-log", "true"])
    libsumo.simulationStep()
    ids = [sumo_id(v) for v in range(1, n + 1)]
    for s in ids:
        libsumo.vehicle.setSpeedMode(s, 0)
    vehicle = libsumo.vehicle
    t0 = time.perf_counter()
    for k in range(steps):
        for s in ids:
            vehicle.setSpeed(s, 10.0 + 1e-4 * k)
        libsumo.simulationStep()
        for s in ids:
            vehicle.getSpeed(s), vehicle.getPosition(s), vehicle.getAcceleration(s)
    rate = steps / (time.perf_counter() - t0)
    libsumo.close()
    return rate


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=4000)
    parser.add_argument("--repeats", type=int, default=3, help="libsumo runs per case (the range is printed)")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        print(f"{'vehicles':>8} {'commands':>12} {'bare libsumo':>13} {'bridge libsumo':>15} {'bridge TraCI':>13} "
              f"{'libsumo/TraCI':>14} {'bridge/bare':>12}")
        for n in (3, 8, 32):
            bare = bare_libsumo_steps_per_s(n, args.steps, work)
            for period in (10, 1):
                runs = [bridge_steps_per_s(n, args.steps, "libsumo", work, period) for _ in range(args.repeats)]
                lib = max(runs)
                traci = bridge_steps_per_s(n, max(500, args.steps // 5), "traci", work, period)
                print(f"{n:8d} {'every ' + str(period) + ' ms':>12} {bare:11.0f}/s "
                      f"{f'{min(runs):.0f}-{lib:.0f}/s':>15} {traci:11.0f}/s {lib / traci:13.1f}x {lib / bare:11.2f}",
                      flush=True)


if __name__ == "__main__":
    main()
