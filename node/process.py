"""One vehicle as an OS process: traffic -> sidelink baseband -> IQ front end, and back, once per 1 ms
subframe, in lockstep with the channel emulator (ARCHITECTURE.md, "the subframe cycle") or over a raw
ZMQ front end to GNU Radio and a USRP. With a bridge (sumo_bridge: SUMO or the kinematic world) the
vehicle also reads its true state_k before building TX_k and sends command_k, its controller's
acceleration decided on state_k and everything decoded up to RX_{k-1}, as soon as it has both: right
after decoding RX_{k-1} (on control steps only, k a multiple of control_period_ms; the acceleration
holds in between). So the bridge steps k -> k+1 while the emulator computes RX_k, off the
subframe's critical path (the bridge applies command_k before its step k+1).

What goes on air comes from the platoon application (node.app: parallel communications at a
follower, recovery and CACC at the leader) scheduled by the Mode 4 MAC (node.mac: grant before
TX_k, sensing after RX_k, an IDLE RX_k at the noise floor; RX_k's frames reach the application
in ms k+1; node.outbox between them), or from the periodic
generator (node.traffic), on its own subchannel or through the MAC.

The event log `vehicle-<id>.csv` is written as the run goes (flushed every 100 subframes and on every
exit path), so an interrupted run keeps what it had; its last row, `end`, gives the number of
subframes the vehicle fully processed. With the application, `status-<id>.csv` logs the statuses
every ms and `app-<id>.json` the packet counts and MAC events at the end. Exit codes: 0 done, 2 bad scenario or arguments,
3 the emulator or the bridge stopped answering (or broke its protocol), 130 interrupted.
"""
from __future__ import annotations

import csv
import dataclasses
import json
import sys
from pathlib import Path

import numpy as np

from node.config import NodeConfig
from node.app import VehicleApp, split_frames
from node.mac import SpsMac, sensing_report
from node.outbox import Outbox
from node.traffic import HEADER_BYTES, Packet, PeriodicTraffic, parse_payload, payload_header
from radio.iq import FrontEndTimeout, IqFormatError
from radio.numerology import numerology_for_bandwidth
from radio.sidelink.receiver import SidelinkReceiver
from radio.sidelink import pssch
from radio.sidelink.transmitter import SidelinkTransmitter, make_transmission
from sumo_bridge.protocol import BridgeEnded, BridgeTimeout, ProtocolError, WorldState

STARTUP_TIMEOUT_S = 120.0  # the bridge starts SUMO and waits for every process before state_0

LOG_FIELDS = ("subframe", "event", "peer", "seq", "subchannel", "created_subframe", "rsrp_dbm", "n_subchannels")
STATUS_FIELDS = ("k", "vehicle", "d_m", "v_mps", "a_mps2", "d_hat_m", "v_hat_mps", "sent")


class VehicleRadio:
    """The vehicle's functional core: packets to samples, samples to decoded packets (no sockets).

    Traffic comes from the platoon application (node.app, scheduled by the Mode 4 MAC, node.mac) when
    the scenario has one, else from the periodic generator (node.traffic, which picks its own
    subchannel)."""

    def __init__(self, config: NodeConfig):
        self.config = config
        self.pool = config.pool
        numerology = numerology_for_bandwidth(config.bandwidth_mhz)
        self.transmitter = SidelinkTransmitter(numerology, self.pool)
        self.receiver = SidelinkReceiver(numerology, self.pool)
        self.traffic = PeriodicTraffic(config.node_id, config.traffic, self.pool.n_subchannels, config.seed,
                                       config.processing_latency_ms)
        self._cyclic_shifts = np.random.default_rng(np.random.SeedSequence(config.seed, spawn_key=(config.node_id, 11)))
        self.app = self.mac = None
        self._waiting: Packet | None = None  # a generator packet the MAC has not granted yet
        if config.app is not None or config.traffic.scheduler == "mac":
            self.mac = SpsMac(config.mac, self.pool.n_subchannels, config.seed * 65536 + config.node_id)
        if config.app is not None:
            self.app = VehicleApp(config.app, config.node_id, config.seed)
            fmt = pssch.PsschFormat.from_mcs(config.traffic.mcs, self.pool.pssch_n_prb(config.mac.subchannels_per_tx),
                                             config.traffic.transmission_format)
            self.outbox = Outbox(fmt.tbs // 8 - HEADER_BYTES, config.processing_latency_ms,
                                 name=f"vehicle {config.node_id}")
            self._seq = 0

    def warm_up(self) -> None:
        """Send and decode one throw-away subframe in this vehicle's format, touching no traffic, MAC or
        application state: numba loads its compiled code on a function's first call (~0.25 s for the
        transmitter and receiver), which belongs to start-up, not to the first subframes of the run."""
        traffic = self.config.traffic
        n_subchannels = self.config.mac.subchannels_per_tx if self.mac is not None else 1
        tx = make_transmission(self.pool, b"", 0, n_subchannels=n_subchannels, mcs=traffic.mcs,
                               transmission_format=traffic.transmission_format)
        self.receiver.receive(self.transmitter.transmit([tx], 0), 0)

    def transmit(self, subframe: int, state: WorldState | None = None):
        """(samples or None, the packet sent or None) for this subframe."""
        grant = None
        if self.app is not None:
            packet, grant = self._app_packet(subframe, state)
        elif self.mac is not None:
            packet, grant = self._scheduled_packet(subframe)
        else:
            packet = self.traffic.due(subframe)
        if packet is None:
            return None, None
        traffic = self.config.traffic
        tx = make_transmission(self.pool, packet.payload, packet.subchannel, mcs=traffic.mcs,
                               n_subchannels=packet.n_subchannels,
                               transmission_format=traffic.transmission_format,
                               priority=grant.priority if grant else 0,
                               reservation_ms=grant.reservation_ms if grant else 0,
                               pscch_cyclic_shift=int(self._cyclic_shifts.choice((0, 3, 6, 9))))
        return self.transmitter.transmit([tx], subframe % 10), packet

    def _scheduled_packet(self, k: int):
        """(packet, grant) or (None, None): the generator's packet waits for the subframe and
        subchannel the MAC grants (a newer packet replaces one still waiting, as in the MAC)."""
        new = self.traffic.due(k)
        if new is not None:
            self._waiting = new
        grant = self.mac.grant(k, len(new.payload) if new is not None else None)
        if grant is None or self._waiting is None:
            return None, None
        p, self._waiting = self._waiting, None
        return Packet(p.sender, p.seq, p.created_subframe, grant.subchannel, p.payload, grant.n_subchannels), grant

    def _app_packet(self, k: int, state: WorldState):
        """(packet, grant) or (None, None): the application's frames of ms k join the outbox
        (node.outbox: latency, staleness, one repeat per transmission, leftovers re-announced to the
        MAC), and go on air, as many as fit one transport block, when the MAC grants a subframe."""
        sent, grant = self.outbox.take(k, self.app.step(k, state), self.mac)
        if sent is None:
            return None, None
        self.app.on_sent(k, sent.frames)
        packet = Packet(self.config.node_id, self._seq, sent.created_ms, grant.subchannel,
                        payload_header(self.config.node_id, self._seq, sent.created_ms) + b"".join(sent.frames),
                        grant.n_subchannels)
        self._seq += 1
        return packet, grant

    def deliver(self, k: int, reception) -> None:
        """The application frames of one received subframe, delivered in ms k."""
        if self.app is None:
            return
        for d in reception.decoded:
            if d.transport_block is not None:
                self.deliver_block(k, np.packbits(d.transport_block).tobytes())

    def deliver_block(self, k: int, data: bytes) -> None:
        """One decoded transport block's frames to the application in ms k. Whatever the bytes, nothing
        escapes but a line on stderr: a malformed packet or frame is dropped, naming what was wrong."""
        origin = parse_payload(data)
        if origin is None:
            return
        try:
            frames = split_frames(data[HEADER_BYTES:])
        except ValueError as error:
            print(f"vehicle {self.config.node_id}: dropped a malformed packet from vehicle {origin[0]}: {error}",
                  file=sys.stderr)
            return
        for kind, body in frames:
            try:
                self.app.on_frame(k, kind, body, origin[0])
            except ValueError as error:
                print(f"vehicle {self.config.node_id}: dropped a frame from vehicle {origin[0]}: {error}",
                      file=sys.stderr)

    def hear(self, subframe: int, received, deliver_k: int | None = None) -> list[dict]:
        """One subframe from the front end (radio.iq.Received): samples are decoded (`receive`); an idle
        subframe (nobody on air) still reaches the MAC's sensing, at the noise floor the emulator
        states, so 36.213 §14.1.1.6 step 8 averages S-RSSI over every sensed subframe, not only busy ones."""
        if received.samples is not None:
            return self.receive(subframe, received.samples, deliver_k)
        if self.mac is not None and received.idle and received.noise_power_dbm is not None:
            idle = self.receiver.receive_idle(10.0 ** (received.noise_power_dbm / 10.0))
            self.mac.observe(subframe, *sensing_report(idle))
        return []

    def receive(self, subframe: int, samples: np.ndarray, deliver_k: int | None = None) -> list[dict]:
        """Log rows for everything decoded in one received subframe; with an application, its frames
        are delivered to it in ms deliver_k and the MAC senses the subframe."""
        rows = []
        reception = self.receiver.receive(samples, subframe % 10)
        if self.mac is not None:
            self.mac.observe(subframe, *sensing_report(reception))
        if self.app is not None:
            self.deliver(subframe if deliver_k is None else deliver_k, reception)
        for d in reception.decoded:
            rsrp_dbm = 10 * np.log10(d.pssch_rsrp) if d.pssch_rsrp > 0 else float("-inf")
            if d.transport_block is None:
                rows.append(dict(subframe=subframe, event="pssch_crc_fail", peer="", seq="", subchannel=d.subchannel,
                                 created_subframe="", rsrp_dbm=f"{rsrp_dbm:.1f}"))
                continue
            origin = parse_payload(np.packbits(d.transport_block).tobytes())
            if origin is None:
                continue  # a packet that is not ours: nothing to match it to
            sender, seq, created = origin
            rows.append(dict(subframe=subframe, event="rx", peer=sender, seq=seq, subchannel=d.subchannel,
                             created_subframe=created, rsrp_dbm=f"{rsrp_dbm:.1f}", n_subchannels=d.n_subchannels))
        return rows


WARM_LOCK = ".warm-up.lock"
WARM_DONE = ".warm-up.done"


def warm_up_one_at_first(radio: VehicleRadio, out_dir: Path) -> None:
    """`radio.warm_up()`, the first vehicle of a run directory alone, the others after it, together.

    With numba's cache cold (a fresh install, an edited kernel) a warm-up compiles for ~20 s; 32
    vehicles doing that at once on 2 cores would take ~6 min and outlast the emulator's start-up
    timeout. One compiles and caches, the rest then load the cache (~1 s each) in parallel. With a warm
    cache the first holds the others back by ~0.3 s. The lock files are removed by the launcher."""
    import fcntl

    done = out_dir / WARM_DONE
    with (out_dir / WARM_LOCK).open("a") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # released when the file closes
        first = not done.exists()
        if first:
            radio.warm_up()
            done.touch()
    if not first:
        radio.warm_up()


def controller_command(config: NodeConfig, state: WorldState, app: VehicleApp | None = None):
    """The acceleration this vehicle's controller decides from state_k (None: it commands nothing). A
    platoon follower applies what its leader last sent it."""
    if app is not None and not app.is_leader:
        return app.accel_mps2
    if config.controller is None:
        return None
    me = state.index(config.node_id)
    front = int(state.front[me])
    if config.world_kind == "kinematics":  # free 3-D motion: a vector command
        if front < 0:
            return (0.0, 0.0, 0.0)
        ahead = state.index(front)
        return config.controller.accel_vector(float(state.gap_m[me]), state.position_m[ahead] - state.position_m[me],
                                              state.velocity_mps[me], state.velocity_mps[ahead])
    if front < 0:
        return 0.0
    return config.controller.accel(float(state.gap_m[me]), float(state.speed_mps[me]),
                                   float(state.speed_mps[state.index(front)]))


def run_node(config: NodeConfig, front, out_dir: Path, bridge=None) -> int:
    """The process loop over any IQ front end (radio.iq.FrontEnd: the emulator's, or raw ZMQ to GNU
    Radio / a USRP), with a sumo_bridge.protocol.BridgePeer if a world moves the vehicles; it closes
    the front end (and the bridge peer) when it ends."""
    node_id = config.node_id
    radio = VehicleRadio(config)
    out_dir.mkdir(parents=True, exist_ok=True)
    power = config.tx_power_dbm
    timeout_s = config.peer_timeout_s
    log_path = out_dir / f"vehicle-{node_id}.csv"
    code = 0
    status_handle = (out_dir / f"status-{node_id}.csv").open("w", newline="") if radio.app else None
    status_log = None
    if status_handle is not None:
        status_log = csv.writer(status_handle)
        status_log.writerow(STATUS_FIELDS)
    with log_path.open("w", newline="") as handle, front:
        log = csv.DictWriter(handle, fieldnames=LOG_FIELDS)
        log.writeheader()
        completed = 0
        state = None

        def send(k: int, built=None) -> None:
            samples, packet = built if built is not None else radio.transmit(k, state)
            front.transmit(k, samples, power)
            if packet is not None:
                log.writerow(dict(subframe=k, event="tx", peer="", seq=packet.seq, subchannel=packet.subchannel,
                                  created_subframe=packet.created_subframe, rsrp_dbm="",
                                  n_subchannels=packet.n_subchannels))

        try:
            last = config.duration_ms - 1
            pipelined = getattr(front, "pipelined", False)
            warm_up_one_at_first(radio, out_dir)
            if bridge is not None:
                bridge.handshake(STARTUP_TIMEOUT_S)
                state = bridge.state(0, STARTUP_TIMEOUT_S)
            send(0)
            if status_log is not None:
                status_log.writerows(radio.app.log_rows(0))
            period = config.control_period_ms
            if bridge is not None and last > 0:
                bridge.command(0, node_id, controller_command(config, state, radio.app))
            for k in range(config.duration_ms):
                # What the vehicle sends never depends on the subframe just received (a one-subframe
                # processing time, within the MAC's T1 >= 1 ms), so TX_{k+1} is built and, to the
                # emulator (which keeps it for k+1), sent while the emulator computes RX_k; to a raw
                # front end it goes the moment RX_k arrives. Either way RX_k is decoded after, while
                # the emulator computes subframe k+1.
                built = None
                if k < last:
                    if bridge is not None:
                        state = bridge.state(k + 1, STARTUP_TIMEOUT_S if k == 0 else timeout_s)
                    built = radio.transmit(k + 1, state)
                    if pipelined:  # the emulator takes TX_{k+1} while it computes RX_k
                        send(k + 1, built)
                        built = None
                received = front.receive(k, timeout_s)
                if built is not None:
                    send(k + 1, built)
                # The application hears RX_k in ms k+1, the ms it last stepped (at the end: k itself).
                deliver_k = k + 1 if k < last else k
                log.writerows(radio.hear(k, received, deliver_k))
                if status_log is not None and k < last:
                    status_log.writerows(radio.app.log_rows(k + 1))
                if bridge is not None and k + 1 < last and (k + 1) % period == 0:
                    bridge.command(k + 1, node_id, controller_command(config, state, radio.app))
                completed = k + 1
                if k % 100 == 99:
                    handle.flush()
                    if status_handle is not None:
                        status_handle.flush()
        except FrontEndTimeout as error:
            print(f"vehicle {node_id}: {error}; stopping", file=sys.stderr)
            code = 3
        except IqFormatError as error:
            print(f"vehicle {node_id}: bad message from the emulator: {error}; stopping", file=sys.stderr)
            code = 3
        except (BridgeTimeout, BridgeEnded, ProtocolError) as error:
            print(f"vehicle {node_id}: {error}; stopping", file=sys.stderr)
            code = 3
        except KeyboardInterrupt:
            code = 130
        finally:
            if bridge is not None:
                bridge.close()
            if status_handle is not None:
                status_handle.close()
        # The subframes this vehicle fully processed: an interrupted run is judged only up to there.
        log.writerow(dict(subframe=completed, event="end", peer="", seq="", subchannel="", created_subframe="", rsrp_dbm=""))
    if radio.app is not None:
        app, outbox = radio.app, radio.outbox
        summary = {"vehicle": node_id, "leader": app.is_leader, "mode": app.config.mode,
                   "sent": app.sent,  # application messages, by kind
                   "on_air": {"transmissions": outbox.transmissions, "frames": outbox.frames,
                              "dropped_stale": outbox.dropped_stale, "dropped_too_large": outbox.dropped_too_large},
                   "rejected": app.rejected, "lost_statuses": app.lost_statuses,
                   "first_command_ms": app.first_command_ms,
                   "mac": dataclasses.asdict(radio.mac.stats), "ms_completed": completed}
        if not app.is_leader and app.config.mode == "predictive":
            summary["source"] = {"calibrations_confirmed": app.source.confirmed, "switches": app.source.switches,
                                 "repairs": app.source.repairs}
        elif app.is_leader:
            summary["destination"] = dict(app.destination.received)
        (out_dir / f"app-{node_id}.json").write_text(json.dumps(summary, indent=2))
    return code
