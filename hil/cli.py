"""The `hil` command: link-level experiments (link), the testbed (run, compare, sweep) and its processes by
hand (emulator, node, bridge)."""
from __future__ import annotations

import argparse
import csv
import json
import sys
from pathlib import Path

import numpy as np


def parse_snr_list(text: str) -> list[float]:
    """'a:b:step' (inclusive) or 'x,y,z' into a list of floats."""
    try:
        if ":" in text:
            start, stop, step = (float(v) for v in text.split(":"))
            if step <= 0 or stop < start:
                raise ValueError
            return [round(v, 6) for v in np.arange(start, stop + step / 2, step)]
        return [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected START:STOP:STEP or a comma list, got {text!r}") from None


def _link_parser(sub) -> None:
    from radio.linklevel import CHANNELS, EXPERIMENTS

    p = sub.add_parser("link", help="link-level BER/BLER Monte Carlo", description="Link-level BER/BLER Monte Carlo.")
    p.add_argument("experiment", choices=EXPERIMENTS)
    p.add_argument("--snr-db", type=parse_snr_list, default=None,
                   help="SNR points: Eb/N0 for uncoded/tbcc/turbo, Es/N0 per RE for pscch/pssch "
                        "(START:STOP:STEP or a comma list; write --snr-db=-4:2:1 when it starts negative)")
    p.add_argument("--scheme", default="QPSK", choices=("QPSK", "16QAM", "64QAM"), help="uncoded modulation")
    p.add_argument("--block-size", type=int, default=None, help="K of the raw code (TBCC default 40, turbo 6144)")
    p.add_argument("--iterations", type=int, default=8, help="turbo decoder iterations")
    p.add_argument("--algorithm", default="maxlog", choices=("maxlog", "logmap"))
    p.add_argument("--mcs", type=int, default=10)
    p.add_argument("--transmission-format", type=int, default=0, choices=(0, 1),
                   help="PSSCH: 0 = Rel-14 (QPSK/16QAM), 1 = Rel-15 (64QAM, TBS scaling)")
    p.add_argument("--payload-bytes", type=int, default=None, help="PSSCH payload (default: the whole TBS)")
    p.add_argument("--subchannels", type=int, default=1, help="PSSCH length in subchannels")
    p.add_argument("--pool-subchannels", type=int, default=2)
    p.add_argument("--subchannel-size", type=int, default=26, help="RB per subchannel (paper: 26 -> 24-RB PSSCH)")
    p.add_argument("--channel", default="awgn", choices=CHANNELS)
    p.add_argument("--speed-kmh", type=float, default=0.0, help="relative speed for the Doppler at 5.9 GHz")
    p.add_argument("--doppler-spectrum", default="clarke", choices=("clarke", "v2v"),
                   help="fading Doppler spectrum: clarke (one end moving) or v2v (both, equal speeds)")
    p.add_argument("--receiver", default="estimated", choices=("estimated", "genie"),
                   help="pscch/pssch: DMRS channel estimation, or the fading generator's true channel")
    p.add_argument("--k-factor-db", type=float, default=10.0, help="Rician K factor")
    p.add_argument("--cfo-hz", type=float, default=0.0)
    p.add_argument("--delay-samples", type=int, default=0)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--min-errors", type=int, default=100, help="frame errors that end a point")
    p.add_argument("--max-frames", type=int, default=10_000, help="frames that end a point")
    p.add_argument("--min-bler", type=float, default=1e-3, help="stop the sweep after a point below this BLER")
    p.add_argument("--workers", type=int, default=None, help="processes (default: every core)")
    p.add_argument("--out", type=Path, default=Path("out/link"), help="directory for CSV, JSON and PNG")
    p.add_argument("--json", action="store_true", help="print the result as JSON on stdout (table on stderr)")
    p.add_argument("--table", type=Path, default=None,
                   help="pscch/pssch: also write the curve as a BLER table of the PHY abstraction (radio/abstraction/tables.py)")
    p.set_defaults(func=run_link)


_DEFAULT_SNR = {"uncoded": "0:12:1", "tbcc": "0:5:0.5", "turbo": "0:1.2:0.1", "pscch": "-6:4:1", "pssch": "-4:20:1"}


def run_link(args) -> int:
    from dataclasses import replace

    from tqdm import tqdm

    from hil.plots import plot_link_curve
    from radio.linklevel import LinkConfig, StopRule, config_summary, sweep
    from radio.sidelink.pool import SubchannelConfig

    try:
        pool = SubchannelConfig(n_subchannels=args.pool_subchannels, subchannel_size_rb=args.subchannel_size)
        config = LinkConfig(
            experiment=args.experiment, scheme=args.scheme, block_size=args.block_size, iterations=args.iterations,
            algorithm=args.algorithm, mcs=args.mcs, transmission_format=args.transmission_format,
            payload_bytes=args.payload_bytes, n_subchannels=args.subchannels, pool=pool, channel=args.channel,
            speed_mps=args.speed_kmh / 3.6, k_factor_db=args.k_factor_db, cfo_hz=args.cfo_hz,
            delay_samples=args.delay_samples, doppler_spectrum=args.doppler_spectrum, receiver=args.receiver,
        )
        if config.experiment in ("tbcc", "turbo") and config.k > 2000:
            config = replace(config, frames_per_batch=4)
        summary = config_summary(config)
        if config.experiment in ("pscch", "pssch") and args.payload_bytes is not None and args.payload_bytes * 8 > summary["tbs"]:
            raise ValueError(f"--payload-bytes {args.payload_bytes} exceeds the TBS of {summary['tbs']} bits")
        if args.table is not None and config.experiment not in ("pscch", "pssch"):
            raise ValueError(f"--table applies to the pscch and pssch experiments, not {config.experiment}")
    except ValueError as error:
        print(f"hil link: {error}", file=sys.stderr)
        return 2
    snrs = args.snr_db or parse_snr_list(_DEFAULT_SNR[config.experiment])
    stop = StopRule(args.min_errors, args.max_frames, args.min_bler)
    args.out.mkdir(parents=True, exist_ok=True)
    csv_path, png_path, json_path = (args.out / f"{config.experiment}.{ext}" for ext in ("csv", "png", "json"))
    table = sys.stderr if args.json else sys.stdout
    rows: list[dict] = []
    print(_describe(summary), file=table)
    print(f"{'SNR dB':>8} {'frames':>8} {'errors':>7} {'BLER':>10} {'BER':>10}", file=table)
    bar = tqdm(total=len(snrs) * stop.max_frames, unit="frame", leave=False, file=sys.stderr, dynamic_ncols=True)
    interrupted = False
    try:
        with csv_path.open("w", newline="") as handle:
            writer = None
            for result in sweep(config, snrs, args.seed, stop, args.workers, progress=bar.update):
                row = result.as_row()
                rows.append(row)
                if writer is None:
                    writer = csv.DictWriter(handle, fieldnames=list(row))
                    writer.writeheader()
                writer.writerow(row)
                handle.flush()  # an interrupted run keeps every finished point
                if args.table is not None:
                    _write_table(args, summary, stop, rows, complete=False)
                bar.update(stop.max_frames - result.frames)
                bar.write(f"{row['snr_db']:8.2f} {row['frames']:8d} {row['frame_errors']:7d} {row['bler']:10.3e} "
                          f"{row['ber']:10.3e}", file=table)
    except KeyboardInterrupt:
        interrupted = True
        print("interrupted: keeping the points finished so far", file=sys.stderr)
    finally:
        bar.close()
    document = {"config": summary, "seed": args.seed, "points": rows, "complete": not interrupted}
    json_path.write_text(json.dumps(document, indent=2, default=float))
    if args.table is not None and rows:
        _write_table(args, summary, stop, rows, complete=not interrupted)
        print(f"wrote the BLER table {args.table}", file=table)
    if rows:
        plot_link_curve(rows, summary, png_path, _theory(config, snrs))
    print(f"wrote {csv_path}, {json_path}" + (f", {png_path}" if rows else ""), file=table)
    if args.json:
        print(json.dumps(document, default=float))
    return 130 if interrupted else 0


def _write_table(args, summary: dict, stop, rows: list[dict], complete: bool) -> None:
    from radio.abstraction.tables import write_link_table

    write_link_table(args.table, summary, args.seed, stop.max_frames, stop.min_frame_errors, rows, complete)


def _describe(s: dict) -> str:
    parts = [f"experiment {s['experiment']}", f"channel {s['channel']}"]
    if "tbs" in s:
        parts.append(f"MCS {s['mcs']} {s['modulation']} TBS {s['tbs']} bits on {s['n_prb']} PRB (rate {s['code_rate']:.3f})")
    if "shannon_snr_db" in s:
        parts.append(f"Shannon bound {s['shannon_snr_db']:.2f} dB")
    return ", ".join(parts)


def _theory(config, snrs) -> dict:
    """Reference curves drawn with the measurement: the exact Gray-QAM BER over AWGN."""
    if config.experiment != "uncoded" or config.channel != "awgn":
        return {}
    from radio.theory import gray_qam_ber

    grid = np.linspace(min(snrs), max(snrs), 100)
    return {f"{config.scheme} theory": (grid, [gray_qam_ber(e, config.scheme) for e in grid])}


def _run_parser(sub) -> None:
    p = sub.add_parser("run", help="launch the multi-process testbed for a scenario",
                       description="Spawn the channel emulator and every vehicle process, supervise them, "
                                   "and write a run directory.")
    p.add_argument("scenario", type=Path)
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="scenario override (repeatable)")
    p.add_argument("--out", type=Path, default=None, help="run directory (default runs/<name>-<time>)")
    p.add_argument("--gui", action="store_true", help="watch a SUMO world in sumo-gui (TraCI; needs a display)")
    p.add_argument("--yes", action="store_true",
                   help="start the run even if its processes need more memory than the machine has available")
    p.set_defaults(func=run_testbed)


def run_testbed(args) -> int:
    import time

    from tqdm import tqdm

    from hil.launcher import run_scenario
    from hil.scenario import ScenarioError, load

    import os

    if args.gui:
        if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
            print("hil run: --gui needs a display (DISPLAY is not set)", file=sys.stderr)
            return 2
        args.set = [*args.set, "world.gui=true"]
    try:
        scenario = load(args.scenario, args.set)
        if args.gui and scenario.world.kind != "sumo":
            raise ScenarioError("--gui: the scenario has no SUMO world (world.kind)")
    except ScenarioError as error:
        print(f"hil run: {error}", file=sys.stderr)
        return 2
    if scenario.world.kind != "none":  # a leader profile the world's acceleration limits cut short
        from sumo_bridge.profiles import clipping_notice

        for v in scenario.world_spec().vehicles:
            note = clipping_notice(v.profile, v.accel_limits_mps2) if v.profile is not None else None
            if note:
                print(f"hil run: note: vehicle {v.vehicle}: {note}", file=sys.stderr)
    from hil.launcher import memory_shortfall

    shortfall = memory_shortfall(scenario)
    if shortfall and not args.yes:
        print(f"hil run: {shortfall}; refusing to start them (--yes to start anyway)", file=sys.stderr)
        return 2
    run_dir = args.out or Path("runs") / f"{scenario.name}-{time.strftime('%Y%m%d-%H%M%S')}"
    bar = tqdm(total=scenario.run.duration_ms, unit="subframe", file=sys.stderr, dynamic_ncols=True)
    last = [0]

    def progress(done: int) -> None:
        bar.update(done - last[0])
        last[0] = done

    started = time.monotonic()
    outcome = run_scenario(args.scenario, args.set, scenario, run_dir, progress)
    bar.close()
    wall_s = time.monotonic() - started
    m = outcome.metrics or {}
    print(f"{outcome.message}: {m.get('subframes_done', 0)} subframes in {wall_s:.1f} s; run directory {run_dir}")
    if m.get("attempts"):
        print(f"PRR {m['prr']:.3f} over {m['attempts']} receptions; losses {m['losses']}; "
              f"busy subframes {m['occupancy']['busy_subframe_fraction']:.3f}")
    if m.get("status"):
        print(status_table(m["status"]))
    if m.get("formation"):
        from hil.uav import formation_table

        print(formation_table(m["formation"]))
    return outcome.exit_code


def status_table(status: dict) -> str:
    """The platoon application's figures per follower, one line each."""
    lines = [f"{status['mode']}: follower  status pkt/s  tx/s (msg/s)  error mean / p95 / max  aligned  gap shortfall m"]
    for f, s in status["followers"].items():
        lines.append(f"{'':>{len(status['mode']) + 2}}{f:>8} {s['status_packets_per_s']:13.1f} {s['all_packets_per_s']:5.1f} "
                     f"({s['messages_per_s']:5.1f})   {s['error_mean']:6.3f} / {s['error_p95']:5.3f} / {s['error_max']:5.3f} {s['aligned_fraction']:8.3f}"
                     f" {s['max_gap_shortfall_m']:15.3f}")
    return "\n".join(lines)


def _compare_parser(sub) -> None:
    p = sub.add_parser("compare", help="compare the platoon figures of finished runs (e.g. predictive vs baseline)",
                       description="Print one table of the application figures of run directories.")
    p.add_argument("runs", type=Path, nargs="+", help="run directories (each with a metrics.json)")
    p.set_defaults(func=run_compare)


def run_compare(args) -> int:
    header = (f"{'run':<24} {'mode':<10} {'follower':>8} {'status/s':>9} {'tx/s':>7} {'msg/s':>7} {'err mean':>9} "
              f"{'err p95':>8} {'err max':>8} {'gap short m':>11}  losses (half duplex, collision, channel)")
    print(header)
    for run in args.runs:
        try:
            metrics = json.loads((run / "metrics.json").read_text())
        except (OSError, ValueError) as error:
            print(f"hil compare: {run}: no readable metrics.json ({error})", file=sys.stderr)
            return 2
        status = metrics.get("status")
        if not status:
            print(f"hil compare: {run}: the run has no platoon application figures", file=sys.stderr)
            return 2
        losses = metrics.get("losses", {})
        for f, s in status["followers"].items():
            print(f"{run.name:<24} {status['mode']:<10} {f:>8} {_num(s['status_packets_per_s'], 9, 1)} "
                  f"{_num(s['all_packets_per_s'], 7, 1)} {_num(s['messages_per_s'], 7, 1)} {_num(s['error_mean'], 9, 3)} {_num(s['error_p95'], 8, 3)} "
                  f"{_num(s['error_max'], 8, 3)} {_num(s['max_gap_shortfall_m'], 11, 3)}  "
                  f"{losses.get('half_duplex', 0)}, {losses.get('collision', 0)}, {losses.get('channel', 0)}")
    return 0


def _num(value, width: int, decimals: int) -> str:
    """A figure of metrics.json right-aligned; null (no data: written for NaN) as '-'."""
    return f"{'-':>{width}}" if value is None else f"{value:{width}.{decimals}f}"


def _process_parser(sub) -> None:
    p = sub.add_parser("node", help="run one vehicle process by hand", add_help=False)
    p.set_defaults(func=None, entry="node")
    p = sub.add_parser("emulator", help="run the channel emulator process by hand", add_help=False)
    p.set_defaults(func=None, entry="emulator")
    p = sub.add_parser("bridge", help="run the SUMO / kinematic-world bridge process by hand", add_help=False)
    p.set_defaults(func=None, entry="bridge")


DEFAULT_BRIDGE_STATE = "tcp://127.0.0.1:5570"
DEFAULT_BRIDGE_COMMAND = "tcp://127.0.0.1:5571"


def add_bridge_arguments(parser: argparse.ArgumentParser) -> None:
    """The bridge's two addresses, the same flags on every process that talks to it."""
    parser.add_argument("--bridge-state", default=DEFAULT_BRIDGE_STATE, help="the bridge's state PUB address")
    parser.add_argument("--bridge-command", default=DEFAULT_BRIDGE_COMMAND, help="the bridge's command ROUTER address")


def bridge_main(argv: list[str]) -> int:
    """`hil bridge SCENARIO [--set k=v ...] [--out DIR] [--bridge-state A] [--bridge-command B] [--no-emulator]`."""
    from hil.scenario import ScenarioError, load
    from sumo_bridge.bridge import BridgeSettings, run_bridge

    parser = argparse.ArgumentParser(prog="hil bridge", description="Run the bridge: SUMO or the kinematic world.")
    parser.add_argument("scenario", type=Path)
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="scenario override")
    parser.add_argument("--out", type=Path, default=None, help="results directory (default out/<scenario name>)")
    add_bridge_arguments(parser)
    parser.add_argument("--no-emulator", action="store_true", help="do not wait for an emulator (vehicles only)")
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:
        return 2 if exc.code else 0
    try:
        scenario = load(args.scenario, args.set)
        if scenario.world.kind == "none":
            raise ScenarioError("world.kind: the scenario has no world for a bridge to run ('sumo', 'kinematics' or 'trace')")
    except ScenarioError as error:
        print(f"hil bridge: error: {error}", file=sys.stderr)
        return 2
    settings = BridgeSettings(duration_ms=scenario.run.duration_ms, state_address=args.bridge_state,
                              command_address=args.bridge_command, mode=scenario.run.mode,
                              peer_timeout_s=scenario.run.peer_timeout_s,
                              trajectory_every_ms=scenario.world.trajectory_every_ms,
                              control_period_ms=scenario.world.control_period_ms, emulator=not args.no_emulator)
    return run_bridge(scenario.world_spec(), settings, args.out or Path("out") / scenario.name)


def node_main(argv: list[str]) -> int:
    """`hil node SCENARIO --id N [--emulator ADDRESS] [--out DIR] [--set key=value ...]`."""
    import signal

    from hil.scenario import ScenarioError, load
    from node.process import run_node

    parser = argparse.ArgumentParser(prog="hil node", description="Run one vehicle process.")
    parser.add_argument("scenario", type=Path)
    parser.add_argument("--id", type=int, required=True, help="vehicle id in the scenario")
    parser.add_argument("--emulator", default="tcp://127.0.0.1:5560", help="the emulator's ZMQ address")
    parser.add_argument("--frontend", choices=("emulator", "raw"), default="emulator",
                        help="raw: srsRAN/GNU Radio raw ZMQ IQ instead of the emulator (see docs/gnuradio.md)")
    parser.add_argument("--raw-tx", default="tcp://127.0.0.1:5555", help="raw: REP address this vehicle binds for TX")
    parser.add_argument("--raw-rx", default=None, help="raw: REP address (e.g. GNU Radio's REP Sink) to pull RX from")
    parser.add_argument("--out", type=Path, default=Path("."), help="directory for the event log")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="scenario override")
    add_bridge_arguments(parser)
    args = parser.parse_args(argv)
    try:
        scenario = load(args.scenario, args.set)
        config = scenario.node_config(args.id)
    except ScenarioError as error:
        print(f"hil node: {error}", file=sys.stderr)
        return 2

    def terminate(*_):
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, terminate)
    from radio.iq import EmulatorFrontEnd, RawZmqFrontEnd, routing_id
    from radio.numerology import numerology_for_bandwidth

    numerology = numerology_for_bandwidth(config.bandwidth_mhz)
    spin_s = scenario.spin_wait_s()
    try:
        if args.frontend == "raw":
            front = RawZmqFrontEnd(args.raw_tx, args.raw_rx, numerology=numerology)
        else:
            front = EmulatorFrontEnd(config.node_id, args.emulator, numerology=numerology, spin_s=spin_s)
    except (ValueError, OSError) as error:
        print(f"hil node: {error}", file=sys.stderr)
        return 2
    bridge = None
    if scenario.world.kind != "none":
        from sumo_bridge.protocol import BridgePeer

        bridge = BridgePeer(args.bridge_state, args.bridge_command, routing_id(config.node_id), spin_s=spin_s)
    return run_node(config, front, args.out, bridge)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] in ("node", "emulator", "bridge"):
        from hil.lifetime import die_with_parent

        die_with_parent()  # started by `hil run`: stop when the launcher dies, however it dies
    # The process entries parse their own arguments, so `hil node --help` shows theirs.
    if argv and argv[0] == "node":
        return node_main(argv[1:])
    if argv and argv[0] == "emulator":
        from hil.emulator import emulator_main

        return emulator_main(argv[1:])
    if argv and argv[0] == "bridge":
        return bridge_main(argv[1:])
    parser = argparse.ArgumentParser(prog="hil", description="Predictive wireless HIL testbed over LTE-V2X sidelink.")
    sub = parser.add_subparsers(dest="command", required=True)
    _link_parser(sub)
    _run_parser(sub)
    _compare_parser(sub)
    from hil.sweep import add_sweep_parser

    add_sweep_parser(sub)
    from hil.plots_platoons import add_platoons_parser

    add_platoons_parser(sub)
    from hil.uav import add_uav_parser

    add_uav_parser(sub)
    from hil.aoi import add_aoi_parser

    add_aoi_parser(sub)
    from hil.smart import add_smart_parser

    add_smart_parser(sub)
    from hil.thres import add_thres_parser

    add_thres_parser(sub)
    _process_parser(sub)
    args = parser.parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
