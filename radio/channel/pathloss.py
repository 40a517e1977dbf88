"""Large-scale path loss for V2V links: free space, WINNER+ B1 (the TR 36.885 V2V model) and TR 37.885.

All functions take distances in metres and the carrier frequency in Hz, are vectorised over distance
arrays (any shape; a scalar in gives a scalar out) and return the loss in dB (positive: attenuation).

Models and their sources
------------------------
- Free space (Friis): PL = 20 log10(4 pi d f_c / c).
- WINNER+ B1, LOS (WINNER II D1.1.2 Table 4-4, B1, in the WINNER+ D5.3 form with f_c in GHz), which
  TR 36.885 Annex A.1.4 (Table A.1.4-1) names as the V2V path loss for the urban case and, "LOS in all
  cases", for the freeway case:

      PL = 22.7 log10(d) + 27.0 + 20 log10(f_GHz)                                for 3 m <= d <= d'_BP
      PL = 40 log10(d) + 7.56 - 17.3 log10(h'_tx) - 17.3 log10(h'_rx) + 2.7 log10(f_GHz)   for d > d'_BP

  Breakpoint convention (stated once, used everywhere here): d'_BP = 4 h'_tx h'_rx f_c / c with f_c in
  Hz, c = 299 792 458 m/s and the EFFECTIVE antenna heights h' = h - 1.0 m (WINNER II B1: the effective
  environment height is 1.0 m). TR 36.885 A.1.1 puts vehicle antennas at h = 1.5 m, so h' = 0.5 m and
  d'_BP = 4 * 0.5 * 0.5 * 5.9e9 / c = 19.68 m at 5.9 GHz. The same effective heights enter the second
  slope. With these conventions the two slopes meet at d'_BP within 17.3 log10(4e9 / c) - 19.44 =
  +0.027 dB for every height and frequency (the published constants are rounded).
  TR 36.885 Table A.1.4-1 note: "the pathloss at 3 m is used if the distance is less than 3 m"; so d is
  clamped to >= 3 m. Beyond 5 km (the WINNER validity limit) the second slope is extrapolated.
- WINNER+ B1, NLOS, Manhattan grid (WINNER II D1.1.2 Table 4-4, B1 NLOS; WINNER+ form): with d1 the
  distance along the street of one end to the crossing and d2 along the perpendicular street,

      PL(d_k, d_l) = PL_LOS(d_k) + 17.9 - 12.5 n_j + 10 n_j log10(d_l) + 3 log10(f_GHz),
      n_j = max(2.8 - 0.0024 d_k, 1.84),        PL = min(PL(d1, d2), PL(d2, d1)).

  (17.9 + 3 log10(f_GHz) is WINNER II's 20 + 3 log10(f_GHz / 5) rewritten.) This is what TR 36.885
  names for the urban NLOS case ("WINNER+ B1 Manhattan grid layout"). It needs the two street legs,
  not just the distance: `PathLossModel.loss_between_db` takes them from positions on a grid whose
  streets run along the x and y axes (the TR 36.885 urban drop). Each leg is clamped to >= w/2 = 10 m
  (w = 20 m street width, the lower limit of the B1 NLOS validity range): a simplification.
- TR 37.885 Table 6.2.1-1 (Rel-15 eV2X study, a different and later model):
  highway LOS PL = 32.4 + 20 log10(d) + 20 log10(f_GHz); urban LOS PL = 38.77 + 16.7 log10(d) +
  18.2 log10(f_GHz); NLOS PL = 36.85 + 30 log10(d) + 18.9 log10(f_GHz). These are NOT the TR 36.885
  models (36.885 gives no closed formula of its own: it points to WINNER+ B1); they are kept because
  some LTE-V2X studies use them. The 3 m clamp of 36.885 is applied to them too (simplification).

Shadowing parameters (`PathLossModel.shadowing_std_db`, `.decorrelation_m`): TR 36.885 Table A.1.4-1,
log-normal, 3 dB LOS / 4 dB NLOS, decorrelation distance 10 m (urban) and 25 m (freeway). The 25 m
freeway value is the one commonly quoted from that table; it could not be checked against the TR text
here. The 37.885 entries reuse 3/4 dB and 10/25 m.

Which model a scenario uses is selected by name from `PATH_LOSS_MODELS` (`get_path_loss_model`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
from numba import njit

__all__ = [
    "SPEED_OF_LIGHT_MPS",
    "ENVIRONMENT_HEIGHT_M",
    "VEHICLE_ANTENNA_HEIGHT_M",
    "free_space_db",
    "winner_b1_breakpoint_m",
    "winner_b1_los_db",
    "winner_b1_nlos_db",
    "tr37885_highway_los_db",
    "tr37885_urban_los_db",
    "tr37885_nlos_db",
    "PathLossModel",
    "PATH_LOSS_MODELS",
    "get_path_loss_model",
]

SPEED_OF_LIGHT_MPS = 299_792_458.0
# WINNER II D1.1.2 B1: effective antenna height h' = h - 1.0 m (effective environment height 1 m).
ENVIRONMENT_HEIGHT_M = 1.0
# TR 36.885 Annex A.1.1: vehicle UE antenna height.
VEHICLE_ANTENNA_HEIGHT_M = 1.5
# TR 36.885 Table A.1.4-1 note: the path loss at 3 m is used below 3 m.
MIN_DISTANCE_M = 3.0
# TR 36.885 Table A.1.2-1 urban grid streets: 4 lanes of 3.5 m plus 3 m sidewalks = 20 m.
STREET_WIDTH_M = 20.0


def _as_distance_checked(d_m, what: str = "d_m") -> np.ndarray:
    try:
        arr = np.asarray(d_m, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{what} must be real distances in metres, got {d_m!r}") from None
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{what} must be finite")
    if np.any(arr < 0):
        raise ValueError(f"{what} must be >= 0 m")
    return arr


def _fc_ghz(fc_hz) -> float:
    try:
        fc = float(fc_hz)
    except (TypeError, ValueError):
        raise ValueError(f"fc_hz must be a carrier frequency in Hz, got {fc_hz!r}") from None
    if not math.isfinite(fc) or fc <= 0:
        raise ValueError(f"fc_hz must be finite and > 0, got {fc_hz!r}")
    return fc / 1e9


def _effective_height(h_m, environment_height_m: float, what: str) -> float:
    h = float(h_m)
    if not math.isfinite(h):
        raise ValueError(f"{what} must be finite, got {h_m!r}")
    eff = h - float(environment_height_m)
    if eff <= 0:
        raise ValueError(
            f"{what} = {h} m is not above the environment height {environment_height_m} m "
            "(WINNER B1 needs h' = h - h_env > 0)"
        )
    return eff


def _out(arr: np.ndarray):
    return arr[()] if arr.ndim == 0 else arr


def free_space_db(d_m, fc_hz, min_distance_m: float = 1.0):
    """Friis free-space loss 20 log10(4 pi d f_c / c) in dB; d clamped to >= min_distance_m (far field)."""
    d = _as_distance_checked(d_m)
    fc = _fc_ghz(fc_hz) * 1e9
    if not (math.isfinite(min_distance_m) and min_distance_m > 0):
        raise ValueError(f"min_distance_m must be finite and > 0, got {min_distance_m!r}")
    d = np.maximum(d, min_distance_m)
    return _out(20.0 * np.log10(4.0 * math.pi * d * fc / SPEED_OF_LIGHT_MPS))


def winner_b1_breakpoint_m(
    fc_hz, h_tx_m: float = VEHICLE_ANTENNA_HEIGHT_M, h_rx_m: float = VEHICLE_ANTENNA_HEIGHT_M,
    environment_height_m: float = ENVIRONMENT_HEIGHT_M,
) -> float:
    """WINNER B1 breakpoint d'_BP = 4 h'_tx h'_rx f_c / c, h' = h - 1 m, f_c in Hz (WINNER II D1.1.2 Table 4-4)."""
    fc = _fc_ghz(fc_hz) * 1e9
    htx = _effective_height(h_tx_m, environment_height_m, "h_tx_m")
    hrx = _effective_height(h_rx_m, environment_height_m, "h_rx_m")
    return 4.0 * htx * hrx * fc / SPEED_OF_LIGHT_MPS


def _b1_los(d: np.ndarray, fc_ghz: float, htx: float, hrx: float, d_bp: float) -> np.ndarray:
    d = np.asarray(d, dtype=np.float64)
    return _b1_los_kernel(d.ravel(), 20.0 * math.log10(fc_ghz), 17.3 * math.log10(htx), 17.3 * math.log10(hrx),
                          2.7 * math.log10(fc_ghz), d_bp).reshape(d.shape)


@njit(cache=True, nogil=True)
def _b1_los_kernel(d, near_fc, far_htx, far_hrx, far_fc, d_bp):
    # One pass (the dense highway evaluates ~10^6 links a second), d clamped to MIN_DISTANCE_M:
    # 22.7 log10 d + 27 + 20 log10 f_c up to the breakpoint, 40 log10 d + 7.56 - 17.3 log10 h'_tx
    # - 17.3 log10 h'_rx + 2.7 log10 f_c beyond (WINNER+ B1 LOS).
    out = np.empty(d.size)
    for n in range(d.size):
        x = max(d[n], MIN_DISTANCE_M)
        lg = np.log10(x)
        out[n] = 22.7 * lg + 27.0 + near_fc if x <= d_bp else 40.0 * lg + 7.56 - far_htx - far_hrx + far_fc
    return out


def _b1_los_checked(fc_hz, h_m):
    """WINNER+ B1 LOS at fc_hz with h_m at both ends, as a function of float64 distance arrays already
    checked (finite, >= 0): the constants worked out once, for a scene's every subframe."""
    f = _fc_ghz(fc_hz)
    h = _effective_height(h_m, ENVIRONMENT_HEIGHT_M, "antenna_height_m")
    d_bp = 4.0 * h * h * f * 1e9 / SPEED_OF_LIGHT_MPS
    near_fc, far_h, far_fc = 20.0 * math.log10(f), 17.3 * math.log10(h), 2.7 * math.log10(f)
    return lambda d: _b1_los_kernel(d.ravel(), near_fc, far_h, far_h, far_fc, d_bp).reshape(d.shape)


def winner_b1_los_db(
    d_m, fc_hz, h_tx_m: float = VEHICLE_ANTENNA_HEIGHT_M, h_rx_m: float = VEHICLE_ANTENNA_HEIGHT_M,
    environment_height_m: float = ENVIRONMENT_HEIGHT_M,
):
    """WINNER+ B1 LOS path loss (dB), two slopes at d'_BP, d clamped to >= 3 m (TR 36.885 Table A.1.4-1)."""
    d = _as_distance_checked(d_m)
    f = _fc_ghz(fc_hz)
    htx = _effective_height(h_tx_m, environment_height_m, "h_tx_m")
    hrx = _effective_height(h_rx_m, environment_height_m, "h_rx_m")
    d_bp = 4.0 * htx * hrx * f * 1e9 / SPEED_OF_LIGHT_MPS
    return _out(_b1_los(d, f, htx, hrx, d_bp))


def winner_b1_nlos_db(
    d1_m, d2_m, fc_hz, h_tx_m: float = VEHICLE_ANTENNA_HEIGHT_M, h_rx_m: float = VEHICLE_ANTENNA_HEIGHT_M,
    environment_height_m: float = ENVIRONMENT_HEIGHT_M, street_width_m: float = STREET_WIDTH_M,
):
    """WINNER+ B1 Manhattan NLOS loss min(PL(d1,d2), PL(d2,d1)) in dB over street legs d1, d2 (TR 36.885 A.1.4)."""
    d1 = _as_distance_checked(d1_m, "d1_m")
    d2 = _as_distance_checked(d2_m, "d2_m")
    f = _fc_ghz(fc_hz)
    w = float(street_width_m)
    if not (math.isfinite(w) and w > 0):
        raise ValueError(f"street_width_m must be finite and > 0, got {street_width_m!r}")
    htx = _effective_height(h_tx_m, environment_height_m, "h_tx_m")
    hrx = _effective_height(h_rx_m, environment_height_m, "h_rx_m")
    d_bp = 4.0 * htx * hrx * f * 1e9 / SPEED_OF_LIGHT_MPS
    d1, d2 = np.broadcast_arrays(np.maximum(d1, w / 2.0), np.maximum(d2, w / 2.0))

    def one_way(dk, dl):
        nj = np.maximum(2.8 - 0.0024 * dk, 1.84)
        return _b1_los(dk, f, htx, hrx, d_bp) + 17.9 - 12.5 * nj + 10.0 * nj * np.log10(dl) + 3.0 * math.log10(f)

    return _out(np.minimum(one_way(d1, d2), one_way(d2, d1)))


def tr37885_highway_los_db(d_m, fc_hz):
    """TR 37.885 Table 6.2.1-1 highway LOS loss 32.4 + 20 log10(d) + 20 log10(f_GHz) dB, d clamped to >= 3 m."""
    d = np.maximum(_as_distance_checked(d_m), MIN_DISTANCE_M)
    return _out(32.4 + 20.0 * np.log10(d) + 20.0 * math.log10(_fc_ghz(fc_hz)))


def tr37885_urban_los_db(d_m, fc_hz):
    """TR 37.885 Table 6.2.1-1 urban LOS loss 38.77 + 16.7 log10(d) + 18.2 log10(f_GHz) dB, d clamped to >= 3 m."""
    d = np.maximum(_as_distance_checked(d_m), MIN_DISTANCE_M)
    return _out(38.77 + 16.7 * np.log10(d) + 18.2 * math.log10(_fc_ghz(fc_hz)))


def tr37885_nlos_db(d_m, fc_hz):
    """TR 37.885 Table 6.2.1-1 NLOS loss 36.85 + 30 log10(d) + 18.9 log10(f_GHz) dB, d clamped to >= 3 m."""
    d = np.maximum(_as_distance_checked(d_m), MIN_DISTANCE_M)
    return _out(36.85 + 30.0 * np.log10(d) + 18.9 * math.log10(_fc_ghz(fc_hz)))


def _as_positions(pos, what: str) -> np.ndarray:
    try:
        arr = np.asarray(pos, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{what} must be positions in metres, shape (..., 2) or (..., 3)") from None
    if arr.ndim < 1 or arr.shape[-1] not in (2, 3):
        raise ValueError(f"{what} must have a last axis of 2 or 3 coordinates (m), got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{what} must be finite")
    return arr


@dataclass(frozen=True)
class PathLossModel:
    """A named large-scale model: path loss, log-normal shadowing std and decorrelation (TR 36.885 A.1.4).

    `loss_db(d_m, fc_hz)` gives the loss of 3-D distances (models that need street geometry raise);
    `loss_between_db(pos_a, pos_b, fc_hz)` gives it between positions (..., 3) in metres, which every
    model supports: the distance models use the 3-D distance, the Manhattan NLOS model the legs
    |dx| and |dy| of a grid whose streets run along the x and y axes. Antenna heights are
    `antenna_height_m` at both ends (positions are where the vehicle is, not where its antenna is).
    """

    name: str
    source: str
    los: bool
    shadowing_std_db: float
    decorrelation_m: float
    antenna_height_m: float = VEHICLE_ANTENNA_HEIGHT_M
    needs_geometry: bool = False
    _distance_fn: Callable | None = field(default=None, repr=False, compare=False)
    _legs_fn: Callable | None = field(default=None, repr=False, compare=False)
    _checked_fn: Callable | None = field(default=None, repr=False, compare=False)  # (fc_hz, h_m) -> loss of checked d

    def loss_db(self, d_m, fc_hz):
        """Path loss in dB at 3-D distances d_m (m) and carrier fc_hz (Hz); vectorised over d_m."""
        if self._distance_fn is None:
            raise ValueError(
                f"path loss model {self.name!r} needs the street geometry, not only the distance: "
                "use loss_between_db(pos_a, pos_b, fc_hz)"
            )
        return self._distance_fn(d_m, fc_hz, self.antenna_height_m)

    def loss_of_checked_distances(self, fc_hz) -> Callable:
        """`loss_db(., fc_hz)` for float64 distance arrays the caller has checked (finite, >= 0), with
        the model's constants worked out once: a scene evaluates it every subframe."""
        if self._checked_fn is not None:
            return self._checked_fn(fc_hz, self.antenna_height_m)
        return lambda d: np.asarray(self.loss_db(d, fc_hz))

    def loss_between_db(self, pos_a, pos_b, fc_hz):
        """Path loss in dB between positions pos_a and pos_b (broadcastable, (..., 2|3) metres)."""
        a = _as_positions(pos_a, "pos_a")
        b = _as_positions(pos_b, "pos_b")
        if a.shape[-1] != b.shape[-1]:
            raise ValueError(f"pos_a and pos_b must have the same number of coordinates, got {a.shape} and {b.shape}")
        delta = a - b
        if self._legs_fn is not None:
            return self._legs_fn(np.abs(delta[..., 0]), np.abs(delta[..., 1]), fc_hz, self.antenna_height_m)
        return self.loss_db(np.sqrt(np.sum(delta * delta, axis=-1)), fc_hz)


def _model(name, source, los, std, dcorr, distance_fn=None, legs_fn=None, checked_fn=None) -> PathLossModel:
    return PathLossModel(
        name=name, source=source, los=los, shadowing_std_db=std, decorrelation_m=dcorr,
        needs_geometry=distance_fn is None, _distance_fn=distance_fn, _legs_fn=legs_fn, _checked_fn=checked_fn,
    )


PATH_LOSS_MODELS: dict[str, PathLossModel] = {
    m.name: m
    for m in (
        _model("free_space", "Friis free space, no shadowing", True, 0.0, 25.0,
               lambda d, f, h: free_space_db(d, f)),
        _model("tr36885_highway", "TR 36.885 Table A.1.4-1 freeway: WINNER+ B1 LOS in all cases", True, 3.0, 25.0,
               lambda d, f, h: winner_b1_los_db(d, f, h, h), checked_fn=_b1_los_checked),
        _model("winner_b1_los", "TR 36.885 Table A.1.4-1 urban LOS: WINNER+ B1 LOS", True, 3.0, 10.0,
               lambda d, f, h: winner_b1_los_db(d, f, h, h), checked_fn=_b1_los_checked),
        _model("winner_b1_nlos", "TR 36.885 Table A.1.4-1 urban NLOS: WINNER+ B1 Manhattan grid", False, 4.0, 10.0,
               None, lambda d1, d2, f, h: winner_b1_nlos_db(d1, d2, f, h, h)),
        _model("tr37885_highway", "TR 37.885 Table 6.2.1-1 highway LOS", True, 3.0, 25.0,
               lambda d, f, h: tr37885_highway_los_db(d, f)),
        _model("tr37885_urban_los", "TR 37.885 Table 6.2.1-1 urban LOS", True, 3.0, 10.0,
               lambda d, f, h: tr37885_urban_los_db(d, f)),
        _model("tr37885_nlos", "TR 37.885 Table 6.2.1-1 NLOS", False, 4.0, 10.0,
               lambda d, f, h: tr37885_nlos_db(d, f)),
    )
}


def get_path_loss_model(name: str | PathLossModel) -> PathLossModel:
    """The PathLossModel registered under `name` in PATH_LOSS_MODELS (a PathLossModel passes through)."""
    if isinstance(name, PathLossModel):
        return name
    if isinstance(name, str) and name in PATH_LOSS_MODELS:
        return PATH_LOSS_MODELS[name]
    raise ValueError(f"path loss model must be one of {sorted(PATH_LOSS_MODELS)}, got {name!r}")
