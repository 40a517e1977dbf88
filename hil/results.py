"""Run metrics from the vehicles' event logs: packet reception ratio by distance, losses by cause,
channel occupancy.

Every transmission (sender, subframe, subchannels, seq) is judged at every other vehicle: received;
lost to half duplex (the receiver was itself on air in that subframe); lost to a collision (another
vehicle transmitted on any of the same subchannels in the same subframe: allocations of L_subCH
subchannels overlap anywhere, not only in their first); or lost to the channel (path loss,
shadowing, fading, noise). Causes are attributed in that order, so a collision loss is one where the
overlap existed, whatever its strength.
"""
from __future__ import annotations

import csv
import math
from collections import defaultdict
from pathlib import Path

import numpy as np

DISTANCE_BIN_M = 50.0


def _read_log(path: Path) -> list[dict]:
    """The rows of a CSV log; a last line cut off mid-write (a process killed with SIGKILL) is dropped."""
    text = path.read_text()
    if text and not text.endswith("\n"):
        text = text[:text.rfind("\n") + 1]
    return [row for row in csv.DictReader(text.splitlines()) if None not in row.values()]


def json_safe(value):
    """`value` with every NaN or infinite float replaced by None, so json.dumps(allow_nan=False) writes
    standard JSON (null) rather than the bare NaN a JSON parser refuses."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    if isinstance(value, np.generic):
        return json_safe(value.item())
    return value


def _position_lookup(scenario, run_dir: Path):
    """position(vehicle, k) -> (3,) array: from the bridge's trajectory.csv when a world moved the
    vehicles (the latest row at or before k), else the scenario's constant velocity."""
    vehicles = {v.id: v for v in scenario.vehicles}
    path = run_dir / "trajectory.csv"
    if scenario.world.kind == "none" or not path.exists():
        return lambda vehicle, k: np.array(vehicles[vehicle].position_at(k))
    rows = defaultdict(list)
    for row in _read_log(path):
        rows[int(row["vehicle"])].append((int(row["k"]), float(row["x_m"]), float(row["y_m"]), float(row["z_m"])))
    tables = {v: np.array(r) for v, r in rows.items()}

    def position(vehicle: int, k: int) -> np.ndarray:
        table = tables.get(vehicle)
        if table is None:
            return np.array(vehicles[vehicle].position_at(k))
        i = max(0, int(np.searchsorted(table[:, 0], k, side="right")) - 1)
        return table[i, 1:]

    return position


def _heard_until(logs: dict, done: int) -> dict:
    """{vehicle: first subframe its log cannot vouch for} for the vehicles that died without their
    `end` row (SIGKILL): a log is flushed in batches, and a vehicle writes its TX_{k+1} row before its
    RX_k rows, so of a log whose last row is subframe m only the receptions of subframes before m - 1
    are surely all there. Judging the dead vehicle up to the emulator's count instead invented losses
    (issue 10: two "channel" losses, PRR 0.998 for a perfect link)."""
    out = {}
    for node, rows in logs.items():
        if any(r["event"] == "end" for r in rows):
            continue
        last = max((int(r["subframe"]) for r in rows), default=0)
        out[node] = min(done, max(0, last - 1))
    return out


def compute_metrics(scenario, run_dir: Path, subframes_done: int | None = None) -> dict:
    """metrics.json content from `vehicle-<id>.csv` logs in run_dir (missing logs count as empty).
    Only subframes the emulator completed are judged: in an interrupted run, a vehicle may have logged
    a transmission whose receivers never got to log theirs."""
    done = scenario.run.duration_ms if subframes_done is None else subframes_done
    ids = [v.id for v in scenario.vehicles]
    position = _position_lookup(scenario, run_dir)
    logs = {node: _read_log(run_dir / f"vehicle-{node}.csv") for node in ids if (run_dir / f"vehicle-{node}.csv").exists()}
    for rows in logs.values():  # a vehicle stopped mid-subframe may not have logged what it received
        done = min([done] + [int(r["subframe"]) for r in rows if r["event"] == "end"])
    heard_until = _heard_until(logs, done)
    transmissions = []  # (sender, subframe, subchannel, seq, n_subchannels)
    received = set()  # (receiver, sender, seq)
    crc_failures = 0
    for node, rows in logs.items():
        for row in rows:
            if int(row["subframe"]) >= done:
                continue
            if row["event"] == "tx":
                transmissions.append((node, int(row["subframe"]), int(row["subchannel"]), int(row["seq"]),
                                      int(row.get("n_subchannels") or 1)))  # logs before the column: one
            elif row["event"] == "rx":
                received.add((node, int(row["peer"]), int(row["seq"])))
            elif row["event"] == "pssch_crc_fail":
                crc_failures += 1
    on_air = defaultdict(list)  # subframe -> [(sender, first subchannel, n_subchannels)]
    for sender, k, sub, _, n in transmissions:
        on_air[k].append((sender, sub, n))
    outcomes = {"received": 0, "half_duplex": 0, "collision": 0, "channel": 0}
    by_bin = defaultdict(lambda: [0, 0])  # bin -> [received, attempts]
    for sender, k, sub, seq, n in transmissions:
        p_s = position(sender, k)
        for receiver in ids:
            if receiver == sender or k >= heard_until.get(receiver, done):
                continue
            distance = float(np.linalg.norm(p_s - position(receiver, k)))
            b = int(distance // DISTANCE_BIN_M)
            by_bin[b][1] += 1
            if (receiver, sender, seq) in received:
                outcomes["received"] += 1
                by_bin[b][0] += 1
            elif any(other == receiver for other, _, _ in on_air[k]):
                outcomes["half_duplex"] += 1
            elif any(other != sender and s < sub + n and sub < s + m for other, s, m in on_air[k]):
                outcomes["collision"] += 1
            else:
                outcomes["channel"] += 1
    attempts = sum(outcomes.values())
    duration = done
    n_sub = scenario.radio.n_subchannels
    busy = len(on_air)
    return {
        "vehicles": len(ids),
        "subframes_judged": duration,
        "transmissions": len(transmissions),
        "attempts": attempts,
        "prr": outcomes["received"] / attempts if attempts else math.nan,
        "losses": {k: v for k, v in outcomes.items() if k != "received"},
        "pssch_crc_failures": crc_failures,
        "prr_by_distance": [
            {"from_m": b * DISTANCE_BIN_M, "to_m": (b + 1) * DISTANCE_BIN_M, "attempts": n, "prr": r / n}
            for b, (r, n) in sorted(by_bin.items())
        ],
        "occupancy": {
            "busy_subframe_fraction": busy / duration if duration else math.nan,
            "mean_transmitters_per_subframe": len(transmissions) / duration if duration else math.nan,
            "subchannel_utilisation": sum(t[4] for t in transmissions) / (duration * n_sub) if duration else math.nan,
        },
    }


def _column(rows: list[dict], name: str) -> np.ndarray:
    return np.array([float(r[name]) if r[name] != "" else math.nan for r in rows])


def compute_status_metrics(scenario, run_dir: Path) -> dict | None:
    """The platoon application's figures (paper §3-4), per follower: OTA status packets per second,
    channel use (`all_packets_per_s`: its MAC transmissions per second, the `tx` rows of its
    vehicle log; `messages_per_s`: the application messages they carried, of every kind), the
    leader's status recovery error |d_hat - d| + |v_hat - v| (mean, 95th percentile, max; the l1
    norm of the threshold test), the share of ms at which leader and follower hold the same estimate,
    and the largest shortfall from the desired gap (the minimum safe distance of §4) over the 1 ms
    true gaps of its status log, from the first ms it had a command from the leader on
    (`gap_shortfall_from_ms`; before it, SUMO drove the vehicle, not the platoon: the start-up).
    The leader's own transmissions and messages per second are under "leader_channel"."""
    if scenario.app.mode == "none":
        return None
    import json

    platoon = scenario.app_platoon()
    leader = platoon[0]
    leader_path = run_dir / f"status-{leader}.csv"
    if not leader_path.exists():
        return None
    by_vehicle = defaultdict(list)
    for row in _read_log(leader_path):
        by_vehicle[int(row["vehicle"])].append(row)
    out = {"mode": scenario.app.mode, "leader": leader, "followers": {}}
    seconds = len(by_vehicle[platoon[1]]) / 1000 if len(platoon) > 1 else 0
    out["leader_channel"] = _channel_use(run_dir, leader, seconds)
    for follower in platoon[1:]:
        path = run_dir / f"status-{follower}.csv"
        if not path.exists():
            continue
        mine = _read_log(path)
        theirs = {int(r["k"]): r for r in by_vehicle[follower]}
        rows = [(r, theirs[int(r["k"])]) for r in mine if int(r["k"]) in theirs and theirs[int(r["k"])]["d_hat_m"] != ""]
        true = [r for r, _ in rows]
        seen = [t for _, t in rows]
        d, v = _column(true, "d_m"), _column(true, "v_mps")
        d_hat, v_hat = _column(seen, "d_hat_m"), _column(seen, "v_hat_mps")
        error = np.abs(d_hat - d) + np.abs(v_hat - v)
        aligned = np.sum((_column(true, "d_hat_m") == d_hat) & (_column(true, "v_hat_mps") == v_hat))
        app_path = run_dir / f"app-{follower}.json"
        app = json.loads(app_path.read_text()) if app_path.exists() else {}
        sent = app.get("sent", {})
        seconds = len(mine) / 1000
        from_ms = app.get("first_command_ms")
        from_ms = 0 if from_ms is None else from_ms
        gaps = [float(r["d_m"]) for r in mine if int(r["k"]) >= from_ms]
        shortfall = scenario.control.desired_gap_m - min(gaps) if gaps else math.nan
        use = _channel_use(run_dir, follower, seconds)
        out["followers"][str(follower)] = {
            "status_packets_per_s": sent.get("status", 0) / seconds if seconds else math.nan,
            "all_packets_per_s": use["transmissions_per_s"],
            "messages_per_s": use["messages_per_s"],
            "sent": sent,
            "error_mean": float(error.mean()) if error.size else math.nan,
            "error_p95": float(np.percentile(error, 95)) if error.size else math.nan,
            "error_max": float(error.max()) if error.size else math.nan,
            "aligned_fraction": float(aligned / len(rows)) if rows else math.nan,
            "max_gap_shortfall_m": float(shortfall),
            "gap_shortfall_from_ms": from_ms,
        }
    return out


def _channel_use(run_dir: Path, vehicle: int, seconds: float) -> dict:
    """A vehicle's MAC transmissions (its log's `tx` rows) and application messages (app-<id>.json)
    per second over the `seconds` its status log covers."""
    import json

    log = run_dir / f"vehicle-{vehicle}.csv"
    app = run_dir / f"app-{vehicle}.json"
    tx = sum(1 for r in _read_log(log) if r["event"] == "tx" and int(r["subframe"]) < seconds * 1000) if log.exists() else 0
    messages = sum(json.loads(app.read_text())["sent"].values()) if app.exists() else 0
    return {"transmissions_per_s": tx / seconds if seconds else math.nan,
            "messages_per_s": messages / seconds if seconds else math.nan}
