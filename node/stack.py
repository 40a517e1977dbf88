"""One vehicle's per-subframe stack, at either level of detail (ARCHITECTURE.md, "Two levels of detail,
one vehicle"): what it puts on air in ms k and what it makes of what it heard. No sockets and no PHY.

The IQ vehicle (node.process.VehicleRadio) turns `next_transmission`'s SidelinkTransmission into
samples and its receiver's SubframeReception back; the system level (hil/system.py) passes the same
objects through the PHY abstraction instead. Traffic comes from the platoon application (node.app; or
the UAV formation's, node.formation, in the kinematic world: same contract, its own frame kinds;
scheduled by the Mode 4 MAC, node.mac, through node.outbox) when the vehicle has one, else from the
periodic generator (node.traffic: its own subchannel, or through the MAC with traffic.scheduler = "mac").
"""
from __future__ import annotations

import dataclasses
import sys

import numpy as np

from node.app import VehicleApp
from node.config import NodeConfig
from node.eventlog import cbr_row, presence_row, rsrp_texts, rsrp_to_dbm
from node.formation import FormationApp, FormationConfig
from node.mac import SpsMac, sensing_report
from node.outbox import Outbox
from node.traffic import HEADER_BYTES, Packet, PeriodicTraffic, parse_payload, payload_header
from radio.sidelink import pssch
from radio.sidelink.pscch import PSCCH_CYCLIC_SHIFTS
from radio.sidelink.transmitter import SidelinkTransmission, make_transmission
from sumo_bridge.protocol import WorldState

__all__ = ["VehicleStack", "STATUS_FIELDS", "STATUS_HEADER", "CBR_EVERY_MS", "status_text"]

CYCLIC_SHIFT_BLOCK = 64
CBR_EVERY_MS = 100  # a vehicle with a MAC logs its channel busy ratio this often (a "cbr" row)

# status-<id>.csv (with an application): the statuses every ms; vehicle-<id>.csv: node.eventlog.
STATUS_FIELDS = ("k", "vehicle", "d_m", "v_mps", "a_mps2", "d_hat_m", "v_hat_mps", "sent")
STATUS_HEADER = ",".join(STATUS_FIELDS) + "\r\n"
NEVER = 1 << 62  # a subframe no run reaches


def status_text(rows) -> str:
    """status-<id>.csv's lines of VehicleStack.status_rows (a csv file, \\r\\n line ends, as csv.writer
    writes them): the statuses to the micro-unit (µm, µm/s, µm/s^2, "%.6f"), far below any sensor's
    noise, because the shortest repr of every float cost a sixth of a multi-platoon run; the true
    status (d, v, a) and the estimate (d_hat, v_hat) are each all numbers or all empty."""
    return "".join([(f"{k},{vehicle},{d:.6f},{v:.6f},{a:.6f}," if d != "" else f"{k},{vehicle},,,,")
                    + (f"{d_hat:.6f},{v_hat:.6f},{sent}\r\n" if d_hat != "" else f",,{sent}\r\n")
                    for k, vehicle, d, v, a, d_hat, v_hat, sent in rows])


class VehicleStack:
    """Traffic or application, outbox and MAC of one vehicle; deterministic for config.seed."""

    def __init__(self, config: NodeConfig, sensing: tuple | None = None):
        """sensing: (node.mac.SensingBuffers, row) to keep the MAC's sensing window in shared buffers
        (the system level's, one row per vehicle); None: the MAC's own."""
        self.config = config
        self.pool = config.pool
        self.traffic = PeriodicTraffic(config.node_id, config.traffic, self.pool.n_subchannels, config.seed,
                                       config.processing_latency_ms)
        self._cyclic_shifts = np.random.default_rng(np.random.SeedSequence(config.seed, spawn_key=(config.node_id, 11)))
        self._shift_draws: list[int] = []  # drawn CYCLIC_SHIFT_BLOCK at a time: one draw per packet costs more
        self.app = self.mac = self.outbox = None
        self._waiting: Packet | None = None  # a generator packet the MAC has not granted yet
        self._called_from = 0  # the first subframe _scheduled_packet has not handled yet
        # On the road in subframes [on_road_from, off_road_from) (set_present): off it, the vehicle sends
        # nothing (its traffic is not generated), hears nothing and its MAC is not called.
        self.on_road_from, self.off_road_from = 0, NEVER
        if config.app is not None or config.traffic.scheduler == "mac":
            buffers, row = sensing if sensing is not None else (None, 0)
            self.mac = SpsMac(config.mac, self.pool.n_subchannels, config.seed * 65536 + config.node_id,
                              buffers, row)
        if config.app is not None:
            # The UAV formation (node.formation, kinematic world) or the platoon (node.app): same contract.
            formation = isinstance(config.app, FormationConfig)
            self.app = (FormationApp if formation else VehicleApp)(config.app, config.node_id, config.seed)
            fmt = pssch.PsschFormat.from_mcs(config.traffic.mcs, self.pool.pssch_n_prb(config.mac.subchannels_per_tx),
                                             config.traffic.transmission_format)
            self.outbox = Outbox(fmt.tbs // 8 - HEADER_BYTES, config.processing_latency_ms,
                                 name=f"vehicle {config.node_id}")
            self._seq = 0

    def next_transmission(self, subframe: int, state: WorldState | None = None
                          ) -> tuple[SidelinkTransmission | None, Packet | None]:
        """(what goes on air, the packet it carries), or (None, None), for this subframe."""
        if not self.on_road(subframe):
            return None, None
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
                               pscch_cyclic_shift=self._next_cyclic_shift())
        return tx, packet

    def _next_cyclic_shift(self) -> int:
        """The PSCCH DMRS cyclic shift of the next transmission, uniform over {0, 3, 6, 9} (36.213 §14.2.1)."""
        if not self._shift_draws:
            self._shift_draws = [PSCCH_CYCLIC_SHIFTS[i] for i in self._cyclic_shifts.integers(4, size=CYCLIC_SHIFT_BLOCK)]
            self._shift_draws.reverse()
        return self._shift_draws.pop()

    def wakeup(self, k: int) -> int | None:
        """The first subframe >= k for which `next_transmission` must be called (None: never): every
        one with an application (it steps each ms); else the traffic's next packet or the MAC's next
        reserved or one-shot subframe, whichever comes first, except that a packet which could only
        wait for the next reserved subframe (SpsMac.only_waits) is taken in that subframe, its arrival
        replayed first (_scheduled_packet). Skipping the calls in between changes nothing."""
        if not self.on_road(k):
            return None  # off the road: set_present says when it enters
        if self.app is not None:
            return k
        due = self.traffic.next_due(k)
        if self.mac is None:
            return due
        event = self.mac.next_event(k)
        if self._waiting is not None and event is None:
            return k  # a packet waits for a grant the MAC has not found yet: ask every subframe
        if due is not None and event is not None and due < event and self._waiting is None and self.mac.only_waits(due):
            return event
        return due if event is None else event if due is None else min(due, event)

    def _scheduled_packet(self, k: int):
        """(packet, grant) or (None, None): the generator's packet waits for the subframe and
        subchannel the MAC grants (a newer packet replaces one still waiting, as in the MAC). The
        arrivals of the subframes skipped since the last call (wakeup let a caller skip them: they only
        wait) are handed over first, in order, as those calls would have."""
        d = self.traffic.next_due(max(self._called_from, self.on_road_from))
        while d is not None and d < k:
            late = self.traffic.due(d)
            self._waiting = late
            if self.mac.grant(d, len(late.payload)) is not None:
                raise RuntimeError(f"vehicle {self.config.node_id}: a packet of subframe {d} skipped by wakeup was granted")
            d = self.traffic.next_due(d + 1)
        self._called_from = k + 1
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

    def command(self, state: WorldState):
        """The acceleration this vehicle's controller decides from state_k (None: it commands nothing). A
        platoon follower applies what its leader last sent it."""
        config, app = self.config, self.app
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

    def summary(self, completed: int) -> dict | None:
        """app-<id>.json: the application's packet counts and MAC events (None without an application)."""
        app, outbox = self.app, self.outbox
        if app is None:
            return None
        summary = {"vehicle": self.config.node_id, "leader": app.is_leader, "mode": app.config.mode,
                   "sent": app.sent,  # application messages, by kind
                   "on_air": {"transmissions": outbox.transmissions, "frames": outbox.frames,
                              "dropped_stale": outbox.dropped_stale, "dropped_too_large": outbox.dropped_too_large},
                   "rejected": app.rejected, "lost_statuses": app.lost_statuses,
                   "first_command_ms": app.first_command_ms,
                   "mac": dataclasses.asdict(self.mac.stats), "ms_completed": completed}
        if isinstance(app, FormationApp):
            summary.update(app.summary())
        elif not app.is_leader and app.config.mode != "baseline":
            summary["source"] = {"calibrations_confirmed": app.source.confirmed, "switches": app.source.switches,
                                 "repairs": app.source.repairs}
        elif app.is_leader:
            summary["destination"] = dict(app.destination.received)
        if app.supervisor is not None:  # SMART's supervision node: Algorithm 1's intervals
            summary["supervision"] = [{"ms": k, "cost_m": cost, "collisions": n, "m": m}
                                      for k, cost, n, m in app.supervisor.history]
        elif app.m is not None:
            summary["smart_m"] = app.m  # the auxiliary cost the follower last heard
        return summary

    def hear(self, subframe: int, reception, deliver_k: int | None = None) -> list[dict]:
        """Log rows for one subframe's reception (radio.sidelink.receiver.SubframeReception, from the IQ
        receiver or the abstraction; None when the vehicle transmitted: half duplex, nothing sensed).
        The MAC senses it (an idle subframe too, at its noise floor, so 36.213 §14.1.1.6 step 8 averages
        S-RSSI over every sensed subframe) and, with an application, its frames reach it in ms deliver_k."""
        if not self.on_road(subframe):
            return []
        rows = []
        if self.mac is not None and subframe % CBR_EVERY_MS == 0 and subframe:
            rows.append(cbr_row(subframe, self.mac.channel_busy_ratio(subframe)))  # k-100 .. k-1, before k's sensing
        if reception is None:
            return rows
        if self.mac is not None:
            self.mac.observe_mw(subframe, *sensing_report(reception))
        if self.app is not None:
            self.deliver(subframe if deliver_k is None else deliver_k, reception)
        for d in reception.decoded:
            rsrp_text = rsrp_texts([rsrp_to_dbm(d.pssch_rsrp)])[0]
            if d.transport_block is None:
                self.crc_failure(subframe)
                rows.append(dict(subframe=subframe, event="pssch_crc_fail", peer="", seq="", subchannel=d.subchannel,
                                 created_subframe="", rsrp_dbm=rsrp_text))
                continue
            origin = parse_payload(np.packbits(d.transport_block).tobytes())
            if origin is None:
                continue  # a packet that is not ours: nothing to match it to
            sender, seq, created = origin
            rows.append(dict(subframe=subframe, event="rx", peer=sender, seq=seq, subchannel=d.subchannel,
                             created_subframe=created, rsrp_dbm=rsrp_text, n_subchannels=d.n_subchannels))
        return rows

    def crc_failure(self, k: int) -> None:
        """An SCI decoded in ms k whose PSSCH failed its CRC: the application hears of it (SMART's
        supervision node counts it as a collision, node.smart.supervision)."""
        if self.app is not None:
            self.app.on_crc_failure(k)

    def set_present(self, k: int, present: bool) -> dict | None:
        """Whether the vehicle is on the road in subframe k (the world's `present`, told in increasing k
        before TX_k is built): its `enter` or `leave` row when that changes (node.eventlog), else None.
        At k = 0 a vehicle off the road logs `leave`. One stay on the road per run: a vehicle enters
        once (with an empty sensing window: the MAC heard nothing while it was away) and leaves once
        (its reservations simply stop being used); entering again is an error."""
        if present == self.on_road(k):
            return None
        if present:
            if self.off_road_from < k:
                raise ValueError(f"vehicle {self.config.node_id} enters the road again at subframe {k}: "
                                 "a vehicle has one stay on the road per run")
            self.on_road_from, self.off_road_from = k, NEVER
        elif k == 0:
            self.on_road_from = NEVER  # not yet on the road
        else:
            self.off_road_from = k
        return presence_row(k, present)

    def on_road(self, k: int) -> bool:
        """On the road in subframe k (as far as set_present has been told)."""
        return self.on_road_from <= k < self.off_road_from

    def status_rows(self, k: int) -> list[tuple]:
        """status-<id>.csv's rows of ms k (with an application): none while off the road."""
        return self.app.log_rows(k) if self.on_road(k) else []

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
            frames = self.app.split_frames(data[HEADER_BYTES:])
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
