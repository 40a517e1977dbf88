"""numba kernels of the LTE turbo code (TS 36.212 §5.1.3.2): encoder, the plain reference BCJR and the
windowed int16 max-log-MAP decoder.

Trellis of the constituent encoder (g0 = 1 + D^2 + D^3 feedback, g1 = 1 + D + D^3 forward): the state
is s = 4 s1 + 2 s2 + s3 with s1 the newest register bit. For input u the register input is
a = u ^ s2 ^ s3, the parity p = a ^ s1 ^ s3, the next state 4 a + 2 s1 + s2. From-states 4 s1 + 2 s2 + {0, 1}
share the to-states 2 s1 + s2 (a = 0) and 4 + 2 s1 + s2 (a = 1): a radix-2 butterfly whose two branch
metrics are +g and -g, with g = +/-(Lu + Lp) or +/-(Lu - Lp) (u ^ p = s1 ^ s2 on every branch).

Fast decoder layout: the K bits (plus P forced-zero pad steps in front, so that 16 divides K + P) are cut
into 16 windows of W = (K + P) / 16 steps; window w is SIMD lane w. Each decoder has a flat int16
workspace of rows, one per step t = -G .. W + G - 1 of every window (row r is t = r - G), so every window
also sees G steps of its neighbours' data as a training guard, started from the neighbours' state metrics
of the previous iteration ("next iteration initialisation", NII). A row is a record of ROW int16: 8 x 16
state metrics (alpha in the forward pass, overwritten by beta in the backward pass), then the a-priori,
systematic and parity LLRs of its 16 lanes. Lane 0's guard and the pad are forced-zero steps from
state 0; lane 15's guard holds the three trellis termination steps and then forced-zero steps ending in
state 0, so the windowed trellis needs no special case for the tail.

Why rows and slices (found by reading the LLVM IR and assembly, `inspect_asm`): numba indexes arrays
Python-style, so an index it cannot prove non-negative gets a wrap-around select, and LLVM then sees no
affine address and vectorises nothing; in a backward (decreasing) loop it cannot prove it. Each step
therefore takes a slice of two (or three) rows and indexes it with constants plus the lane: the slice
start absorbs the row, the indices are provably non-negative, every load and store of the step hits the
same slice at constant distances, so LLVM needs no runtime alias check and turns each 16-lane loop into
256-bit integer instructions (vpaddw / vpmaxsw / vpmulhw). int16 gives 16 lanes per instruction, twice
float32. The interleaver exchange between the decoders is a per-row lane permutation when 16 divides K
(QPP interleavers are contention-free for these windows); it is written as generic LLVM IR through
numba's extension API (`numba.extending.intrinsic`), which the X86 backend emits as one vpermw per row.
"""
from __future__ import annotations

import numpy as np
from llvmlite import ir
from numba import njit, types
from numba.extending import intrinsic

from radio.crc import _remainder

LANES = 16  # windows decoded side by side, one per SIMD lane


def guard_steps(n_win: int) -> int:
    """Training steps each window takes from its neighbours, for windows of n_win steps.

    Boundary errors touch a share ~G/W of a window's bits, so short windows need longer guards.
    Measured against the plain decoder (paired frames, McNemar): G = 16 loses nothing at K = 6144
    (W = 384) and 3072, but 5% FER at K = 1056 (W = 66) and 7% at K = 40 (W = 3); G = 32 closes the gap
    at K = 1056 and 256, G = 48 at K = 40 (a window then sees the whole block)."""
    if n_win >= 192:
        return 16
    if n_win >= 16:
        return 32
    return 48


# Fixed-point scaling of the int16 decoder. Max-log-MAP is homogeneous in its inputs (max, +, and the
# constant extrinsic scaling), so the channel LLRs are first scaled so that their mean magnitude is
# Q_MEAN (16 measurably lost FER against the float decoder, 32 does not); CLIP_CH and CLIP_EXT keep
# every metric inside int16: state metric spread <= 6 max|gamma| <= 6 (2 CLIP_CH + CLIP_EXT) = 12276 and
# the doubled extrinsic |2 Lext| <= 2 spread + 2 CLIP_CH = 25574 < 32767.
Q_MEAN = 32.0
CLIP_CH = 511
CLIP_EXT = 1024
FORCE = 1024  # systematic and parity LLR of a forced zero step (pad, guard before window 0, after tail)
NEG = -8192  # metric of the excluded states at a known starting state

_FAST = dict(cache=True, nogil=True, fastmath=True, error_model="numpy", boundscheck=False)
# Reassociation (to vectorise sums) but no finite-math assumption: NaN and inf must stay detectable.
_SUM = dict(cache=True, nogil=True, fastmath={"reassoc", "nsz", "contract"}, error_model="numpy", boundscheck=False)
_PLAIN = dict(cache=True, nogil=True, error_model="numpy")
# Row kernels are inlined into their loops by numba (LLVM would keep the larger ones out of line).
_ROW = dict(_FAST, inline="always")

i16 = np.int16
i32 = np.int32


# --------------------------------------------------------------------------------------------- encoder


@njit(**_PLAIN)
def encode_kernel(c, pi):
    """d(0), d(1), d(2) of the PCCC with trellis termination, tail bits as placed in §5.1.3.2.2."""
    k_len = c.size
    d = np.zeros((3, k_len + 4), np.uint8)
    x = np.zeros((2, 3), np.uint8)  # tail systematic bits x_K.., x'_K..
    z = np.zeros((2, 3), np.uint8)  # tail parity bits z_K.., z'_K..
    for enc in range(2):
        s1 = 0
        s2 = 0
        s3 = 0
        for k in range(k_len):
            u = c[k] if enc == 0 else c[pi[k]]
            a = u ^ s2 ^ s3
            p = a ^ s1 ^ s3
            if enc == 0:
                d[0, k] = u
                d[1, k] = p
            else:
                d[2, k] = p
            s3 = s2
            s2 = s1
            s1 = a
        for i in range(3):
            # Switch in the feedback position: the input equals the feedback, so the register fills with 0.
            u = s2 ^ s3
            p = s1 ^ s3
            x[enc, i] = u
            z[enc, i] = p
            s3 = s2
            s2 = s1
            s1 = 0
    d[0, k_len], d[1, k_len], d[2, k_len] = x[0, 0], z[0, 0], x[0, 1]
    d[0, k_len + 1], d[1, k_len + 1], d[2, k_len + 1] = z[0, 1], x[0, 2], z[0, 2]
    d[0, k_len + 2], d[1, k_len + 2], d[2, k_len + 2] = x[1, 0], z[1, 0], x[1, 1]
    d[0, k_len + 3], d[1, k_len + 3], d[2, k_len + 3] = z[1, 1], x[1, 2], z[1, 2]
    return d


@njit(**_PLAIN)
def tail_llrs(llr):
    """(systematic, parity) LLRs of the 3 termination steps of encoder 1 and 2 from rows d(0..2) (§5.1.3.2.2)."""
    k_len = llr.shape[1] - 4
    ts = np.empty((2, 3), np.float64)
    tp = np.empty((2, 3), np.float64)
    ts[0, 0], tp[0, 0], ts[0, 1] = llr[0, k_len], llr[1, k_len], llr[2, k_len]
    tp[0, 1], ts[0, 2], tp[0, 2] = llr[0, k_len + 1], llr[1, k_len + 1], llr[2, k_len + 1]
    ts[1, 0], tp[1, 0], ts[1, 1] = llr[0, k_len + 2], llr[1, k_len + 2], llr[2, k_len + 2]
    tp[1, 1], ts[1, 2], tp[1, 2] = llr[0, k_len + 3], llr[1, k_len + 3], llr[2, k_len + 3]
    return ts, tp


# ---------------------------------------------------------------------------------- plain reference BCJR


@njit(**_PLAIN)
def _max_star(a, b, logmap):
    m = max(a, b)
    if logmap and m > -1e300:
        return m + np.log1p(np.exp(-abs(a - b)))
    return m


@njit(**_PLAIN)
def bcjr_reference(ls, lp, la, tail_s, tail_p, next_state, parity, logmap):
    """Extrinsic LLRs of one constituent decoder: plain BCJR over the K + 3 step terminated trellis.

    Branch metric of input u, parity p: ((1 - 2u)(Ls + La) + (1 - 2p) Lp) / 2; max-log-MAP when
    `logmap` is False, exact log-MAP (Jacobian logarithm) when True. Start and end state 0.
    """
    k_len = ls.size
    n = k_len + 3
    neg = -1e308
    alpha = np.full((n + 1, 8), neg)
    beta = np.full((n + 1, 8), neg)
    alpha[0, 0] = 0.0
    beta[n, 0] = 0.0
    lu = np.empty(n)
    lpar = np.empty(n)
    for k in range(k_len):
        lu[k] = ls[k] + la[k]
        lpar[k] = lp[k]
    for i in range(3):
        lu[k_len + i] = tail_s[i]
        lpar[k_len + i] = tail_p[i]
    for k in range(n):
        for s in range(8):
            if alpha[k, s] <= neg:
                continue
            for u in range(2):
                ns = next_state[s, u]
                g = 0.5 * ((1 - 2 * u) * lu[k] + (1 - 2 * parity[s, u]) * lpar[k])
                alpha[k + 1, ns] = _max_star(alpha[k + 1, ns], alpha[k, s] + g, logmap)
    for k in range(n - 1, -1, -1):
        for s in range(8):
            for u in range(2):
                ns = next_state[s, u]
                if beta[k + 1, ns] <= neg:
                    continue
                g = 0.5 * ((1 - 2 * u) * lu[k] + (1 - 2 * parity[s, u]) * lpar[k])
                beta[k, s] = _max_star(beta[k, s], beta[k + 1, ns] + g, logmap)
    le = np.empty(k_len)
    for k in range(k_len):
        m0 = neg
        m1 = neg
        for s in range(8):
            if alpha[k, s] <= neg:
                continue
            for u in range(2):
                ns = next_state[s, u]
                if beta[k + 1, ns] <= neg:
                    continue
                g = 0.5 * ((1 - 2 * u) * lu[k] + (1 - 2 * parity[s, u]) * lpar[k])
                if u == 0:
                    m0 = _max_star(m0, alpha[k, s] + g + beta[k + 1, ns], logmap)
                else:
                    m1 = _max_star(m1, alpha[k, s] + g + beta[k + 1, ns], logmap)
        le[k] = m0 - m1 - lu[k]
    return le


# ------------------------------------------------------------------------------ windowed int16 decoder

# One record of int16 per trellis row (a step of every window), in the decoder's workspace:
ROW = 176
M_OFF = 0  # 8 states x 16 lanes: alpha (forward pass), then beta once the row's extrinsic is out
P_OFF = 128  # a-priori in: the other decoder's doubled extrinsic, replaced by the scaled a-priori
S_OFF = 144  # systematic LLR
Q_OFF = 160  # parity LLR


@njit(**_ROW)
def _alpha_step(a0, a1, a2, a3, a4, a5, a6, a7, g0, g1):
    """Next-row alpha from four radix-2 butterflies; g0 = Lu + Lp, g1 = Lu - Lp (not normalised)."""
    return (max(i16(a0 + g0), i16(a1 - g0)), max(i16(a2 - g1), i16(a3 + g1)),
            max(i16(a4 + g1), i16(a5 - g1)), max(i16(a6 - g0), i16(a7 + g0)),
            max(i16(a0 - g0), i16(a1 + g0)), max(i16(a2 + g1), i16(a3 - g1)),
            max(i16(a4 - g1), i16(a5 + g1)), max(i16(a6 + g0), i16(a7 - g0)))


@njit(**_ROW)
def _beta_step(b0, b1, b2, b3, b4, b5, b6, b7, g0, g1):
    """This-row beta from the next row's, four radix-2 butterflies (not normalised)."""
    return (max(i16(b0 + g0), i16(b4 - g0)), max(i16(b0 - g0), i16(b4 + g0)),
            max(i16(b1 - g1), i16(b5 + g1)), max(i16(b1 + g1), i16(b5 - g1)),
            max(i16(b2 + g1), i16(b6 - g1)), max(i16(b2 - g1), i16(b6 + g1)),
            max(i16(b3 - g0), i16(b7 + g0)), max(i16(b3 + g0), i16(b7 - g0)))


@njit(**_ROW)
def _extrinsic(a0, a1, a2, a3, a4, a5, a6, a7, b0, b1, b2, b3, b4, b5, b6, b7, lp):
    """Doubled extrinsic 2 Lext: branches grouped by (u, p), only the parity term of the metric kept."""
    m00 = max(max(i16(a0 + b0), i16(a1 + b4)), max(i16(a6 + b7), i16(a7 + b3)))
    m01 = max(max(i16(a2 + b5), i16(a3 + b1)), max(i16(a4 + b2), i16(a5 + b6)))
    m10 = max(max(i16(a2 + b1), i16(a3 + b5)), max(i16(a4 + b6), i16(a5 + b2)))
    m11 = max(max(i16(a0 + b4), i16(a1 + b0)), max(i16(a6 + b3), i16(a7 + b7)))
    return i16(max(i16(m00 + lp), i16(m01 - lp)) - max(i16(m10 + lp), i16(m11 - lp)))


@njit(**_ROW)
def _store8(v, o, n0, n1, n2, n3, n4, n5, n6, n7, ref):
    """State metrics minus `ref` (normalisation: int16 metrics stay bounded) at v[o + 16 s]."""
    v[o] = i16(n0 - ref)
    v[o + 16] = i16(n1 - ref)
    v[o + 32] = i16(n2 - ref)
    v[o + 48] = i16(n3 - ref)
    v[o + 64] = i16(n4 - ref)
    v[o + 80] = i16(n5 - ref)
    v[o + 96] = i16(n6 - ref)
    v[o + 112] = i16(n7 - ref)


@njit(**_ROW)
def _apriori(v, l, sn, cl, ncl):
    """Scaled, clipped a-priori floor(2 Lext * sn / 2^16) from the other decoder's raw doubled
    extrinsic: one multiply-high (vpmulhw). Its floor bias of half a unit is 1/64 of the mean |LLR|."""
    return min(max(i16((i32(v[P_OFF + l]) * sn) >> 16), ncl), cl)


@njit(**_ROW)
def _forward_rows2(v, sn, cl, ncl):
    """alpha of rows 1 and 2 of v from row 0, a-priori of rows 0 and 1 scaled in place; row 1's
    alpha is left unnormalised (a per-lane offset the extrinsic does not see), saving 8 operations."""
    for l in range(16):
        a = _apriori(v, l, sn, cl, ncl)
        v[P_OFF + l] = a
        lu = i16(v[S_OFF + l] + a)
        lp = v[Q_OFF + l]
        n0, n1, n2, n3, n4, n5, n6, n7 = _alpha_step(v[l], v[16 + l], v[32 + l], v[48 + l], v[64 + l],
                                                     v[80 + l], v[96 + l], v[112 + l], i16(lu + lp), i16(lu - lp))
        _store8(v, ROW + l, n0, n1, n2, n3, n4, n5, n6, n7, 0)
        a = _apriori(v, ROW + l, sn, cl, ncl)
        v[ROW + P_OFF + l] = a
        lu = i16(v[ROW + S_OFF + l] + a)
        lp = v[ROW + Q_OFF + l]
        m0, m1, m2, m3, m4, m5, m6, m7 = _alpha_step(n0, n1, n2, n3, n4, n5, n6, n7, i16(lu + lp), i16(lu - lp))
        _store8(v, 2 * ROW + l, m0, m1, m2, m3, m4, m5, m6, m7, m0)


@njit(**_ROW)
def _forward_row(v, sn, cl, ncl):
    """alpha of row 1 of v from row 0; the a-priori of row 0 scaled in place."""
    for l in range(16):
        a = _apriori(v, l, sn, cl, ncl)
        v[P_OFF + l] = a
        lu = i16(v[S_OFF + l] + a)
        lp = v[Q_OFF + l]
        n0, n1, n2, n3, n4, n5, n6, n7 = _alpha_step(v[l], v[16 + l], v[32 + l], v[48 + l], v[64 + l],
                                                     v[80 + l], v[96 + l], v[112 + l], i16(lu + lp), i16(lu - lp))
        _store8(v, ROW + l, n0, n1, n2, n3, n4, n5, n6, n7, n0)


@njit(**_ROW)
def _backward_guard_row(v, sn, cl, ncl):
    """beta of row 0 of v from row 1, in a guard row (the a-priori is still raw, no output)."""
    o = ROW + M_OFF
    for l in range(16):
        lu = i16(v[S_OFF + l] + _apriori(v, l, sn, cl, ncl))
        lp = v[Q_OFF + l]
        n0, n1, n2, n3, n4, n5, n6, n7 = _beta_step(v[o + l], v[o + 16 + l], v[o + 32 + l], v[o + 48 + l],
                                                    v[o + 64 + l], v[o + 80 + l], v[o + 96 + l], v[o + 112 + l],
                                                    i16(lu + lp), i16(lu - lp))
        _store8(v, M_OFF + l, n0, n1, n2, n3, n4, n5, n6, n7, n0)


@njit(**_ROW)
def _backward_rows2(v, out):
    """Rows 1 then 0 of v: doubled extrinsic (out[16:32], out[0:16]) from alpha, the next row's beta
    and the parity, then the row's beta (over its alpha); row 1's beta stays unnormalised."""
    o = 2 * ROW + M_OFF
    for l in range(16):
        a0 = v[ROW + l]
        a1 = v[ROW + 16 + l]
        a2 = v[ROW + 32 + l]
        a3 = v[ROW + 48 + l]
        a4 = v[ROW + 64 + l]
        a5 = v[ROW + 80 + l]
        a6 = v[ROW + 96 + l]
        a7 = v[ROW + 112 + l]
        b0 = v[o + l]
        b1 = v[o + 16 + l]
        b2 = v[o + 32 + l]
        b3 = v[o + 48 + l]
        b4 = v[o + 64 + l]
        b5 = v[o + 80 + l]
        b6 = v[o + 96 + l]
        b7 = v[o + 112 + l]
        lp = v[ROW + Q_OFF + l]
        lu = i16(v[ROW + S_OFF + l] + v[ROW + P_OFF + l])
        out[16 + l] = _extrinsic(a0, a1, a2, a3, a4, a5, a6, a7, b0, b1, b2, b3, b4, b5, b6, b7, lp)
        b0, b1, b2, b3, b4, b5, b6, b7 = _beta_step(b0, b1, b2, b3, b4, b5, b6, b7, i16(lu + lp), i16(lu - lp))
        _store8(v, ROW + M_OFF + l, b0, b1, b2, b3, b4, b5, b6, b7, 0)
        lp = v[Q_OFF + l]
        lu = i16(v[S_OFF + l] + v[P_OFF + l])
        out[l] = _extrinsic(v[l], v[16 + l], v[32 + l], v[48 + l], v[64 + l], v[80 + l], v[96 + l], v[112 + l],
                            b0, b1, b2, b3, b4, b5, b6, b7, lp)
        b0, b1, b2, b3, b4, b5, b6, b7 = _beta_step(b0, b1, b2, b3, b4, b5, b6, b7, i16(lu + lp), i16(lu - lp))
        _store8(v, M_OFF + l, b0, b1, b2, b3, b4, b5, b6, b7, b0)


@njit(**_ROW)
def _backward_row(v, out):
    """Row 0 of v: doubled extrinsic (out) from alpha, row 1's beta and the parity, then its beta."""
    o = ROW + M_OFF
    for l in range(16):
        b0 = v[o + l]
        b1 = v[o + 16 + l]
        b2 = v[o + 32 + l]
        b3 = v[o + 48 + l]
        b4 = v[o + 64 + l]
        b5 = v[o + 80 + l]
        b6 = v[o + 96 + l]
        b7 = v[o + 112 + l]
        lp = v[Q_OFF + l]
        lu = i16(v[S_OFF + l] + v[P_OFF + l])
        out[l] = _extrinsic(v[l], v[16 + l], v[32 + l], v[48 + l], v[64 + l], v[80 + l], v[96 + l], v[112 + l],
                            b0, b1, b2, b3, b4, b5, b6, b7, lp)
        b0, b1, b2, b3, b4, b5, b6, b7 = _beta_step(b0, b1, b2, b3, b4, b5, b6, b7, i16(lu + lp), i16(lu - lp))
        _store8(v, M_OFF + l, b0, b1, b2, b3, b4, b5, b6, b7, b0)


@njit(**_FAST)
def siso16(ws, ext, nii, n_win, guard, snum):
    """One constituent max-log-MAP pass over the 16 windows of workspace `ws` (rows of ROW int16).

    In: systematic, parity and raw a-priori (the other decoder's doubled extrinsic) per row. The
    a-priori is scaled by snum / 2^16 (snum = scaling * 2^15: doubled extrinsic -> scaled extrinsic)
    and clipped. Out: the doubled extrinsic 2 Lext of rows G .. G + W - 1 in ext (W x 16, compact so
    that the exchange reads it from L1 cache). Metrics are doubled too: branch metric
    +/-(Ls + La) +/- Lp. `nii` holds the start metrics of the forward (first 128) and backward (last
    128) guard runs and is updated for the next iteration. Steps go two rows at a time, keeping the
    middle row's metrics in registers.
    """
    n_fwd = n_win + guard
    n_rows = n_win + 2 * guard
    sn = i16(snum)
    cl = i16(CLIP_EXT)
    ncl = i16(-CLIP_EXT)
    for i in range(128):
        ws[M_OFF + i] = nii[i]
    for r in range(0, n_fwd - 1, 2):
        _forward_rows2(ws[r * ROW: r * ROW + 3 * ROW], sn, cl, ncl)
    if n_fwd % 2:
        r = n_fwd - 1
        _forward_row(ws[r * ROW: r * ROW + 2 * ROW], sn, cl, ncl)
    # Window w + 1 starts its next forward guard where window w is G steps before its end.
    o = n_win * ROW + M_OFF
    for s in range(8):
        for l in range(1, 16):
            nii[s * 16 + l] = ws[o + s * 16 + l - 1]
    o = n_rows * ROW + M_OFF
    for i in range(128):
        ws[o + i] = nii[128 + i]
    for r in range(n_rows - 1, n_fwd - 1, -1):
        _backward_guard_row(ws[r * ROW: r * ROW + 2 * ROW], sn, cl, ncl)
    for r in range(n_fwd - 2, guard - 1, -2):
        _backward_rows2(ws[r * ROW: r * ROW + 3 * ROW], ext[(r - guard) * 16: (r - guard) * 16 + 32])
    if n_win % 2:
        _backward_row(ws[guard * ROW: guard * ROW + 2 * ROW], ext[:16])
    # Window w - 1 starts its next backward guard where window w is G steps after its start.
    o = 2 * guard * ROW + M_OFF
    for s in range(8):
        for l in range(15):
            nii[128 + s * 16 + l] = ws[o + s * 16 + l + 1]


@njit(**_FAST)
def exchange16(src, idx, dst):
    """Interleave/deinterleave: the raw a-priori of every row of dst from the other decoder's extrinsic."""
    n_rows = idx.size // 16
    for r in range(n_rows):
        o = r * ROW + P_OFF
        for l in range(16):
            dst[o + l] = src[idx[r * 16 + l]]


@intrinsic
def _permute16(typingctx, dst, dst_off, src, src_off, lanes, mask, off):
    """dst[dst_off + l] = src[src_off + lanes[off + l]] & mask[off + l] for l < 16 (int16 arrays).

    Written as generic LLVM IR, a vector load and extracts at indices taken from a vector, which the
    X86 backend turns into one variable permute (vpermw with AVX-512BW/VL, shuffles otherwise)."""
    sig = types.void(dst, dst_off, src, src_off, lanes, mask, off)

    def codegen(context, builder, signature, args):
        vty = ir.VectorType(ir.IntType(16), 16)

        def vector_ptr(i, offset):
            data = context.make_array(signature.args[i])(context, builder, args[i]).data
            return builder.bitcast(builder.gep(data, [offset]), vty.as_pointer())

        values = builder.load(vector_ptr(2, args[3]), align=2)
        # Masking the lane indices as a vector (not per element) keeps the pattern LLVM recognises.
        lane = builder.and_(builder.load(vector_ptr(4, args[6]), align=2), ir.Constant(vty, [15] * 16))
        out = ir.Constant(vty, None)
        for i in range(16):
            k = ir.Constant(ir.IntType(32), i)
            out = builder.insert_element(out, builder.extract_element(values, builder.extract_element(lane, k)), k)
        out = builder.and_(out, builder.load(vector_ptr(5, args[6]), align=2))
        builder.store(out, vector_ptr(0, args[1]), align=2)
        return context.get_dummy_value()

    return sig, codegen


@njit(**_FAST)
def exchange16_rows(src, rows, lanes, mask, dst):
    """exchange16 for a contention-free layout: row r of dst takes its 16 a-priori values from the
    single extrinsic row rows[r] (lane permutation `lanes`, forced and tail lanes masked to 0)."""
    for r in range(rows.size):
        _permute16(dst, r * ROW + P_OFF, src, rows[r] * 16, lanes, mask, r * 16)


@njit(**_SUM)
def _mean_abs(x):
    total = 0.0
    for i in range(x.size):
        total += abs(x[i])
    return total / x.size


@njit(**_FAST)
def _quantise(x, scale, out):
    """out = clip(round(x * scale), +/-CLIP_CH); offset so that truncation is floor (x is finite)."""
    hi = CLIP_CH + 0.5 + CLIP_CH + 1
    for i in range(x.size):
        v = min(max(x[i] * scale + (CLIP_CH + 1.5), 1.0), hi)
        out[i] = i16(i32(v) - (CLIP_CH + 1))


@njit(**_FAST)
def _place(q, idx, ws, off):
    """ws[row * ROW + off + lane] = q[idx[row * 16 + lane]]: quantised LLRs into the window layout."""
    for r in range(idx.size // 16):
        o = r * ROW + off
        for l in range(16):
            ws[o + l] = q[idx[r * 16 + l]]


@njit(**_PLAIN)
def start_metrics():
    """NII start metrics before the first iteration: unknown state, except window 0 starts and
    window 15 ends (after the forced-zero guard) in state 0."""
    nii = np.zeros(256, np.int16)
    for s in range(1, 8):
        nii[s * 16] = NEG
        nii[128 + s * 16 + 15] = NEG
    return nii


@njit(**_PLAIN)
def init16(llr, tab, n_win, guard):
    """Workspaces of both decoders: quantised systematic/parity rows (window layout), zero a-priori;
    extrinsic arrays whose last entry, never written, is the zero a-priori of forced and tail steps."""
    flat = llr.ravel()
    mean = _mean_abs(flat)
    if not np.isfinite(mean):
        raise ValueError("llr holds a NaN or an infinity")
    scale = Q_MEAN / mean if mean > 0.0 else 1.0
    q = np.empty(flat.size + 1, np.int16)
    _quantise(flat, scale, q)
    q[flat.size] = FORCE  # forced-zero steps: pad, guard before window 0, after the tail
    n_rows = n_win + 2 * guard
    size = (n_rows + 1) * ROW
    ws1 = np.empty(size, np.int16)
    ws2 = np.empty(size, np.int16)
    _place(q, tab[0], ws1, S_OFF)
    _place(q, tab[1], ws1, Q_OFF)
    _place(q, tab[2], ws2, S_OFF)
    _place(q, tab[3], ws2, Q_OFF)
    for r in range(n_rows):
        ws1[r * ROW + P_OFF: r * ROW + P_OFF + 16] = 0
    ext1 = np.empty(n_win * 16 + 1, np.int16)
    ext2 = np.empty(n_win * 16 + 1, np.int16)
    ext1[n_win * 16] = 0
    ext2[n_win * 16] = 0
    return ws1, ws2, ext1, ext2, start_metrics(), start_metrics()


@njit(**_PLAIN)
def _exchange(src, tab, rows, lanes, which, dst):
    if rows.shape[1] > 0:
        exchange16_rows(src, rows[which], lanes[2 * which], lanes[2 * which + 1], dst)
    else:
        exchange16(src, tab[4 + which], dst)


@njit(**_PLAIN)
def iterate16(ws1, ws2, ext1, ext2, nii1, nii2, tab, rows, lanes, n_win, guard, snum, iterations, more):
    """`iterations` full turbo iterations: decoder 1, interleave, decoder 2, deinterleave (the last
    deinterleave only when `more` iterations will follow). With rows/lanes of a contention-free
    layout (rows.shape[1] > 0) the exchanges permute whole rows, else they gather through tab[4:6]."""
    for it in range(iterations):
        siso16(ws1, ext1, nii1, n_win, guard, snum)
        _exchange(ext1, tab, rows, lanes, 0, ws2)
        siso16(ws2, ext2, nii2, n_win, guard, snum)
        if more or it < iterations - 1:
            _exchange(ext2, tab, rows, lanes, 1, ws1)


@njit(**_FAST)
def _signs(ws2, ext2, n_win, guard, out):
    """1 where decoder 2's a-posteriori LLR 2 (Ls + La) + 2 Lext is negative, in (W, 16) layout."""
    for t in range(n_win):
        v = ws2[(t + guard) * ROW: (t + guard) * ROW + ROW]
        e = ext2[t * 16: t * 16 + 16]
        o = out[t * 16: t * 16 + 16]
        for l in range(16):
            total = i32(i32(2 * i32(v[S_OFF + l] + v[P_OFF + l])) + e[l])
            o[l] = np.uint8(total < 0)


@njit(**_FAST)
def decide16(ws2, ext2, out_pos, n_win, guard):
    """Hard decisions in natural order from decoder 2's a-posteriori LLRs."""
    signs = np.empty(n_win * 16, np.uint8)
    _signs(ws2, ext2, n_win, guard, signs)
    bits = np.empty(out_pos.size, np.uint8)
    for k in range(out_pos.size):
        bits[k] = signs[out_pos[k]]
    return bits


@njit(**_PLAIN)
def decode16(llr, tab, rows, lanes, out_pos, n_win, guard, snum, iterations):
    """Windowed int16 max-log-MAP turbo decoding, `iterations` full iterations, hard decisions."""
    ws1, ws2, ext1, ext2, nii1, nii2 = init16(llr, tab, n_win, guard)
    iterate16(ws1, ws2, ext1, ext2, nii1, nii2, tab, rows, lanes, n_win, guard, snum, iterations, False)
    return decide16(ws2, ext2, out_pos, n_win, guard)


@njit(**_PLAIN)
def decode16_crc(llr, tab, rows, lanes, out_pos, n_win, guard, snum, iterations, crc_table, crc_len, crc_poly):
    """decode16 stopping after the first iteration whose hard decisions pass the CRC (crc_table,
    crc_len, crc_poly of radio.crc): (bits, iterations run, CRC passed)."""
    ws1, ws2, ext1, ext2, nii1, nii2 = init16(llr, tab, n_win, guard)
    for it in range(1, iterations + 1):
        iterate16(ws1, ws2, ext1, ext2, nii1, nii2, tab, rows, lanes, n_win, guard, snum, 1, True)
        bits = decide16(ws2, ext2, out_pos, n_win, guard)
        if _remainder(bits, crc_table, crc_len, crc_poly) == 0:
            return bits, it, True
    return bits, iterations, False
