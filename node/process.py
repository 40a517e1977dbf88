"""One vehicle as an OS process: traffic -> sidelink baseband -> IQ front end, and back, once per 1 ms
subframe, in lockstep with the channel emulator (ARCHITECTURE.md, "the subframe cycle") or over a raw
ZMQ front end to GNU Radio and a USRP. With a bridge (sumo_bridge: SUMO or the kinematic world) the
vehicle also reads its true state_k before building TX_k and sends command_k, its controller's
acceleration decided on state_k and everything decoded up to RX_{k-1}, as soon as it has both: right
after decoding RX_{k-1} (on control steps only, k a multiple of control_period_ms; the acceleration
holds in between). So the bridge steps k -> k+1 while the emulator computes RX_k, off the
subframe's critical path (the bridge applies command_k before its step k+1).

The event log `vehicle-<id>.csv` is written as the run goes (flushed every 100 subframes and on every
exit path), so an interrupted run keeps what it had; its last row, `end`, gives the number of
subframes the vehicle fully processed. Exit codes: 0 done, 2 bad scenario or arguments,
3 the emulator or the bridge stopped answering (or broke its protocol), 130 interrupted.
"""
from __future__ import annotations

import csv
import sys
from pathlib import Path

import numpy as np

from node.config import NodeConfig
from node.traffic import PeriodicTraffic, parse_payload
from radio.iq import FrontEndTimeout, IqFormatError
from radio.numerology import numerology_for_bandwidth
from radio.sidelink.receiver import SidelinkReceiver
from radio.sidelink.transmitter import SidelinkTransmitter, make_transmission
from sumo_bridge.protocol import BridgeEnded, BridgeTimeout, ProtocolError, WorldState

STARTUP_TIMEOUT_S = 120.0  # the bridge starts SUMO and waits for every process before state_0

LOG_FIELDS = ("subframe", "event", "peer", "seq", "subchannel", "created_subframe", "rsrp_dbm")


class VehicleRadio:
    """The vehicle's functional core: packets to samples, samples to decoded packets (no sockets)."""

    def __init__(self, config: NodeConfig):
        self.config = config
        self.pool = config.pool
        numerology = numerology_for_bandwidth(config.bandwidth_mhz)
        self.transmitter = SidelinkTransmitter(numerology, self.pool)
        self.receiver = SidelinkReceiver(numerology, self.pool)
        self.traffic = PeriodicTraffic(config.node_id, config.traffic, self.pool.n_subchannels, config.seed,
                                       config.processing_latency_ms)
        self._cyclic_shifts = np.random.default_rng(np.random.SeedSequence(config.seed, spawn_key=(config.node_id, 11)))

    def transmit(self, subframe: int):
        """(samples or None, the packet sent or None) for this subframe."""
        packet = self.traffic.due(subframe)
        if packet is None:
            return None, None
        traffic = self.config.traffic
        tx = make_transmission(self.pool, packet.payload, packet.subchannel, mcs=traffic.mcs,
                               transmission_format=traffic.transmission_format,
                               pscch_cyclic_shift=int(self._cyclic_shifts.choice((0, 3, 6, 9))))
        return self.transmitter.transmit([tx], subframe % 10), packet

    def receive(self, subframe: int, samples: np.ndarray) -> list[dict]:
        """Log rows for everything decoded in one received subframe."""
        rows = []
        for d in self.receiver.receive(samples, subframe % 10).decoded:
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
                             created_subframe=created, rsrp_dbm=f"{rsrp_dbm:.1f}"))
        return rows


def controller_command(config: NodeConfig, state: WorldState):
    """The acceleration this vehicle's controller decides from state_k (None: it commands nothing)."""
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
    with log_path.open("w", newline="") as handle, front:
        log = csv.DictWriter(handle, fieldnames=LOG_FIELDS)
        log.writeheader()
        completed = 0

        def send(k: int, built=None) -> None:
            samples, packet = built if built is not None else radio.transmit(k)
            front.transmit(k, samples, power)
            if packet is not None:
                log.writerow(dict(subframe=k, event="tx", peer="", seq=packet.seq, subchannel=packet.subchannel,
                                  created_subframe=packet.created_subframe, rsrp_dbm=""))

        try:
            last = config.duration_ms - 1
            if bridge is not None:
                bridge.handshake(STARTUP_TIMEOUT_S)
                state = bridge.state(0, STARTUP_TIMEOUT_S)
            send(0)
            period = config.control_period_ms
            if bridge is not None and last > 0:
                bridge.command(0, node_id, controller_command(config, state))
            for k in range(config.duration_ms):
                # What the vehicle sends never depends on the subframe just received (a one-subframe
                # processing time, within the MAC's T1 >= 1 ms), so TX_{k+1} is built while the
                # emulator computes RX_k and goes out the moment RX_k arrives, before RX_k is decoded:
                # the emulator then computes subframe k+1 while this vehicle decodes k.
                built = None
                if k < last:
                    if bridge is not None:
                        state = bridge.state(k + 1, STARTUP_TIMEOUT_S if k == 0 else timeout_s)
                    built = radio.transmit(k + 1)
                received = front.receive(k, timeout_s)
                if built is not None:
                    send(k + 1, built)
                if received.samples is not None:
                    log.writerows(radio.receive(k, received.samples))
                if bridge is not None and k + 1 < last and (k + 1) % period == 0:
                    bridge.command(k + 1, node_id, controller_command(config, state))
                completed = k + 1
                if k % 100 == 99:
                    handle.flush()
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
        # The subframes this vehicle fully processed: an interrupted run is judged only up to there.
        log.writerow(dict(subframe=completed, event="end", peer="", seq="", subchannel="", created_subframe="", rsrp_dbm=""))
    return code
