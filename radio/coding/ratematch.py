"""Rate matching of TS 36.212 §5.1.4: turbo-coded channels (§5.1.4.1) and convolutionally coded
channels (§5.1.4.2), with the inverse on LLRs for the receiver.

Both are index maps: the sub-block interleavers, the circular buffer w and the bit selection are
computed once per (D, E, rv, F, N_cb) and cached, so a call is one gather (transmit) or one
scatter-add (receive). In a map an entry is the flat index i*D + k of d^(i)_k, or -1 for <NULL>.

Simplifications: the soft-buffer size N_cb is an argument (default K_w, i.e. no limit, as on the
sidelink and the uplink) rather than derived from N_IR and the UE category; code block
concatenation (§5.1.5) is the caller's job.
"""
from __future__ import annotations

import math
from functools import lru_cache

import numpy as np
from numba import njit

C_SUBBLOCK = 32

# Table 5.1.4-1: inter-column permutation of the turbo sub-block interleaver.
TURBO_COLUMN_PERMUTATION = (
    0, 16, 8, 24, 4, 20, 12, 28, 2, 18, 10, 26, 6, 22, 14, 30,
    1, 17, 9, 25, 5, 21, 13, 29, 3, 19, 11, 27, 7, 23, 15, 31,
)
# Table 5.1.4-2: inter-column permutation of the convolutional sub-block interleaver.
CONV_COLUMN_PERMUTATION = (
    1, 17, 9, 25, 5, 21, 13, 29, 3, 19, 11, 27, 7, 23, 15, 31,
    0, 16, 8, 24, 4, 20, 12, 28, 2, 18, 10, 26, 6, 22, 14, 30,
)

# LLR given to the filler positions of d(0) and d(1) on recovery: they are known zeros (the
# encoder's input is 0 there and its register starts at 0, so its parity z_k is 0 too), large
# enough to pin the decoder yet far from float overflow in any sum a decoder makes.
FILLER_LLR = 1.0e4


def _check_len(d_len: int) -> int:
    if int(d_len) != d_len or d_len < 1:
        raise ValueError(f"d_len (the encoded stream length D) must be a positive integer, got {d_len}")
    return int(d_len)


def sub_block_rows(d_len: int) -> int:
    """R_subblock: the fewest rows of 32 columns that hold D bits (36.212 §5.1.4.1.1, §5.1.4.2.1)."""
    return -(-_check_len(d_len) // C_SUBBLOCK)


def sub_block_interleave(d_len: int, permutation=TURBO_COLUMN_PERMUTATION, offset: int = 0) -> np.ndarray:
    """Index into d of each output bit v_k of the sub-block interleaver, -1 for a dummy bit (36.212 §5.1.4.1.1).

    v_k = y_pi(k) with pi(k) = (P(floor(k/R)) + C*(k mod R) + offset) mod K_Pi and y the stream with
    N_D = K_Pi - D dummy bits in front. offset = 0 is the column-by-column read of the permuted
    matrix (streams d(0), d(1) and all convolutional streams); offset = 1 is the turbo d(2) rule.
    """
    rows = sub_block_rows(d_len)
    k_pi = rows * C_SUBBLOCK
    n_dummy = k_pi - d_len
    perm = np.asarray(permutation, dtype=np.int64)
    if perm.shape != (C_SUBBLOCK,) or sorted(perm.tolist()) != list(range(C_SUBBLOCK)):
        raise ValueError("permutation must be a permutation of 0..31")
    k = np.arange(k_pi)
    y_index = (perm[k // rows] + C_SUBBLOCK * (k % rows) + offset) % k_pi
    return np.where(y_index >= n_dummy, y_index - n_dummy, -1)


@lru_cache(maxsize=256)
def turbo_circular_buffer(d_len: int, filler: int = 0) -> np.ndarray:
    """w (K_w = 3 K_Pi) as flat indices i*D + k into d, -1 for <NULL> (dummy or filler) (36.212 §5.1.4.1.2)."""
    d_len = _check_len(d_len)
    if not 0 <= filler < d_len:
        raise ValueError(f"filler must be in 0..D-1 = {d_len - 1}, got {filler}")
    v = [sub_block_interleave(d_len, TURBO_COLUMN_PERMUTATION, 1 if i == 2 else 0) for i in range(3)]
    for i in (0, 1):
        # Filler bits: d(0)_k and d(1)_k are <NULL> for k < F (36.212 §5.1.3.2.1).
        v[i] = np.where(v[i] >= filler, v[i], -1)
    k_pi = v[0].size
    flat = [np.where(v[i] >= 0, v[i] + i * d_len, -1) for i in range(3)]
    w = np.empty(3 * k_pi, dtype=np.int64)
    w[:k_pi] = flat[0]
    w[k_pi::2] = flat[1]
    w[k_pi + 1::2] = flat[2]
    w.setflags(write=False)
    return w


def turbo_k0(d_len: int, rv: int, n_cb: int | None = None) -> int:
    """Starting position k0 = R (2 ceil(N_cb / (8 R)) rv + 2) of the bit selection (36.212 §5.1.4.1.2)."""
    rows = sub_block_rows(d_len)
    n_cb = _check_ncb(d_len, n_cb)
    if rv not in (0, 1, 2, 3):
        raise ValueError(f"rv (redundancy version) must be 0, 1, 2 or 3, got {rv}")
    return rows * (2 * math.ceil(n_cb / (8 * rows)) * rv + 2)


def _check_ncb(d_len: int, n_cb: int | None) -> int:
    k_w = 3 * sub_block_rows(d_len) * C_SUBBLOCK
    if n_cb is None:
        return k_w
    if int(n_cb) != n_cb or not 1 <= n_cb <= k_w:
        raise ValueError(f"n_cb (soft buffer size) must be in 1..K_w = {k_w}, got {n_cb}")
    return int(n_cb)


def _selection(buffer: np.ndarray, start: int, e: int) -> np.ndarray:
    """Bit selection from a circular buffer: e non-<NULL> entries from start on, wrapping (36.212 §5.1.4.1.2)."""
    order = np.roll(buffer, -start)
    valid = order[order >= 0]
    if valid.size == 0 and e > 0:
        raise ValueError("the circular buffer holds no transmittable bit")
    idx = valid[np.arange(e) % valid.size] if e else np.empty(0, dtype=np.int64)
    idx.setflags(write=False)
    return idx


@lru_cache(maxsize=256)
def _turbo_map(d_len: int, e: int, rv: int, filler: int, n_cb: int) -> np.ndarray:
    w = turbo_circular_buffer(d_len, filler)[:n_cb]
    return _selection(w, turbo_k0(d_len, rv, n_cb), e)


@lru_cache(maxsize=256)
def _conv_map(d_len: int, e: int) -> np.ndarray:
    return _selection(conv_circular_buffer(d_len), 0, e)


def turbo_rate_map(d_len: int, e: int, rv: int, filler: int = 0, n_cb: int | None = None) -> np.ndarray:
    """For each of the E rate-matched bits, its flat index into the (3, D) turbo streams (36.212 §5.1.4.1):
    what turbo_rate_recover sums into, for callers that fuse it with other fixed permutations."""
    d_len = _check_len(d_len)
    return _turbo_map(d_len, _check_e(e), rv, filler, _check_ncb(d_len, n_cb))


def conv_rate_map(d_len: int, e: int) -> np.ndarray:
    """For each of the E rate-matched bits, its flat index into the (3, D) streams (36.212 §5.1.4.2):
    what conv_rate_recover sums into, for callers that fuse it with other fixed permutations."""
    return _conv_map(_check_len(d_len), _check_e(e))


def _check_e(e: int) -> int:
    if int(e) != e or e < 0:
        raise ValueError(f"e (rate-matched length E) must be a non-negative integer, got {e}")
    return int(e)


def _check_streams(d) -> np.ndarray:
    d = np.asarray(d)
    if d.ndim != 2 or d.shape[0] != 3 or d.shape[1] == 0:
        raise ValueError(f"d must have shape (3, D) with D >= 1, got {d.shape}")
    return d


@njit(cache=True)
def _scatter_add(flat, idx, llr):
    # A plain loop sums repeated indices (soft combining of repetitions) and beats np.add.at.
    for n in range(idx.shape[0]):
        flat[idx[n]] += llr[n]


def _recover_out(d_len: int, out, llr) -> np.ndarray:
    if out is None:
        return np.zeros((3, d_len), dtype=np.float64)
    if not isinstance(out, np.ndarray) or out.shape != (3, d_len) or out.dtype.kind != "f":
        raise ValueError(f"out must be a float array of shape (3, {d_len})")
    if not out.flags.c_contiguous:
        raise ValueError("out must be C-contiguous so it can be accumulated in place")
    return out


def _as_float(llr: np.ndarray) -> np.ndarray:
    return llr if llr.dtype in (np.float32, np.float64) else llr.astype(np.float64)


def _check_llr(llr, e_hint: str) -> np.ndarray:
    llr = np.asarray(llr)
    if llr.ndim != 1:
        raise ValueError(f"llr must be a 1-D array of {e_hint}, got shape {llr.shape}")
    return llr


def turbo_rate_match(d, e: int, rv: int, filler: int = 0, n_cb: int | None = None) -> np.ndarray:
    """E rate-matched bits of the turbo streams d (3, D), redundancy version rv, F filler bits (36.212 §5.1.4.1)."""
    d = _check_streams(d)
    idx = _turbo_map(d.shape[1], _check_e(e), rv, filler, _check_ncb(d.shape[1], n_cb))
    return np.ravel(d)[idx].astype(np.uint8, copy=False)


def turbo_rate_recover(llr, d_len: int, rv: int, filler: int = 0, n_cb: int | None = None, out=None) -> np.ndarray:
    """LLRs (3, D) of the turbo streams from E received LLRs, repeats summed, <NULL> at 0, filler known 0 (36.212 §5.1.4.1).

    With out, the LLRs are added into it (HARQ soft combining of redundancy versions); the filler
    positions are set, not added, so combining leaves them at FILLER_LLR.
    """
    llr = _check_llr(llr, "E LLRs")
    d_len = _check_len(d_len)
    idx = _turbo_map(d_len, llr.size, rv, filler, _check_ncb(d_len, n_cb))
    out = _recover_out(d_len, out, llr)
    _scatter_add(out.reshape(-1), idx, _as_float(llr))
    if filler:
        out[:2, :filler] = FILLER_LLR
    return out


@lru_cache(maxsize=256)
def conv_circular_buffer(d_len: int) -> np.ndarray:
    """w (K_w = 3 K_Pi): the three interleaved streams one after another, flat indices into d, -1 for dummy (36.212 §5.1.4.2)."""
    d_len = _check_len(d_len)
    v = sub_block_interleave(d_len, CONV_COLUMN_PERMUTATION, 0)
    w = np.concatenate([np.where(v >= 0, v + i * d_len, -1) for i in range(3)])
    w.setflags(write=False)
    return w


def conv_rate_match(d, e: int) -> np.ndarray:
    """E rate-matched bits of the convolutional streams d (3, D), repeated circularly from k0 = 0 (36.212 §5.1.4.2)."""
    d = _check_streams(d)
    idx = _conv_map(d.shape[1], _check_e(e))
    return np.ravel(d)[idx].astype(np.uint8, copy=False)


def conv_rate_recover(llr, d_len: int) -> np.ndarray:
    """LLRs (3, D) of the convolutional streams from E received LLRs, repeats summed (36.212 §5.1.4.2)."""
    llr = _check_llr(llr, "E LLRs")
    d_len = _check_len(d_len)
    idx = _conv_map(d_len, llr.size)
    out = np.zeros((3, d_len), dtype=np.float64)
    _scatter_add(out.reshape(-1), idx, _as_float(llr))
    return out


def code_block_lengths(g: int, c: int, q_m: int, n_layers: int = 1, r_skip=None) -> list[int]:
    """E_r of each code block r for G coded bits over C blocks (36.212 §5.1.4.1.2).

    G' = G / (N_L Q_m), gamma = G' mod C'; the j-th transmitted block gets N_L Q_m floor(G'/C') if
    j <= C' - gamma - 1, else N_L Q_m ceil(G'/C'). r_skip lists blocks that are not transmitted
    (E_r = 0), so C' = C - len(r_skip).
    """
    for name, value, low in (("g", g, 0), ("c", c, 1), ("q_m", q_m, 1), ("n_layers", n_layers, 1)):
        if int(value) != value or value < low:
            raise ValueError(f"{name} must be an integer >= {low}, got {value}")
    if q_m not in (1, 2, 4, 6, 8):
        raise ValueError(f"q_m (modulation order) must be 1, 2, 4, 6 or 8, got {q_m}")
    unit = n_layers * q_m
    if g % unit:
        raise ValueError(f"g = {g} is not a multiple of N_L Q_m = {unit}")
    skip = set() if r_skip is None else {int(r) for r in r_skip}
    if any(not 0 <= r < c for r in skip):
        raise ValueError(f"r_skip entries must be block indices in 0..{c - 1}, got {sorted(skip)}")
    c_tx = c - len(skip)
    if c_tx == 0:
        return [0] * c
    g_sym = g // unit
    gamma = g_sym % c_tx
    lengths = []
    j = 0
    for r in range(c):
        if r in skip:
            lengths.append(0)
            continue
        lengths.append(unit * (g_sym // c_tx if j <= c_tx - gamma - 1 else -(-g_sym // c_tx)))
        j += 1
    return lengths
