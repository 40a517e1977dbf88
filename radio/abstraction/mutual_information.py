"""BICM mutual information of the 36.211 §7.1 constellations, and MIESM (mutual-information effective
SINR mapping; Brueninghaus et al., PIMRC 2005; IEEE 802.16m Evaluation Methodology, 2008, §E.2).

The mutual information per coded bit of Gray QPSK/16QAM/64QAM with bit-interleaved coded modulation
(Caire, Taricco & Biglieri, IEEE Trans. IT 1998) over AWGN at SNR = Es/N0:
    I(SNR) = 1 - (1/m) sum_i E_{b, y}[ log2( sum_{x} p(y|x) / sum_{x: b_i(x) = b} p(y|x) ) ].
The constellations of radio/modulation.py are Gray per dimension (even bits on I, odd bits on Q), so the
expectation separates into that of the per-dimension PAM (levels modulation._LEVELS, noise variance
N0/2 per real dimension): I_QAM(SNR) is the mean over the PAM's bits of the PAM's BICM information.
The expectation over the noise is a Gauss-Hermite quadrature of GH_NODES = 96 nodes per level: against
200 nodes it agrees within 2e-7 at every SNR of the grid (48 nodes: 6e-6), and a Monte Carlo over the
real constellation (radio.modulation.modulate) with exact LLRs agrees within its own standard error
(tests/radio/abstraction/test_mutual_information.py).

The quadrature takes seconds, so the table (SNR_GRID_DB, every 0.05 dB from -30 to 50 dB) is shipped as
radio/data/bicm_mi.csv (`python -m radio.abstraction.mutual_information` rewrites it; a test checks it
against the quadrature) and loaded once (~5 ms); values between grid points are linear in dB both ways.
"""
from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import numpy as np
from numba import njit

from radio import modulation

SCHEMES = {2: "QPSK", 4: "16QAM", 6: "64QAM"}
GRID_STEP_DB = 0.05
SNR_GRID_DB = np.round(np.arange(-30.0, 50.0001, GRID_STEP_DB), 6)
GH_NODES = 96
TABLE_PATH = Path(__file__).resolve().parent.parent / "data" / "bicm_mi.csv"


def _scheme(bits_per_symbol: int) -> str:
    try:
        return SCHEMES[int(bits_per_symbol)]
    except (KeyError, TypeError, ValueError):
        raise ValueError(f"bits_per_symbol must be one of {sorted(SCHEMES)} (QPSK, 16QAM, 64QAM), "
                         f"got {bits_per_symbol!r}") from None


def bicm_mi_exact(snr_db, bits_per_symbol: int, nodes: int = GH_NODES) -> np.ndarray:
    """BICM mutual information per coded bit at Es/N0 = snr_db by Gauss-Hermite quadrature (no table)."""
    scheme = _scheme(bits_per_symbol)
    levels = modulation._LEVELS[scheme]  # per-dimension PAM amplitudes, index = bit pattern (MSB first)
    half = bits_per_symbol // 2
    snr = 10.0 ** (np.atleast_1d(np.asarray(snr_db, dtype=np.float64)) / 10.0)
    sigma2 = 1.0 / (2.0 * snr)  # noise variance per real dimension for Es = 1
    t, w = np.polynomial.hermite.hermgauss(nodes)
    w = w / np.sqrt(np.pi)
    # y[s, j, k] = level j + noise node k at SNR s; log-likelihoods against every level l.
    y = levels[None, :, None] + np.sqrt(2.0 * sigma2)[:, None, None] * t[None, None, :]
    ll = -((y[..., None] - levels[None, None, None, :]) ** 2) / (2.0 * sigma2[:, None, None, None])
    log_all = np.logaddexp.reduce(ll, axis=-1)
    patterns = (np.arange(levels.size)[:, None] >> np.arange(half - 1, -1, -1)) & 1  # (levels, bits)
    loss = np.zeros(snr.size)
    for i in range(half):
        same = patterns[:, i][None, :] == patterns[:, i][:, None]  # same[j, l]: level l shares bit i with j
        masked = np.where(same[None, :, None, :], ll, -np.inf)
        log_same = np.logaddexp.reduce(masked, axis=-1)
        loss += ((log_all - log_same) @ w).mean(axis=1) / np.log(2.0)
    return 1.0 - loss / half


def write_table(path: Path = TABLE_PATH) -> None:
    """Compute the shipped table by quadrature: columns snr_db, then I of QPSK, 16QAM and 64QAM."""
    columns = [SNR_GRID_DB] + [np.clip(bicm_mi_exact(SNR_GRID_DB, q), 0.0, 1.0) for q in SCHEMES]
    header = "snr_db," + ",".join(SCHEMES.values()) + f"  (BICM MI per coded bit, Gauss-Hermite {GH_NODES} nodes)"
    np.savetxt(path, np.column_stack(columns), delimiter=",", fmt="%.12g", header=header)


@lru_cache(maxsize=None)
def _shipped() -> np.ndarray:
    data = np.loadtxt(TABLE_PATH, delimiter=",")
    if data.shape != (SNR_GRID_DB.size, 1 + len(SCHEMES)) or not np.allclose(data[:, 0], SNR_GRID_DB):
        raise ValueError(f"{TABLE_PATH} does not hold the MI grid; rewrite it: python -m radio.abstraction.mutual_information")
    return data


@lru_cache(maxsize=None)
def mi_table(bits_per_symbol: int) -> tuple[np.ndarray, np.ndarray]:
    """(SNR_GRID_DB, I) of a scheme, from the shipped file."""
    column = 1 + list(SCHEMES).index(int(bits_per_symbol))
    mi = np.ascontiguousarray(_shipped()[:, column])
    mi.setflags(write=False)
    return SNR_GRID_DB, mi


@lru_cache(maxsize=None)
def _inverse_table(bits_per_symbol: int) -> tuple[np.ndarray, np.ndarray]:
    snr_db, mi = mi_table(bits_per_symbol)
    keep = np.concatenate([[True], np.diff(mi) > 1e-13])
    return mi[keep], snr_db[keep]


def mutual_information(sinr_linear, bits_per_symbol: int) -> np.ndarray:
    """I(SINR) per coded bit from the table (SINR linear, any shape)."""
    _scheme(bits_per_symbol)
    snr_db, mi = mi_table(int(bits_per_symbol))
    x = np.asarray(sinr_linear, dtype=np.float64)
    with np.errstate(divide="ignore"):
        x_db = 10.0 * np.log10(x)
    # The grid is uniform: the cell by arithmetic rather than np.interp's search (5x faster).
    u = np.clip((x_db - snr_db[0]) / GRID_STEP_DB, 0.0, snr_db.size - 1.0)
    i = np.minimum(u.astype(np.int64), snr_db.size - 2)
    return mi[i] + (u - i) * (mi[i + 1] - mi[i])


def inverse_mutual_information_db(mi, bits_per_symbol: int) -> np.ndarray:
    """SNR (dB) whose information per coded bit is `mi`: the inverse of the table, clipped to its range."""
    _scheme(bits_per_symbol)
    mi_axis, snr_db = _inverse_table(int(bits_per_symbol))
    return np.interp(np.asarray(mi, dtype=np.float64), mi_axis, snr_db)


# MIESM calibration factor per modulation (SINR_eff = beta I^-1(mean I(SINR / beta))), fitted to our
# EVA IQ curves by radio/abstraction/validation.py; 1 is plain MIESM.
MIESM_BETA = {2: 1.0, 4: 1.0, 6: 1.0}


def effective_sinr_db(sinr_linear, bits_per_symbol: int, axis: int | None = -1, beta: float | None = None):
    """MIESM effective SINR (dB): the AWGN SNR whose BICM information per coded bit equals the mean
    information of the per-RE (or per-RB) SINRs `sinr_linear` over `axis` (-1: the last axis, one value
    per row; None: all of them). beta: the calibration factor (default MIESM_BETA of the modulation)."""
    q = int(bits_per_symbol)
    _scheme(q)
    b = MIESM_BETA[q] if beta is None else float(beta)
    if not b > 0:
        raise ValueError(f"beta must be positive, got {beta!r}")
    x = np.asarray(sinr_linear, dtype=np.float64)
    if x.size == 0:
        raise ValueError("effective_sinr_db needs at least one SINR")
    if np.any(x < 0) or np.any(np.isnan(x)):
        raise ValueError("SINRs must be non-negative linear power ratios (not dB)")
    mean_mi = np.mean(mutual_information(x / b, q), axis=axis)
    return inverse_mutual_information_db(mean_mi, q) + 10.0 * np.log10(b)


def sc_fdma_sinr(sinr_linear, axis: int = -1) -> np.ndarray:
    """Post-equaliser SINR (linear) of an SC-FDMA symbol from the SINRs of its subcarriers along `axis`:
    the unbiased MMSE frequency-domain equaliser of radio.estimation (equalize_data) leaves every
    despread data symbol of the SC-FDMA symbol with the same SINR g / (1 - g), g = mean_k SINR_k /
    (1 + SINR_k) (e.g. Sesia, Toufik & Baker, "LTE - The UMTS Long Term Evolution", §15.4.3 / SC-FDMA).
    Frequency-selective fading is thus seen by the decoder through one SINR per symbol, not per
    subcarrier: MIESM over the subcarriers of a DFT-spread symbol would be optimistic."""
    x = np.moveaxis(np.asarray(sinr_linear, dtype=np.float64), axis, -1)
    rows = np.ascontiguousarray(x.reshape(-1, x.shape[-1]) if x.ndim else x.reshape(1, 1))
    if rows.shape[1] == 0:
        raise ValueError("sc_fdma_sinr needs at least one subcarrier")
    out = _sc_fdma_rows(rows)
    if np.isnan(out).any():
        raise ValueError("SINRs must be non-negative linear power ratios (not dB)")
    return out.reshape(x.shape[:-1]) if x.ndim else out[0]


@njit(cache=True, nogil=True, error_model="numpy")
def sc_fdma_of_mean(mean_ratio: float) -> float:
    """The SC-FDMA post-MMSE SINR g / (1 - g) of g = mean_k SINR_k / (1 + SINR_k) (sc_fdma_sinr)."""
    g = min(mean_ratio, 1.0 - 1e-15)
    return g / (1.0 - g)


@njit(cache=True, nogil=True, error_model="numpy")
def _sc_fdma_rows(x: np.ndarray) -> np.ndarray:
    # One pass per row; NaN for a row holding a negative or NaN SINR (the caller's error).
    out = np.empty(x.shape[0])
    m = x.shape[1]
    for r in range(x.shape[0]):
        acc = 0.0
        bad = False
        for k in range(m):
            v = x[r, k]
            if not v >= 0.0:
                bad = True
            acc += v / (1.0 + v)
        out[r] = np.nan if bad else sc_fdma_of_mean(acc / m)
    return out


def pssch_effective_sinr_db(sinr_linear, bits_per_symbol: int, per_symbol: bool = False,
                            beta: float | None = None) -> np.ndarray:
    """The PSSCH's effective SINR (dB) for the BLER tables from the SINRs of its allocation: the last
    axis runs over its subcarriers or RBs, the leading axes over receptions (one value each). With
    per_symbol, the second-last axis runs over the subframe's data symbols (9): each symbol's SC-FDMA
    post-equaliser SINR (sc_fdma_sinr), then MIESM over the symbols; without it one SINR per RE or RB
    holds for the whole subframe, and the effective SINR is the SC-FDMA SINR itself."""
    per = sc_fdma_sinr(sinr_linear, axis=-1)
    if not per_symbol:
        return 10.0 * np.log10(np.maximum(per, 1e-30))
    if np.ndim(per) < 1:
        raise ValueError("per_symbol needs SINRs (..., symbols, subcarriers)")
    return effective_sinr_db(per, bits_per_symbol, axis=-1, beta=beta)


def pscch_effective_sinr_db(sinr_linear, per_symbol: bool = False) -> np.ndarray:
    """The PSCCH's effective SINR on pscch_bler's axis from its per-RE or per-RB SINRs at the PSSCH's
    power density (axes as pssch_effective_sinr_db): that of QPSK for the SINRs boosted by
    PSCCH_BOOST_DB (its REs carry 3 dB more, 36.213 §14.2.1.3), minus the boost again, since the
    PSCCH table's axis is the SNR of a PSSCH RE."""
    from radio.sidelink.pscch import PSCCH_BOOST_DB

    boost = 10 ** (PSCCH_BOOST_DB / 10)
    return pssch_effective_sinr_db(boost * np.asarray(sinr_linear, dtype=np.float64), 2, per_symbol) - PSCCH_BOOST_DB


if __name__ == "__main__":
    write_table()
    print(f"wrote {TABLE_PATH}")
