"""The channel emulator: every vehicle's TX_k in, every vehicle's RX_k out, one 1 ms subframe at a time.

Two layers (ARCHITECTURE.md, "Functional core, thin shell"):

- `EmulatorCore` maps one subframe's transmissions and the vehicles' positions to what each vehicle
  receives. No socket, clock or file inside; deterministic for a seed.
- `run_emulator` is the process: a ZMQ ROUTER the vehicles' `radio.iq.EmulatorFrontEnd` DEALERs talk
  to, the lockstep (or paced) subframe clock, and the results files.

Channel of one subframe (`EmulatorCore.step`)
---------------------------------------------
Every transmitter i's samples are brought to its tx_power_dbm (`EmulatorCore._bounded`, from
`radio.channel.link.mean_and_peak_mw`: mean power over the part before the guard symbol; sample amplitudes in sqrt(mW); the factor is folded into
each link's gain rather than applied to a copy). Each ordered link i -> j (j not transmitting) then
reads like a GNU Radio flowgraph:

    gain (path loss + shadowing) -> fading -> propagation delay -> CFO -> sum over i -> + noise

- Path loss, shadowing, fading, propagation delay, CFO and half duplex are the scene's
  (`radio.channel.scene.ChannelScene`, built from `Scenario.channel_spec()`), the same code the system
  level uses: path loss of the scenario's model, reciprocal Gudmundson shadowing seeded with run.seed,
  one `FadingChannel` per ordered link (rayleigh, rician with channel.k_factor_db, or the TS 36.101 B.2
  epa/eva/etu; f_d from the velocities at the start of the run, fixed for the run, Clarke's or the
  V2V spectrum), the delay |p_i - p_j| / c in fractional samples (integer shift plus windowed sinc,
  `radio.channel.link`), and f = (ppm_i - ppm_j) 1e-6 f_c, its phase a function of the absolute
  sample index subframe * n_subframe + n, so it runs on continuously across subframes.
- Delay, CFO, gain and the sum are one pass per link: a `LinkPath` per ordered link (it keeps the
  delay history, and grows it when a link's delay outgrows it), equal to DelayLine then apply_cfo.
- Superposition: the links' outputs add, so two transmitters on the same resource collide physically
  and the receiver's decoder (not the emulator) decides what survives.
- Noise: complex white Gaussian noise of noise_power_dbm(sample rate, radio.noise_figure_db) per
  receiver. Drawing 61,440 normals costs ~590 us, more than a whole active link, so the emulator draws
  a bank of NOISE_BANK_SAMPLES once per run (seeded by run.seed) and gives each (receiver, subframe) a
  window of it at an offset and one of the 8 symmetries of the circular Gaussian (sign, conjugate,
  times j), both from a hash of (seed, receiver, subframe): independent of call order and of who else
  is on air. Simplification: two subframes' windows overlap with probability ~2 n / bank (1.5 %), so
  noise is not strictly independent across subframes; within a subframe it is white and Gaussian.

Half duplex: a vehicle that transmits in the subframe receives nothing (`Reception.half_duplex`).
IDLE: a receiver that hears nobody gets no samples and no noise is generated (`Reception.idle`); the
receiver knows it holds noise at noise_power_dbm. "Hears nobody" includes the case below.

Skipped links: a receiver's links are sorted by mean received power (tx power - path loss -
shadowing) and, from the weakest up, links are skipped while their summed power stays at least
SKIP_BELOW_NOISE_DB = 30 dB below the noise floor: everything left out adds at most 0.004 dB to the
noise, whatever the number of vehicles. A receiver whose links are all skipped is answered IDLE.

Continuity: a link's fading and delay lines carry the tail of one subframe into the next only when
the link is evaluated in both (the transmitter on air both times); otherwise the next evaluation
starts from silence. A sidelink subframe ends with its 2,192-sample guard symbol (20 MHz), longer
than the delay spread of any fading profile and than the propagation delay of any link under 21 km,
so for sidelink signals nothing is lost.

Processing latency (vehicle.processing_latency_ms) is the node's business, not the emulator's.

Cost (benchmarks/bench_emulator.py, one core of the 2-core development machine, 20 MHz): a subframe
nobody hears costs ~10-35 µs; a receiving vehicle costs ~25 µs for its noise window plus ~130-250 µs
per link it hears (AWGN with delay and CFO: the 32-tap fractional delay is ~60 µs of the ~85 µs
`LinkPath` pass, the rest is Python per link and per subframe). 3 vehicles with one on air take
~0.5 ms per subframe, 8 with one ~1.4 ms, 32 with four ~17 ms: lockstep runs are slower than real time
at the larger sizes, which lockstep allows and paced mode reports.

The process (`run_emulator`)
----------------------------
Binds a ZMQ ROUTER at `address` (default tcp://127.0.0.1:5560; a non-loopback address is bound with a
warning) and prints `listening <endpoint>` on stdout. For k = 0 .. run.duration_ms - 1:

1. Collect TX_k from every vehicle: native multipart [header, samples] (radio.iq.native) from the
   DEALER whose routing id is b"node-<id>" (`radio.iq.routing_id`). The routing id and the header's
   node field must name the same scenario vehicle. A TX_{k+1} that arrives while the emulator is at
   k is kept for subframe k+1 (vehicles send it before they have RX_k, which it never depends on, so
   the emulator never waits a round trip); anything later than k+1 means the vehicle lost lockstep.
2. Compute RX_k with `EmulatorCore.step` (positions from `position_at`, constant velocity, or from
   the bridge's state_k when the scenario has a world).
3. Send RX_k to every vehicle: samples with noise_power_dbm, or IDLE (nobody heard, and also to a
   vehicle that transmitted: it heard nothing) with noise_power_dbm and no samples. In lockstep each
   RX_k goes out the moment it is computed (`EmulatorCore.receptions`), so the first receivers decode
   while the emulator computes the rest; paced mode holds them all until the deadline.

Rules:
- A malformed message (decode raises IqFormatError; a TX flagged IDLE; a tx_power_dbm outside
  MIN_TX_POWER_DBM..MAX_TX_POWER_DBM; routing id and header node disagree) is rejected: one line on
  stderr naming the sender and the field, a count by reason in emulator.json ("format:<field>",
  "node_mismatch"), and the vehicle is silent for this subframe; the run goes on. A second TX_k from
  a vehicle is rejected ("duplicate") and the first one kept.
  A message from a routing id that is no scenario vehicle is rejected the same way ("unknown_node")
  and never answered.
- What a transmitter may put on air is bounded (`EmulatorCore._bounded`): a TX whose highest sample,
  brought to its tx power, is more than PEAK_MARGIN_DB (30 dB) above radio.tx_power_dbm is muted (the
  vehicle is on air, half duplex, radiating nothing) and counted as "on_air:peak"; samples too large
  for the float32 filters are brought to their power in float64 first. An RX that would not be finite
  is never sent ("rx:not_finite", IDLE instead). No frame larger than a subframe is taken
  (zmq.MAXMSGSIZE); rejections are logged in full the first 10 times per reason, then every 1000th
  (radio.iq.rejections); zmq handshakes are counted ("connections", "extra_connections": a second
  claim of a routing id, whose messages zmq drops silently, shows there).
- A stale TX (subframe k' < k, e.g. left over from a node's retry) is dropped with a warning
  ("stale_subframe"); a future one (k' > k) means the node lost lockstep: the run ends (exit 4).
- A vehicle that has not sent TX_k within run.peer_timeout_s ends the run (exit 3) with a message
  naming the missing vehicle ids. For subframe 0 the wait is at least STARTUP_TIMEOUT_S = 120 s, since
  every vehicle process first imports and warms up its radio stack (32 of them on a shared 2-core
  machine take tens of seconds; with numba's cache cold the first compiles for ~20 s before the rest
  load it, node.process.warm_up_one_at_first).
- Paced mode (run.mode = "paced"): the clock t0 starts when the last TX_0 has arrived; subframe k's
  replies are held until t0 + (k + 1) ms (time.monotonic). A subframe whose replies are ready after
  that deadline is sent at once and counted late; the count and the worst lateness are reported, and
  later deadlines do not move (lateness is never absorbed). Lockstep mode never waits on the clock.
- Waiting for TX (and for the bridge's state) spins for up to Scenario.spin_wait_s() before it blocks
  (run.wait; `radio.iq.spin_until_readable` says why).
- SIGINT (Ctrl-C) or SIGTERM in the main thread, or a set `stop_event`: stop at the next subframe
  boundary (or while waiting for TX), write the results, close the socket with linger 0.

Results in out_dir: `occupancy.csv` (subframe, transmitters as space-separated ids, n_on_air; one row
per subframe with at least one transmitter, flushed every OCCUPANCY_FLUSH_ROWS rows and at the end)
and, at the end of every run including failed ones, `emulator.json` (status, exit code, subframes
completed, late subframes and worst lateness, rejected messages by reason, compute cost). Cost: mean
and max µs of `EmulatorCore.step` per subframe, mean µs per idle subframe (nobody heard anything) and
per subframe with links, and µs per active link = the total step time of subframes with links divided
by the number of links evaluated in them (so it includes the receivers' noise and the transmitters'
scaling).

stdout: `progress <k>` (k subframes done) every run.progress_every_ms subframes, `done <k>` at the end.

Exit codes: 0 completed (or stopped by stop_event), 1 crashed (an unexpected exception: status
"crashed", the exception in the message and its traceback on stderr), 2 bad scenario or arguments, 3 a vehicle timed out,
4 a vehicle lost lockstep, 5 the address cannot be bound, 130 SIGINT, 143 SIGTERM.
"""
from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import math
import os
import signal
import sys
import threading
import time
import traceback
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hil.lifetime import signal_behind
from hil.scenario import Scenario, ScenarioError, VehicleConfig, load
from radio.channel.link import (
    FILTER_SAFE_AMPLITUDE,
    PEAK_MARGIN_DB,
    LinkPath,
    amplitude_gain,
    dbm_to_mw,
    mean_and_peak_mw,
)
from radio.channel.scene import SKIP_BELOW_NOISE_DB, ChannelScene
from radio.iq.frontend import routing_id, say, spin_until_readable
from radio.iq.native import max_message_bytes
from radio.iq.rejections import RejectionLog
from radio.numerology import numerology_for_bandwidth

__all__ = [
    "DEFAULT_ADDRESS",
    "EXIT_BAD_SCENARIO",
    "EXIT_BIND_FAILED",
    "EXIT_CRASHED",
    "EXIT_INTERRUPTED",
    "EXIT_LOCKSTEP_LOST",
    "EXIT_OK",
    "EXIT_PEER_TIMEOUT",
    "EXIT_TERMINATED",
    "EmulatorCore",
    "Reception",
    "SKIP_BELOW_NOISE_DB",
    "emulator_main",
    "position_at",
    "positions_at",
    "run_emulator",
]

DEFAULT_ADDRESS = "tcp://127.0.0.1:5560"
EXIT_OK = 0
EXIT_CRASHED = 1
EXIT_BAD_SCENARIO = 2
EXIT_PEER_TIMEOUT = 3
EXIT_LOCKSTEP_LOST = 4
EXIT_BIND_FAILED = 5
EXIT_INTERRUPTED = 130
EXIT_TERMINATED = 143

STARTUP_TIMEOUT_S = 120.0
CLOSE_LINGER_MS = 5000
OCCUPANCY_FLUSH_ROWS = 100
# A TX claiming a power outside this range is rejected: it would overflow float32 or mean a unit mix-up.
MIN_TX_POWER_DBM = -100.0
MAX_TX_POWER_DBM = 60.0
# SeedSequence stream tags: keep the noise and fading draws of one seed apart.
NOISE_STREAM = 0x4E4F495345  # a SeedSequence tag apart from radio.channel.scene.FADING_STREAM
NOISE_BANK_SAMPLES = 1 << 22  # 32 MB of complex64 noise, drawn once per run
# Slice of a blocking wait, so a stop request is seen within it.
_POLL_SLICE_S = 0.05


def position_at(vehicle: VehicleConfig, subframe: int) -> np.ndarray:
    """Position (m, shape (3,)) of a vehicle at subframe k (VehicleConfig.position_at, constant velocity)."""
    return np.asarray(vehicle.position_at(subframe), dtype=float)


def positions_at(vehicles, subframe: int) -> np.ndarray:
    """(N, 3) positions of the vehicles (scenario order) at subframe k, by `position_at`."""
    return np.stack([position_at(v, subframe) for v in vehicles])


@dataclass(frozen=True)
class Reception:
    """What one vehicle receives in one subframe: samples (complex64, sqrt(mW)), or none (idle / half duplex).

    `heard` lists the transmitters whose links were evaluated (not skipped), in scenario order.
    """

    samples: np.ndarray | None
    idle: bool
    half_duplex: bool
    noise_power_dbm: float
    heard: tuple[int, ...] = ()


class EmulatorCore:
    """The channel of one subframe on IQ samples: the scene's links (radio.channel.scene: path loss,
    shadowing, fading, delay, CFO, half duplex), superposition and noise.

    Built once per run from a Scenario; `step` is called once per subframe, in increasing subframe
    order (the shadowing, fading and delay states run on). See the module docstring for the model.
    """

    def __init__(self, scenario: Scenario):
        if not isinstance(scenario, Scenario):
            raise ValueError(f"scenario must be a hil.scenario.Scenario, got {type(scenario).__name__}")
        if scenario.run.seed < 0:
            raise ScenarioError(f"run.seed: must be >= 0 for the emulator's seeded channel, got {scenario.run.seed}")
        self.scenario = scenario
        self.scene = ChannelScene(scenario.channel_spec())
        self.numerology = numerology_for_bandwidth(scenario.radio.bandwidth_mhz)
        self.n_samples = self.numerology.samples_per_subframe
        self.sample_rate_hz = self.numerology.sample_rate_hz
        self.carrier_hz = self.scene.carrier_hz
        self.seed = int(scenario.run.seed)
        self.ids = self.scene.ids
        self.index = self.scene.index
        self.noise_power_dbm = self.scene.noise_power_dbm
        # The two answers without samples are the same every subframe (Reception is frozen).
        self._idle = Reception(None, idle=True, half_duplex=False, noise_power_dbm=self.noise_power_dbm)
        self._half_duplex = Reception(None, idle=False, half_duplex=True, noise_power_dbm=self.noise_power_dbm)
        # A vehicle off the road (the bridge's `present`) gets this: nothing heard, and it does not sense it.
        self._off_road = Reception(None, idle=False, half_duplex=False, noise_power_dbm=self.noise_power_dbm)
        self._noise_scale = np.float32(math.sqrt(self.scene.noise_mw / 2.0))
        self._noise_bank: np.ndarray | None = None  # drawn by prepare(), or on first use
        self.last_active_links = 0
        self.last_transmitters = 0
        # What a transmitter may put on air: no sample above the scenario's power + PEAK_MARGIN_DB.
        self.max_peak_dbm = float(scenario.radio.tx_power_dbm) + PEAK_MARGIN_DB
        self.last_rejected: list[tuple[int, str, str]] = []  # (node, reason, why) muted in the last step

    # -- input checks -------------------------------------------------------------------------------
    def _on_air(self, transmissions) -> list[tuple[int, np.ndarray | None, float, float]]:
        """(vehicle index, samples or None if all zero, tx power, amplitude scale to that power) per transmitter, scenario order."""
        if not isinstance(transmissions, dict):
            raise ValueError(f"transmissions must be a dict node id -> (samples, tx_power_dbm), got {type(transmissions).__name__}")
        out = []
        for node, entry in transmissions.items():
            if node not in self.index:
                raise ValueError(f"transmissions: node {node!r} is not a scenario vehicle (ids {list(self.ids)})")
            try:
                samples, power = entry
            except (TypeError, ValueError):
                raise ValueError(f"transmissions[{node}] must be (samples or None, tx_power_dbm)") from None
            if samples is None:
                continue
            power = float(power)
            if not math.isfinite(power):
                raise ValueError(f"transmissions[{node}]: tx_power_dbm must be finite, got {power!r}")
            x = np.asarray(samples)
            if x.shape != (self.n_samples,):
                raise ValueError(f"transmissions[{node}]: a subframe has {self.n_samples} samples, got shape {x.shape}")
            if not np.issubdtype(x.dtype, np.complexfloating):
                raise ValueError(f"transmissions[{node}]: samples must be complex, got dtype {x.dtype}")
            x = np.ascontiguousarray(x, np.complex64)
            x, scale = self._bounded(node, x, power)
            out.append((self.index[node], x, power, scale))
        out.sort(key=lambda t: t[0])
        return out

    def _bounded(self, node: int, x: np.ndarray, power_dbm: float) -> tuple[np.ndarray | None, float]:
        """(samples, amplitude scale to power_dbm) of one transmitter, within what it may put on air.

        A subframe whose highest sample, brought to its power, is more than PEAK_MARGIN_DB above the
        scenario's transmit power (a quiet allocation with a huge guard symbol, a power spike) would
        overflow the float32 sums here and at the receivers: it is muted (on air, so half duplex, but
        radiating nothing) and the reason is kept in `last_rejected` for the process to count. Samples
        too large for the float32 filters are brought to their power first (in float64).
        """
        mean_mw, peak_mw = mean_and_peak_mw(x, self.numerology)
        if mean_mw <= 0.0:
            if peak_mw > 0.0:  # nothing before the guard symbol, something in it: its scale is infinite
                self.last_rejected.append((node, "on_air:peak", "radiates only in the guard symbol"))
            return None, 0.0  # all zeros: on air (half duplex) but radiating nothing
        scale = math.sqrt(float(dbm_to_mw(power_dbm)) / mean_mw)
        peak_dbm = 10.0 * math.log10(peak_mw) + 20.0 * math.log10(scale)
        if peak_dbm > self.max_peak_dbm:
            self.last_rejected.append((node, "on_air:peak", f"a sample at {peak_dbm:.1f} dBm, above the "
                                       f"{self.max_peak_dbm:g} dBm bound (tx power + {PEAK_MARGIN_DB:g} dB)"))
            return None, 0.0
        if math.sqrt(peak_mw) > FILTER_SAFE_AMPLITUDE:
            x = (x.astype(np.complex128) * scale).astype(np.complex64)
            scale = 1.0
        return x, scale

    def prepare(self) -> None:
        """Draw the noise bank (~150 ms) and load the compiled link kernels now rather than in the first
        subframe anyone hears (the process does this while the vehicles start, so the subframe clock
        never pays for it). Touches no link state."""
        if self._noise_bank is not None:
            return
        rng = np.random.default_rng(np.random.SeedSequence((self.seed, NOISE_STREAM)))
        self._noise_bank = rng.standard_normal(2 * NOISE_BANK_SAMPLES, dtype=np.float32).view(np.complex64)
        silence = np.zeros(self.n_samples, np.complex64)
        LinkPath(1.0, self.sample_rate_hz).add_to(silence.copy(), silence, 1.5, 0, 1.0)
        mean_and_peak_mw(silence + 1, self.numerology)
        self.scene.prepare()

    def _noise(self, node: int, subframe: int) -> np.ndarray:
        """This receiver's noise for this subframe: a window of the bank, scaled (see module docstring)."""
        self.prepare()
        h = _mix64((self.seed * 0x9E3779B97F4A7C15 + node * 0xBF58476D1CE4E5B9 + subframe) & _MASK64)
        offset = h % (NOISE_BANK_SAMPLES - self.n_samples)
        window = self._noise_bank[offset:offset + self.n_samples]
        symmetry = (h >> 40) & 7
        acc = window * (self._noise_scale * _UNIT_PHASES[symmetry & 3])
        if symmetry & 4:
            np.conjugate(acc, out=acc)
        return acc

    # -- one subframe -------------------------------------------------------------------------------
    def step(self, subframe: int, transmissions: dict, positions, velocities=None, present=None) -> dict[int, Reception]:
        """Every vehicle's Reception of subframe k, given {node id: (samples | None, tx_power_dbm)} and positions.

        positions (and velocities, used only by the first call, for the fading Doppler) are (N, 3) in
        metres (m/s), rows in scenario vehicle order. Vehicles missing from `transmissions` are silent.
        present (bool (N,), None: all): the vehicles on the road; one off it is neither heard (a TX from
        it is muted and kept in last_rejected as "off_road") nor hears anything (radio.channel.scene).
        """
        return dict(self.receptions(subframe, transmissions, positions, velocities, present))

    def receptions(self, subframe: int, transmissions: dict, positions, velocities=None, present=None):
        """`step` as a generator of (node id, Reception), each receiver's as soon as it is computed.

        The process sends each RX_k the moment it is ready, so the first receivers decode while the
        emulator computes the others. Inputs are checked before the first item; the per-subframe
        counters (last_active_links) are complete once the generator is exhausted.
        """
        if isinstance(subframe, bool) or not isinstance(subframe, (int, np.integer)) or subframe < 0:
            raise ValueError(f"subframe must be an integer >= 0, got {subframe!r}")
        subframe = int(subframe)
        scene = self.scene
        pos = scene.check_positions(positions)
        scene.observe_velocities(velocities, present)
        self.last_rejected = []
        on_air = self._on_air(transmissions)
        off_road = ()
        if present is not None and not np.all(present):
            off_road = np.flatnonzero(~np.asarray(present, bool)).tolist()
            for t in on_air:
                if not present[t[0]]:  # its vehicle process disagrees with the bridge: nobody hears it
                    self.last_rejected.append((self.ids[t[0]], "off_road", "a TX while off the road"))
            on_air = [t for t in on_air if present[t[0]]]
        self.last_transmitters = len(on_air)
        self.last_active_links = 0
        transmitting = [t[0] for t in on_air]
        receivers = scene.receivers(transmitting, present)
        radiating = [t for t in on_air if t[1] is not None]
        if off_road:
            return self._off_road_first(off_road, self._answers(subframe, transmitting, receivers, None if (
                not radiating or not receivers.size) else self._links(pos, radiating, receivers)))
        if not radiating or not receivers.size:
            return self._answers(subframe, transmitting, receivers)
        return self._answers(subframe, transmitting, receivers, self._links(pos, radiating, receivers))

    def _links(self, pos, radiating, receivers):
        """(radiating, mean power, amplitude gain, delay in samples) of every (T, R) link: from the
        samples' own level to the received level."""
        scene = self.scene
        budget = scene.budget(pos, [t[0] for t in radiating], receivers, [t[2] for t in radiating])
        gain = np.array([t[3] for t in radiating])[:, None] * amplitude_gain(-budget.loss_db)
        return radiating, budget.power_mw, gain, scene.delay_samples(budget.distance_m)

    def _off_road_first(self, off_road, answers):
        """The answers of the vehicles off the road (nothing to hear: `_off_road`), then the others."""
        for j in off_road:
            yield self.ids[j], self._off_road
        yield from answers

    def _answers(self, subframe, transmitting, receivers, links=None):
        """The generator behind `receptions`: half duplex first, then each receiver (all idle if links is None)."""
        for i in transmitting:
            yield self.ids[i], self._half_duplex
        if links is None:
            for j in receivers:
                yield self.ids[j], self._idle
            return
        radiating, power_mw, gain, delay = links
        scene = self.scene
        start = subframe * self.n_samples
        for c, j in enumerate(receivers):
            keep = scene.audible(power_mw[:, c])  # scenario order: a fixed summation order
            if keep.size == 0:
                yield self.ids[j], self._idle
                continue
            acc = self._noise(self.ids[j], subframe)
            for t in keep:
                i, x = radiating[t][0], radiating[t][1]
                fading = scene.fading(i, j)
                if fading is not None:
                    x = fading.apply(x, start)
                scene.link_path(i, j).add_to(acc, x, float(delay[t, c]), start, float(gain[t, c]))
            self.last_active_links += keep.size
            heard = tuple(self.ids[radiating[t][0]] for t in keep)
            yield self.ids[j], Reception(acc, idle=False, half_duplex=False,
                                         noise_power_dbm=self.noise_power_dbm, heard=heard)


_MASK64 = (1 << 64) - 1
_UNIT_PHASES = np.array([1, 1j, -1, -1j], dtype=np.complex64)


def _mix64(z: int) -> int:
    """splitmix64's finaliser: a well-mixed 64-bit hash of an integer."""
    z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & _MASK64
    z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & _MASK64
    return z ^ (z >> 31)


# ================================================================================================
# The process
# ================================================================================================


class _Stop(Exception):
    """Ends the subframe loop: carries the exit code, status and message."""

    def __init__(self, code: int, status: str, message: str):
        super().__init__(message)
        self.code = code
        self.status = status
        self.message = message


def _is_loopback(address: str) -> bool:
    if address.startswith(("ipc://", "inproc://")):
        return True
    if not address.startswith("tcp://"):
        return False
    host = address[len("tcp://"):].rpartition(":")[0].strip("[]")
    return host in ("localhost", "::1") or host.startswith("127.")


class _EmulatorProcess:
    """State of one emulator run: the socket, the clock, the counters and the result files."""

    def __init__(self, scenario: Scenario, core: EmulatorCore, out_dir: Path, stop_event):
        import zmq

        self.zmq = zmq
        self.scenario = scenario
        self.core = core
        self.out_dir = out_dir
        self.stop_event = stop_event
        self.signal_code: int | None = None
        self.ids = core.ids
        self.routing_ids = {node: routing_id(node) for node in self.ids}
        self.by_routing_id = {rid: node for node, rid in self.routing_ids.items()}
        self.spin_s = scenario.spin_wait_s()
        self._rejections = RejectionLog(self._log)
        self.rejected = self._rejections.counts  # {reason: n}, exact; the log lines are rate-limited
        self.send_failures = 0
        self.completed = 0
        self.loop_started: float | None = None
        self.on_air_subframes = 0
        self.late = 0
        self.worst_late_s = 0.0
        self.missing: list[int] = []
        # Step cost as running figures, not a per-subframe list (that grew ~114 MB per simulated hour).
        self.step_total_us = 0.0
        self.step_max_us = 0.0
        self.step_count = 0
        self.idle_us = 0.0
        self.idle_count = 0
        self.busy_us = 0.0
        self.busy_count = 0
        self.links = 0
        self.t0: float | None = None
        self.endpoint: str | None = None
        self.context = None
        self.socket = None
        self._occupancy_file = None
        self._occupancy = None
        self._rows = 0
        self.bridge = None  # sumo_bridge.protocol.BridgePeer: positions from the bridge, not constant velocity
        self._early: dict = {}  # TX_{k+1} of vehicles one subframe ahead, collected while at k
        self._monitor = None
        self.connections = 0  # peers whose zmq handshake succeeded

    # -- logging ------------------------------------------------------------------------------------
    @staticmethod
    def _log(message: str) -> None:
        print(f"emulator: {message}", file=sys.stderr, flush=True)

    def _reject(self, reason: str, message: str) -> None:
        self._rejections(reason, message)

    # -- socket -------------------------------------------------------------------------------------
    def bind(self, address: str) -> None:
        zmq = self.zmq
        self.context = zmq.Context()
        self.socket = self.context.socket(zmq.ROUTER)
        self.socket.setsockopt(zmq.LINGER, 0)
        self.socket.setsockopt(zmq.ROUTER_MANDATORY, 1)  # a reply to a vanished node is an error, not a silent drop
        # No frame bigger than a subframe's samples: zmq drops the connection of a peer that sends one
        # (two 256 MB frames took the emulator from 207 to 725 MB; a crafted length reserved 9 GB).
        self.socket.setsockopt(zmq.MAXMSGSIZE, max_message_bytes(self.core.n_samples))
        if not _is_loopback(address):
            self._log(f"warning: binding {address}, which is not a loopback address: reachable from the network")
        try:
            self.socket.bind(address)
        except zmq.ZMQError as exc:
            raise _Stop(EXIT_BIND_FAILED, "bind_failed", f"cannot bind {address!r}: {exc}") from None
        self.endpoint = self.socket.getsockopt_string(zmq.LAST_ENDPOINT)
        # zmq keeps the first peer of a routing id and silently drops a second claim's messages, so
        # the only trace of one is its connection: every handshake is counted (read at the end).
        self._monitor = self.socket.get_monitor_socket(zmq.EVENT_HANDSHAKE_SUCCEEDED)
        say(f"listening {self.endpoint}")

    def _count_connections(self) -> None:
        if self._monitor is None:
            return
        while self._monitor.poll(0):
            self._monitor.recv_multipart()  # one event per connection handshake
            self.connections += 1
        self.socket.disable_monitor()
        self._monitor.close(0)
        self._monitor = None

    def close(self) -> None:
        if self.socket is not None:
            self._count_connections()
        if self.bridge is not None:
            self.bridge.close()
            self.bridge = None
        if self.socket is not None:
            # The last subframe's RX (8 MB for 32 vehicles) may still be queued: closing with linger 0
            # dropped it, and a vehicle then waited out its timeout for RX_{n-1}. Vanished peers'
            # messages are dropped at once whatever the linger, so this waits only for live ones.
            self.socket.close(linger=CLOSE_LINGER_MS)
            self.socket = None
        if self.context is not None:
            self.context.term()
            self.context = None

    # -- stopping -----------------------------------------------------------------------------------
    def _check_stop(self) -> None:
        if self.signal_code is not None:
            name = "SIGINT" if self.signal_code == EXIT_INTERRUPTED else "SIGTERM"
            raise _Stop(self.signal_code, "interrupted", f"{name} at subframe {self.completed}")
        if self.stop_event is not None and self.stop_event.is_set():
            raise _Stop(EXIT_OK, "stopped", f"stop requested at subframe {self.completed}")

    # -- one subframe -------------------------------------------------------------------------------
    def _handle(self, frames, k: int, pending: set[int], got: dict) -> None:
        """Take one incoming message for subframe k: record a TX_k, or reject it."""
        from radio.iq.native import IDLE, IqFormatError, decode

        rid = bytes(frames[0].bytes)
        node = self.by_routing_id.get(rid)
        if node is None:
            self._reject("unknown_node", f"rejected a message at subframe {k} from routing id {rid!r}: field "
                                         f"'routing_id' names no scenario vehicle (expected node-<id>, ids {list(self.ids)})")
            return
        sender = f"node {node} (routing id {rid.decode()})"
        try:
            header, samples = decode([f.buffer for f in frames[1:]], self._expectation)
        except IqFormatError as exc:
            self._reject(f"format:{exc.field}", f"rejected TX from {sender} at subframe {k}: field '{exc.field}': {exc}"
                                                f"{'; silent this subframe' if node in pending else ''}")
            self._silence(node, pending, got)
            return
        if header.node != node:
            self._reject("node_mismatch", f"rejected TX from {sender} at subframe {k}: field 'node' is {header.node}, "
                                          f"but the routing id says {node}")
            self._silence(node, pending, got)
            return
        if header.subframe < k:
            self._reject("stale_subframe", f"warning: dropped a stale TX from {sender}: field 'subframe' is "
                                           f"{header.subframe}, the emulator is at {k}")
            return
        if header.subframe > k + 1:
            raise _Stop(EXIT_LOCKSTEP_LOST, "lockstep_lost",
                        f"{sender} sent subframe {header.subframe} while the emulator is at {k}: it lost lockstep")
        if header.flags & IDLE:
            self._reject("format:flags", f"rejected TX from {sender} at subframe {k}: field 'flags' is IDLE, "
                                         "a TX is samples or SILENT")
            self._silence(node, pending, got)
            return
        if samples is not None and not MIN_TX_POWER_DBM <= header.tx_power_dbm <= MAX_TX_POWER_DBM:
            self._reject("format:tx_power_dbm", f"rejected TX from {sender} at subframe {k}: field 'tx_power_dbm' is "
                                                f"{header.tx_power_dbm:g}, outside {MIN_TX_POWER_DBM:g}..{MAX_TX_POWER_DBM:g} dBm")
            self._silence(node, pending, got)
            return
        entry = None if samples is None else (samples, header.tx_power_dbm)
        if header.subframe == k + 1:
            # A vehicle one subframe ahead (it sends TX_{k+1} before it has RX_k, which TX_{k+1} never
            # depends on): kept for the next subframe, so the emulator need not wait a round trip.
            if node in self._early:
                self._reject("duplicate", f"rejected TX from {sender}: field 'subframe': a second TX for subframe {k + 1}")
                return
            self._early[node] = entry
            return
        if node not in pending:
            self._reject("duplicate", f"rejected TX from {sender}: field 'subframe': a second TX for subframe {k}")
            return
        pending.discard(node)
        got[node] = entry

    def _bridge_handshake(self) -> None:
        from sumo_bridge.protocol import BridgeEnded, BridgeTimeout, ProtocolError

        try:
            self.bridge.handshake(max(STARTUP_TIMEOUT_S, self.scenario.run.peer_timeout_s))
        except (BridgeTimeout, BridgeEnded, ProtocolError) as exc:
            raise _Stop(EXIT_PEER_TIMEOUT, "bridge_failed", f"bridge: {exc}") from None

    def _bridge_state(self, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Positions, velocities and presence at subframe k (scenario order) from the bridge's state_k.
        Every vehicle has sent TX_k, so state_k is already out."""
        from sumo_bridge.protocol import BridgeEnded, BridgeTimeout, ProtocolError

        try:
            state = self.bridge.state(k, self.scenario.run.peer_timeout_s)
        except (BridgeTimeout, BridgeEnded, ProtocolError) as exc:
            raise _Stop(EXIT_PEER_TIMEOUT, "bridge_failed", f"bridge at subframe {k}: {exc}") from None
        if state.ids.tolist() != list(self.ids):
            raise _Stop(EXIT_PEER_TIMEOUT, "bridge_failed",
                        f"bridge state {k}: field 'ids' is {state.ids.tolist()}, the scenario has {list(self.ids)}")
        return state.position_m, state.velocity_mps, state.present

    @staticmethod
    def _silence(node: int, pending: set[int], got: dict) -> None:
        if node in pending:
            pending.discard(node)
            got[node] = None

    def _collect(self, k: int) -> dict:
        """TX_k of every vehicle (None for silent), waiting at most peer_timeout_s."""
        zmq = self.zmq
        got: dict = self._early
        self._early = {}
        pending = set(self.ids) - set(got)
        timeout = self.scenario.run.peer_timeout_s
        if k == 0:
            timeout = max(timeout, STARTUP_TIMEOUT_S)
        deadline = time.monotonic() + timeout
        while pending:
            self._check_stop()
            # Drain what is there before blocking: in lockstep the messages are usually all queued.
            try:
                frames = self.socket.recv_multipart(zmq.NOBLOCK, copy=False)
            except zmq.Again:
                if spin_until_readable(self.socket, self.spin_s):
                    continue
                left = deadline - time.monotonic()
                if left <= 0:
                    self.missing = sorted(pending)
                    raise _Stop(EXIT_PEER_TIMEOUT, "peer_timeout",
                                f"no TX for subframe {k} within {timeout:g} s from vehicle(s) "
                                f"{', '.join(str(m) for m in self.missing)}")
                self.socket.poll(max(1, int(min(left, _POLL_SLICE_S) * 1000)))
                continue
            self._handle(frames, k, pending, got)
        return got

    def _send(self, k: int, node: int, reception: Reception) -> None:
        from radio.iq.native import IDLE, IqHeader, encode

        zmq = self.zmq
        header = IqHeader(
            node=node, subframe=k, flags=0 if reception.samples is not None else IDLE,
            sample_rate_hz=self.core.sample_rate_hz, center_frequency_hz=self.core.carrier_hz,
            tx_power_dbm=0.0, noise_power_dbm=reception.noise_power_dbm,
        )
        try:
            frames = encode(header, reception.samples)
        except ValueError as exc:  # never put a bad message on air: the receiver gets IDLE instead
            self._reject("rx:not_finite", f"RX for node {node} at subframe {k} not sent: {exc}; sent IDLE")
            header = dataclasses.replace(header, flags=IDLE)
            frames = encode(header, None)
        try:
            # copy=True: zero-copy sends hand each buffer to pyzmq's garbage-collector thread, whose
            # wake-ups and GIL grabs made a 245 kB send take 114 µs (median; p90 630 µs) in a 3-vehicle
            # run against 54 µs (p90 70 µs) for the copy, and made the tiny IDLE sends twice as slow.
            self.socket.send_multipart([self.routing_ids[node], *frames], zmq.NOBLOCK, copy=True)
        except zmq.ZMQError as exc:  # EHOSTUNREACH (gone) or EAGAIN (not reading): its TX_{k+1} will time out
            self.send_failures += 1
            self._log(f"could not send RX for subframe {k} to node {node}: {exc}")

    def _count_cost(self, cost_us: float) -> None:
        self.step_total_us += cost_us
        self.step_max_us = max(self.step_max_us, cost_us)
        self.step_count += 1
        if self.core.last_active_links:
            self.busy_us += cost_us
            self.busy_count += 1
            self.links += self.core.last_active_links
        else:
            self.idle_us += cost_us
            self.idle_count += 1

    def _write_occupancy(self, k: int, transmitters: list[int]) -> None:
        self._occupancy.writerow([k, " ".join(str(t) for t in transmitters), len(transmitters)])
        self._rows += 1
        if self._rows % OCCUPANCY_FLUSH_ROWS == 0:
            self._occupancy_file.flush()

    def loop(self) -> None:
        from radio.iq.native import Expectation

        run = self.scenario.run
        self._expectation = Expectation(n_samples=self.core.n_samples, sample_rate_hz=self.core.sample_rate_hz)
        self._occupancy_file = (self.out_dir / "occupancy.csv").open("w", newline="")
        self._occupancy = csv.writer(self._occupancy_file)
        self._occupancy.writerow(["subframe", "transmitters", "n_on_air"])
        paced = run.mode == "paced"
        velocities = np.array([v.velocity_mps for v in self.scenario.vehicles], float)
        self.core.prepare()  # while the vehicles start up
        if self.bridge is not None:
            self._bridge_handshake()
        for k in range(run.duration_ms):
            self._check_stop()
            got = self._collect(k)
            if k == 0:
                self.loop_started = time.monotonic()  # every node is up: the subframe clock starts
            if paced and self.t0 is None:
                self.t0 = time.monotonic()
            transmissions = {node: entry for node, entry in got.items() if entry is not None}
            present = None
            if self.bridge is None:
                positions = self.scenario.positions_at(k)
            else:
                positions, velocities, present = self._bridge_state(k)
            if transmissions:
                self.on_air_subframes += 1
                self._write_occupancy(k, sorted(transmissions))
            t_start = time.perf_counter()
            answers = self.core.receptions(k, transmissions, positions, velocities, present)
            for node, reason, why in self.core.last_rejected:
                self._reject(reason, f"muted TX from node {node} at subframe {k}: field 'samples': {why}")
            if paced:
                ready = list(answers)
                cost = time.perf_counter() - t_start
                due = self.t0 + (k + 1) * 1e-3
                now = time.monotonic()
                if now > due:
                    self.late += 1
                    self.worst_late_s = max(self.worst_late_s, now - due)
                else:
                    time.sleep(due - now)
                for node, reception in ready:
                    self._send(k, node, reception)
            else:
                # Each RX_k goes out as soon as it is computed: its vehicle decodes while the rest are computed.
                cost = time.perf_counter() - t_start
                while True:
                    t_start = time.perf_counter()
                    answer = next(answers, None)
                    cost += time.perf_counter() - t_start
                    if answer is None:
                        break
                    self._send(k, *answer)
            self._count_cost(cost * 1e6)
            self.completed = k + 1
            if self.completed % run.progress_every_ms == 0:
                say(f"progress {self.completed}")

    def results(self, code: int, status: str, message: str) -> dict:
        run = self.scenario.run

        def mean(total, count):
            return total / count if count else None

        return {
            "scenario": self.scenario.name,
            "status": status,
            "exit_code": code,
            "message": message,
            "endpoint": self.endpoint,
            "mode": run.mode,
            "duration_ms": run.duration_ms,
            "subframes_completed": self.completed,
            # wall time / simulated time from the first subframe on (process start-up excluded)
            "real_time_factor": ((time.monotonic() - self.loop_started) / (self.completed * 1e-3)
                                 if self.completed and self.loop_started is not None else None),
            "subframes_on_air": self.on_air_subframes,
            "late_subframes": self.late if run.mode == "paced" else 0,
            "worst_lateness_ms": self.worst_late_s * 1e3 if run.mode == "paced" else 0.0,
            "rejected": dict(sorted(self.rejected.items())),
            "rejected_total": sum(self.rejected.values()),
            "missing_nodes": self.missing,
            # One connection per vehicle is expected; more is a second claim of a routing id (zmq drops
            # its messages), a stranger (also counted in rejected as unknown_node), or a reconnect.
            "connections": self.connections,
            "extra_connections": max(0, self.connections - len(self.ids)),
            "send_failures": self.send_failures,
            "noise_power_dbm": self.core.noise_power_dbm,
            "cost": {
                "mean_us_per_subframe": mean(self.step_total_us, self.step_count),
                "max_us_per_subframe": self.step_max_us if self.step_count else None,
                "idle_subframes": self.idle_count,
                "mean_us_per_idle_subframe": mean(self.idle_us, self.idle_count),
                "subframes_with_links": self.busy_count,
                "mean_us_per_subframe_with_links": mean(self.busy_us, self.busy_count),
                "active_links": self.links,
                "mean_us_per_active_link": mean(self.busy_us, self.links),
            },
        }

    def finish(self, code: int, status: str, message: str) -> None:
        if self._occupancy_file is not None:
            self._occupancy_file.close()
            self._occupancy_file = None
        path = self.out_dir / "emulator.json"
        tmp = path.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(self.results(code, status, message), indent=2))
        os.replace(tmp, path)


def run_emulator(scenario: Scenario, address: str = DEFAULT_ADDRESS, out_dir: str | Path = "out",
                 stop_event: threading.Event | None = None, bridge: tuple[str, str] | None = None) -> int:
    """Run the channel emulator process loop for `scenario` on a ZMQ ROUTER at `address`; the exit code.

    See the module docstring for the protocol, the rules, the files written to out_dir and the codes.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    try:
        core = EmulatorCore(scenario)
    except ValueError as exc:
        print(f"emulator: error: {exc}", file=sys.stderr, flush=True)
        (out / "emulator.json").write_text(json.dumps(
            {"scenario": scenario.name, "status": "bad_scenario", "exit_code": EXIT_BAD_SCENARIO, "message": str(exc),
             "subframes_completed": 0}, indent=2))
        say("done 0")
        return EXIT_BAD_SCENARIO
    proc = _EmulatorProcess(scenario, core, out, stop_event)
    if bridge is not None:
        from sumo_bridge.protocol import BridgePeer

        proc.bridge = BridgePeer(*bridge, b"emulator", spin_s=proc.spin_s)

    previous = {}
    if threading.current_thread() is threading.main_thread():
        def on_signal(signum, _frame):
            proc.signal_code = EXIT_INTERRUPTED if signum == signal.SIGINT else EXIT_TERMINATED

        for sig in (signal.SIGINT, signal.SIGTERM):
            previous[sig] = signal.signal(sig, on_signal)
    # Success is set only where the loop returns: an exception nobody expected must not be reported as
    # a completed run (it was, with exit code 0, for huge positions and for a broken stdout pipe).
    code, status, message = EXIT_CRASHED, "crashed", "the emulator stopped before its loop ended"
    try:
        proc.bind(address)
        proc.loop()
        code, status, message = EXIT_OK, "completed", f"completed {scenario.run.duration_ms} subframes"
    except _Stop as stop:
        code, status, message = stop.code, stop.status, stop.message
    except KeyboardInterrupt:
        code, status, message = EXIT_INTERRUPTED, "interrupted", f"SIGINT at subframe {proc.completed}"
    except Exception as exc:  # a bug or a resource failure: said, written, and the exit code says it
        if signal_behind(exc, (KeyboardInterrupt,)) is not None:
            code, status, message = EXIT_INTERRUPTED, "interrupted", f"SIGINT at subframe {proc.completed}"
        else:
            traceback.print_exc()
            code, status, message = EXIT_CRASHED, "crashed", f"{type(exc).__name__} at subframe {proc.completed}: {exc}"
    finally:
        # Results first, handlers back last: a second Ctrl-C while writing must not cut the results off.
        proc.close()
        if code != EXIT_OK or status != "completed":
            print(f"emulator: {status}: {message}", file=sys.stderr, flush=True)
        proc.finish(code, status, message)
        if proc.late:
            print(f"emulator: {proc.late} late subframe(s) in paced mode, worst {proc.worst_late_s * 1e3:.3f} ms late",
                  file=sys.stderr, flush=True)
        say(f"done {proc.completed}")
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return code


def emulator_main(argv: list[str]) -> int:
    """`hil emulator SCENARIO.toml [--set k=v ...] [--address tcp://...] [--out DIR]`; the exit code."""
    parser = argparse.ArgumentParser(prog="hil emulator", description="Run the channel emulator process.")
    parser.add_argument("scenario", type=Path, help="scenario TOML file")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                        help="override a scenario key (repeatable), e.g. --set run.duration_ms=500")
    parser.add_argument("--address", default=DEFAULT_ADDRESS, help=f"ZMQ endpoint to bind (default {DEFAULT_ADDRESS})")
    parser.add_argument("--out", type=Path, default=None, help="results directory (default out/<scenario name>)")
    from hil.cli import add_bridge_arguments

    add_bridge_arguments(parser)
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:
        return EXIT_BAD_SCENARIO if exc.code else EXIT_OK
    try:
        scenario = load(args.scenario, args.overrides)
    except ScenarioError as exc:
        print(f"hil emulator: error: {exc}", file=sys.stderr)
        return EXIT_BAD_SCENARIO
    out = args.out if args.out is not None else Path("out") / scenario.name
    bridge = (args.bridge_state, args.bridge_command) if scenario.world.kind != "none" else None
    return run_emulator(scenario, args.address, out, bridge=bridge)
