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
subframes the vehicle fully processed. With a world, the bridge's `present` says when the vehicle is on
the road: off it, the process keeps the lockstep (a SILENT TX every subframe, the emulator's answer
read and ignored) and logs only its `enter`/`leave` rows (node.stack.VehicleStack.set_present). With the application, `status-<id>.csv` logs the statuses
every ms and `app-<id>.json` the packet counts and MAC events at the end. Exit codes: 0 done, 2 bad scenario or arguments,
3 the emulator or the bridge stopped answering (or broke its protocol), 130 interrupted.
"""
from __future__ import annotations

import csv
import json
import sys
from pathlib import Path

import numpy as np

from hil.lifetime import signal_behind
from node.config import NodeConfig
from node.eventlog import LOG_FIELDS, end_row, tx_row
from node.mac import warm_up as warm_up_mac
from node.stack import STATUS_FIELDS, STATUS_HEADER, VehicleStack, status_text
from radio.iq import FrontEndTimeout, IqFormatError
from radio.numerology import numerology_for_bandwidth
from radio.sidelink.receiver import SidelinkReceiver
from radio.sidelink.transmitter import SidelinkTransmitter, make_transmission
from sumo_bridge.protocol import BridgeEnded, BridgeTimeout, ProtocolError, WorldState

__all__ = ["LOG_FIELDS", "STATUS_FIELDS", "VehicleRadio", "run_node", "warm_up_one_at_first"]

STARTUP_TIMEOUT_S = 120.0  # the bridge starts SUMO and waits for every process before state_0


class VehicleRadio:
    """The IQ vehicle: its stack (node.stack.VehicleStack) over the sidelink transmitter and receiver.
    Packets to samples, samples to decoded packets; no sockets."""

    def __init__(self, config: NodeConfig):
        self.config = config
        self.stack = VehicleStack(config)
        self.pool = config.pool
        self.app, self.mac, self.outbox = self.stack.app, self.stack.mac, self.stack.outbox
        numerology = numerology_for_bandwidth(config.bandwidth_mhz)
        self.transmitter = SidelinkTransmitter(numerology, self.pool)
        self.receiver = SidelinkReceiver(numerology, self.pool)

    def warm_up(self) -> None:
        """Send and decode one throw-away subframe in this vehicle's format and run a throw-away MAC,
        touching no traffic, MAC or application state: numba loads its compiled code on a function's
        first call (~0.25 s for the transmitter and receiver), which belongs to start-up, not to the
        first subframes of the run."""
        if self.mac is not None:
            warm_up_mac(self.mac.config, self.mac.n_subchannels)
        traffic = self.config.traffic
        n_subchannels = self.config.mac.subchannels_per_tx if self.mac is not None else 1
        tx = make_transmission(self.pool, b"", 0, n_subchannels=n_subchannels, mcs=traffic.mcs,
                               transmission_format=traffic.transmission_format)
        self.receiver.receive(self.transmitter.transmit([tx], 0), 0)

    def transmit(self, subframe: int, state: WorldState | None = None):
        """(samples or None, the packet sent or None) for this subframe."""
        tx, packet = self.stack.next_transmission(subframe, state)
        if tx is None:
            return None, None
        return self.transmitter.transmit([tx], subframe % 10), packet

    def hear(self, subframe: int, received, deliver_k: int | None = None) -> list[dict]:
        """One subframe from the front end (radio.iq.Received) through the stack: samples are decoded; an
        idle subframe (nobody on air) is sensed at the noise floor the emulator states; a subframe the
        vehicle transmitted in (half duplex) is not sensed at all."""
        if received.samples is not None:
            reception = self.receiver.receive(received.samples, subframe % 10)
        elif self.mac is not None and received.idle and received.noise_power_dbm is not None:
            reception = self.receiver.receive_idle(10.0 ** (received.noise_power_dbm / 10.0))
        else:
            reception = None
        return self.stack.hear(subframe, reception, deliver_k)

    def receive(self, subframe: int, samples: np.ndarray, deliver_k: int | None = None) -> list[dict]:
        """Log rows for everything decoded in one received subframe of samples (VehicleStack.hear)."""
        return self.stack.hear(subframe, self.receiver.receive(samples, subframe % 10), deliver_k)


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
    if status_handle is not None:
        status_handle.write(STATUS_HEADER)
    with log_path.open("w", newline="") as handle, front:
        log = csv.DictWriter(handle, fieldnames=LOG_FIELDS)
        log.writeheader()
        completed = 0
        state = None
        row = None  # this vehicle's row in the bridge's states

        def tell_presence(k: int) -> None:
            """The bridge's `present` of state_k to the stack (its enter/leave row) before TX_k is built."""
            entry = radio.stack.set_present(k, bool(state.present[row]))
            if entry is not None:
                log.writerow(entry)

        def send(k: int, built=None) -> None:
            samples, packet = built if built is not None else radio.transmit(k, state)
            front.transmit(k, samples, power)
            if packet is not None:
                log.writerow(tx_row(k, packet))

        try:
            last = config.duration_ms - 1
            pipelined = getattr(front, "pipelined", False)
            warm_up_one_at_first(radio, out_dir)
            if bridge is not None:
                bridge.handshake(STARTUP_TIMEOUT_S)
                state = bridge.state(0, STARTUP_TIMEOUT_S)
                row = state.index(node_id)
                tell_presence(0)
            send(0)
            if status_handle is not None:
                status_handle.write(status_text(radio.stack.status_rows(0)))
            period = config.control_period_ms
            if bridge is not None and last > 0:
                bridge.command(0, node_id, radio.stack.command(state))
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
                        tell_presence(k + 1)
                    built = radio.transmit(k + 1, state)
                    if pipelined:  # the emulator takes TX_{k+1} while it computes RX_k
                        send(k + 1, built)
                        built = None
                # RX_0 waits for every vehicle's warm-up (the emulator waits as long for their TX_0).
                received = front.receive(k, max(timeout_s, STARTUP_TIMEOUT_S) if k == 0 else timeout_s)
                if built is not None:
                    send(k + 1, built)
                # The application hears RX_k in ms k+1, the ms it last stepped (at the end: k itself).
                deliver_k = k + 1 if k < last else k
                log.writerows(radio.hear(k, received, deliver_k))
                if status_handle is not None and k < last:
                    status_handle.write(status_text(radio.stack.status_rows(k + 1)))
                if bridge is not None and k + 1 < last and (k + 1) % period == 0:
                    bridge.command(k + 1, node_id, radio.stack.command(state))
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
        except SystemError as error:  # Ctrl-C inside a compiled kernel's call back into Python
            if signal_behind(error, (KeyboardInterrupt,)) is None:
                raise
            code = 130
        finally:
            if bridge is not None:
                bridge.close()
            if status_handle is not None:
                status_handle.close()
        # The subframes this vehicle fully processed: an interrupted run is judged only up to there.
        log.writerow(end_row(completed))
    summary = radio.stack.summary(completed)
    if summary is not None:
        (out_dir / f"app-{node_id}.json").write_text(json.dumps(summary, indent=2))
    return code
