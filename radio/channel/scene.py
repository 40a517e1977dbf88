"""The radio scene: who hears whom, and through what, in one subframe. One piece of code for both levels
of detail (ARCHITECTURE.md, "Two levels of detail, one vehicle"): the channel emulator applies it to IQ
samples (hil/emulator.py), the system level to powers per resource block (hil/system.py).

A `ChannelSpec` is the plain description (node ids, oscillators, starting velocities, the models); a
`ChannelScene` keeps the state that runs on from subframe to subframe (shadowing, one fading process
and one delay/CFO path per ordered link) and computes, per subframe:

- half duplex: a node that transmits receives nothing (`receivers`), nor does one off the road;
- the large scale of every (transmitter, receiver) pair (`budget`): 3-D distance, path loss of the
  spec's model (`radio.channel.pathloss`: the distance, or the street legs for the Manhattan NLOS
  model) plus shadowing (one reciprocal `ShadowingField` seeded with the spec's seed, advanced in the
  subframes where the link is evaluated), and the mean received power at each transmitter's power;
- which links a receiver hears at all (`audible`): from the weakest up, links are left out while their
  summed power stays SKIP_BELOW_NOISE_DB = 30 dB below the noise floor (at most 0.004 dB of noise);
- small-scale fading per ordered link (`fading`, if the spec's fading is not "none"): a
  `FadingChannel` of the FADING_MODELS name, created the first time the link is evaluated, seeded from
  SeedSequence((seed, FADING_STREAM, id_i, id_j)), with f_d = |v_i - v_j| f_c / c from the velocities
  of the first `observe_velocities` call (or the spec's), fixed for the run: a simplification. With the "v2v"
  spectrum, f_d = (|v_i| + |v_j|) f_c / c with the slower end's share (Akki & Haber);
- propagation delay in samples (d / c) and CFO ((ppm_i - ppm_j) 1e-6 f_c) per ordered link
  (`delay_samples`, `link_path`: a `radio.channel.link.LinkPath` for IQ);
- thermal noise: kTB over the sample rate plus the noise figure (`noise_power_dbm`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from radio.channel.fading import DOPPLER_SPECTRA, FADING_MODELS, FadingChannel, doppler_hz, fading_channel
from radio.channel.link import SPEED_OF_LIGHT_MPS, LinkPath, cfo_hz, dbm_to_mw, noise_power_dbm
from radio.channel.pathloss import get_path_loss_model
from radio.channel.shadowing import ShadowingField

__all__ = ["ChannelSpec", "ChannelScene", "LinkBudget", "FADING_STREAM", "SKIP_BELOW_NOISE_DB", "separation",
           "link_distance"]

SKIP_BELOW_NOISE_DB = 30.0
FADING_STREAM = 0x46414445  # SeedSequence stream tag: keeps the fading draws apart from others of one seed


def separation(pos_a, pos_b, wrap_x_m: float = 0.0) -> np.ndarray:
    """pos_b - pos_a (broadcast, (..., 3) m), with x taken the short way round a road of length
    wrap_x_m whose ends wrap around (TR 36.885 A.1.2: every vehicle sees the same road both ways)."""
    delta = np.asarray(pos_b, float) - np.asarray(pos_a, float)
    if wrap_x_m:
        delta[..., 0] = (delta[..., 0] + wrap_x_m / 2) % wrap_x_m - wrap_x_m / 2
    return delta


@njit(cache=True, nogil=True)
def link_distance(ax, ay, az, bx, by, bz, wrap_x_m):
    """|b - a| (m), x the short way round a road of length wrap_x_m (0: none): the norm of `separation`
    for compiled callers (numba's float % is Python's, as numpy's)."""
    dx = bx - ax
    if wrap_x_m:  # (dx + L/2) % L - L/2, with the % (Python's: fmod, + L if negative) only where it changes y
        half = wrap_x_m / 2
        y = dx + half
        if y < 0 or y >= wrap_x_m:
            y = np.fmod(y, wrap_x_m)
            if y < 0:
                y += wrap_x_m
        dx = y - half
    dy, dz = by - ay, bz - az
    return math.sqrt(dx * dx + dy * dy + dz * dz)


@njit(cache=True, nogil=True)
def _distances(positions, tx, rx, wrap_x_m):
    out = np.empty((tx.size, rx.size))
    for t in range(tx.size):
        a = tx[t]
        for r in range(rx.size):
            b = rx[r]  # element by element: a row view per link would cost an allocation
            out[t, r] = link_distance(positions[a, 0], positions[a, 1], positions[a, 2], positions[b, 0],
                                      positions[b, 1], positions[b, 2], wrap_x_m)
    return out


_LN10_OVER_10 = math.log(10.0) / 10.0


@njit(cache=True, nogil=True)
def _received_mw(tx_power_dbm, loss_db):
    """dbm_to_mw(tx_power_dbm[:, None] - loss_db), in one pass, as exp (2.5x cheaper than pow, within
    a few units in the last place)."""
    out = np.empty(loss_db.shape)
    for t in range(loss_db.shape[0]):
        for r in range(loss_db.shape[1]):
            out[t, r] = math.exp((tx_power_dbm[t] - loss_db[t, r]) * _LN10_OVER_10)
    return out


@njit(cache=True, nogil=True)
def _heard(power_mw, skip_mw):
    """ChannelScene.heard: per column, the rows from the weakest up (ties in row order) are left out
    while their running sum stays <= skip_mw."""
    n_tx, n_rx = power_mw.shape
    out = np.ones((n_tx, n_rx), np.bool_)
    order = np.empty(n_tx, np.int64)
    for r in range(n_rx):
        for a in range(n_tx):  # insertion sort of the column (a handful of transmitters), stable
            b = a - 1
            while b >= 0 and power_mw[order[b], r] > power_mw[a, r]:
                order[b + 1] = order[b]
                b -= 1
            order[b + 1] = a
        running = 0.0
        for a in range(n_tx):
            running += power_mw[order[a], r]
            if running > skip_mw:
                break
            out[order[a], r] = False
    return out


@dataclass(frozen=True)
class ChannelSpec:
    """What the scene is made of. Node order is the order of every positions / velocities row."""

    node_ids: tuple[int, ...]
    seed: int
    carrier_hz: float = 5.9e9
    sample_rate_hz: float = 30.72e6
    noise_figure_db: float = 9.0
    path_loss: str = "tr36885_highway"
    shadowing: bool = True
    fading: str = "none"  # "none" or one of FADING_MODELS
    doppler_spectrum: str = "clarke"
    k_factor_db: float = 10.0  # rician only
    propagation_delay: bool = True
    cfo: bool = True
    cfo_ppm: tuple[float, ...] = ()  # per node; () = all 0
    velocities_mps: tuple[tuple[float, float, float], ...] = ()  # starting velocities; () = all at rest
    wrap_x_m: float = 0.0  # a road whose ends wrap around in x (TR 36.885 A.1.2): its length; 0 = none

    def __post_init__(self) -> None:
        n = len(self.node_ids)
        if not (self.wrap_x_m >= 0):
            raise ValueError(f"wrap_x_m must be >= 0, got {self.wrap_x_m!r}")
        if len(set(self.node_ids)) != n:
            raise ValueError(f"node_ids must be distinct, got {self.node_ids}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"seed must be an integer >= 0, got {self.seed!r}")
        if self.fading != "none" and self.fading not in FADING_MODELS:
            raise ValueError(f"fading must be 'none' or one of {FADING_MODELS}, got {self.fading!r}")
        if self.doppler_spectrum not in DOPPLER_SPECTRA:
            raise ValueError(f"doppler_spectrum must be one of {DOPPLER_SPECTRA}, got {self.doppler_spectrum!r}")
        for name in ("cfo_ppm", "velocities_mps"):
            if getattr(self, name) and len(getattr(self, name)) != n:
                raise ValueError(f"{name} must have one entry per node ({n}), got {len(getattr(self, name))}")


@dataclass(frozen=True)
class LinkBudget:
    """The large scale of one subframe's links: rows are transmitters `tx`, columns receivers `rx` (node indices)."""

    tx: np.ndarray  # (T,)
    rx: np.ndarray  # (R,)
    distance_m: np.ndarray  # (T, R)
    loss_db: np.ndarray  # (T, R): path loss + shadowing
    power_mw: np.ndarray  # (T, R): mean received power at the transmitters' powers


class ChannelScene:
    """The per-link channel state of one run (see the module docstring); deterministic for the spec's seed."""

    def __init__(self, spec: ChannelSpec):
        if not isinstance(spec, ChannelSpec):
            raise ValueError(f"spec must be a ChannelSpec, got {type(spec).__name__}")
        self.spec = spec
        self.ids = tuple(spec.node_ids)
        self.index = {node: i for i, node in enumerate(self.ids)}
        self.carrier_hz = float(spec.carrier_hz)
        self.sample_rate_hz = float(spec.sample_rate_hz)
        self.noise_power_dbm = noise_power_dbm(self.sample_rate_hz, spec.noise_figure_db)
        self.noise_mw = float(dbm_to_mw(self.noise_power_dbm))
        self._skip_mw = self.noise_mw * 10.0 ** (-SKIP_BELOW_NOISE_DB / 10.0)
        self.path_loss = get_path_loss_model(spec.path_loss)
        self._loss_of = None if self.path_loss.needs_geometry else self.path_loss.loss_of_checked_distances(self.carrier_hz)
        self.shadowing = (
            ShadowingField(self.path_loss.shadowing_std_db, self.path_loss.decorrelation_m, spec.seed)
            if spec.shadowing and self.path_loss.shadowing_std_db > 0 else None
        )
        n = len(self.ids)
        self._ppm = np.array(spec.cfo_ppm, float) if spec.cfo_ppm else np.zeros(n)
        self._default_velocities = (np.array(spec.velocities_mps, float).reshape(n, 3) if spec.velocities_mps
                                    else np.zeros((n, 3)))
        self.start_velocities: np.ndarray | None = None  # fixed by the first budget() call
        self._unseen: np.ndarray | None = None  # nodes not yet on the road when start_velocities was fixed
        self._fading: dict[tuple[int, int], FadingChannel] = {}
        self._paths: dict[tuple[int, int], LinkPath] = {}

    def check_positions(self, value, what: str = "positions") -> np.ndarray:
        """value as a finite (N, 3) float array in node order, or ValueError naming `what`."""
        try:
            arr = np.asarray(value, dtype=float)
        except (TypeError, ValueError):
            raise ValueError(f"{what} must be an (N, 3) array of numbers") from None
        n = len(self.ids)
        if arr.shape != (n, 3):
            raise ValueError(f"{what} must have shape ({n}, 3) (node order), got {arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"{what} must be finite")
        return arr

    def receivers(self, transmitting, present=None) -> np.ndarray:
        """Half duplex: the node indices that can receive, i.e. all but the transmitting ones; and of
        those only the nodes on the road (`present`, bool (N,); None: every node): one off it hears nothing."""
        mask = np.ones(len(self.ids), bool) if present is None else np.array(present, bool)
        mask[list(transmitting)] = False
        return np.flatnonzero(mask)

    def observe_velocities(self, velocities=None, present=None) -> None:
        """Call every subframe: the first call's velocities (N, 3) (or, if None, the spec's) fix the
        fading Doppler of every link for the run; a node off the road then (`present` False) has its
        velocity fixed at the first call it is on the road (its links are never evaluated before)."""
        if self.start_velocities is None:
            self.start_velocities = (self.check_positions(velocities, "velocities") if velocities is not None
                                     else self._default_velocities)
            if present is not None and not np.all(present):
                self.start_velocities = self.start_velocities.copy()
                self._unseen = ~np.asarray(present, bool)
        elif self._unseen is not None and present is not None:
            seen = self._unseen & present
            if seen.any():
                self.start_velocities[seen] = self.check_positions(velocities, "velocities")[seen]
                self._unseen = self._unseen & ~seen

    def budget(self, positions, tx, rx, tx_power_dbm) -> LinkBudget:
        """Path loss + shadowing and mean received power of every (tx, rx) pair of this subframe.

        positions: (N, 3) checked node positions (m); tx, rx: node index arrays; tx_power_dbm: (T,)."""
        tx = np.asarray(tx, dtype=np.int64)
        rx = np.asarray(rx, dtype=np.int64)
        distance = _distances(positions, tx, rx, float(self.spec.wrap_x_m))
        if self.path_loss.needs_geometry:  # the Manhattan model takes the street legs, not the distance
            at_tx, at_rx = positions[tx][:, None, :], positions[rx][None, :, :]
            if self.spec.wrap_x_m:  # the transmitter's nearest image on the wrapping road
                at_tx = at_rx - separation(at_tx, at_rx, self.spec.wrap_x_m)
            loss_db = np.asarray(self.path_loss.loss_between_db(at_tx, at_rx, self.carrier_hz))
        else:
            loss_db = self._loss_of(distance)  # distances of checked positions: finite, >= 0
        if self.shadowing is not None:
            self.shadowing.add_between(positions, tx, rx, loss_db)
        return LinkBudget(tx, rx, distance, loss_db, _received_mw(np.asarray(tx_power_dbm, np.float64), loss_db))

    def heard(self, power_mw: np.ndarray) -> np.ndarray:
        """(T, R) bool of (T, R) received powers: the links each receiver (column) hears. From the weakest
        up, a receiver's links are left out while their sum stays SKIP_BELOW_NOISE_DB below the noise."""
        return _heard(np.asarray(power_mw, np.float64), self._skip_mw)

    def audible(self, power_mw: np.ndarray) -> np.ndarray:
        """Rows of one receiver's column of received powers that it hears, in row order (`heard`)."""
        return np.flatnonzero(self.heard(power_mw[:, None])[:, 0])

    def delay_samples(self, distance_m: np.ndarray) -> np.ndarray:
        """Propagation delay d / c in samples (zeros without propagation_delay)."""
        if not self.spec.propagation_delay:
            return np.zeros(np.shape(distance_m))
        return distance_m * (self.sample_rate_hz / SPEED_OF_LIGHT_MPS)

    def fading(self, i: int, j: int) -> FadingChannel | None:
        """The small-scale fading of the ordered link i -> j (node indices), None without fading."""
        spec = self.spec
        if spec.fading == "none":
            return None
        ch = self._fading.get((i, j))
        if ch is None:
            self.observe_velocities()
            v = self.start_velocities
            fd = doppler_hz(float(np.linalg.norm(v[i] - v[j])), self.carrier_hz)
            spectrum = {}
            if spec.doppler_spectrum == "v2v":  # both ends move: f1 + f2 from their own speeds
                slow, fast = sorted(float(np.linalg.norm(v[n])) for n in (i, j))
                fd = doppler_hz(slow + fast, self.carrier_hz)
                spectrum = {"doppler_spectrum": "v2v", "v2v_speed_ratio": slow / fast if fast else 1.0}
            rng = np.random.SeedSequence((spec.seed, FADING_STREAM, self.ids[i], self.ids[j]))
            ch = self._fading[(i, j)] = fading_channel(spec.fading, fd, self.sample_rate_hz, rng,
                                                       spec.k_factor_db, **spectrum)
        return ch

    def link_path(self, i: int, j: int) -> LinkPath:
        """Delay, CFO and gain of the ordered link i -> j in one pass over IQ (radio.channel.link.LinkPath)."""
        path = self._paths.get((i, j))
        if path is None:
            f = cfo_hz(self._ppm[i], self._ppm[j], self.carrier_hz) if self.spec.cfo else 0.0
            path = self._paths[(i, j)] = LinkPath(f, self.sample_rate_hz)
        return path

    def prepare(self) -> None:
        """Load the compiled kernels of the budget, shadowing and fading now, not in the first subframe
        anyone hears."""
        two = np.array([[0.0, 0.0, 1.5], [10.0, 0.0, 1.5]])
        _distances(two, np.array([0]), np.array([1]), 1.0)
        self.heard(np.ones((1, 1)))
        if not self.path_loss.needs_geometry:
            self._loss_of(np.ones((1, 1)))
        _received_mw(np.zeros(1), np.zeros((1, 1)))
        if self.shadowing is not None:
            field = ShadowingField(1.0, 10.0, 0)
            field.update(two, np.array([[0, 1]]))
            field.add_between(two, np.array([0]), np.array([1]), np.zeros((1, 1)))
        if self.spec.fading != "none":
            silence = np.zeros(64, np.complex64)
            for name in ("epa", "rayleigh"):
                fading_channel(name, 10.0, self.sample_rate_hz, np.random.SeedSequence(0)).apply(silence, 0)
