"""A vehicle's event log, vehicle-<id>.csv: its rows and their text, one format at both levels of detail.

The vehicle process writes the row dicts through csv.DictWriter (node/process.py); the system level
writes ~10^6 reception rows per simulated second for hundreds of vehicles and formats them in one
compiled pass (`reception_rows`) to exactly the bytes DictWriter writes for the same dicts
(LOG_FIELDS order, missing fields empty, \\r\\n line ends).
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["LOG_FIELDS", "RSRP_TEXT_RANGE_DBM", "rsrp_to_dbm", "rsrps_to_dbm", "rsrp_texts", "log_line", "tx_row", "tx_rows",
           "cbr_row", "end_row", "presence_row", "reception_rows"]

# The RSRPs the compiled formatting writes (reception_rows: the system level's, bounded by 33 dBm of
# transmit power); rsrp_texts formats any float.
RSRP_TEXT_RANGE_DBM = (-300.0, 50.0)

LOG_FIELDS = ("subframe", "event", "peer", "seq", "subchannel", "created_subframe", "rsrp_dbm", "n_subchannels", "cbr")


def rsrp_to_dbm(rsrp_mw: float) -> float:
    """A log's PSSCH-RSRP in dBm (-inf for none measured)."""
    return 10 * math.log10(rsrp_mw) if rsrp_mw > 0 else -math.inf


@njit(cache=True, nogil=True)
def rsrps_to_dbm(rsrp_mw):
    """rsrp_to_dbm of each RSRP (mW) of an array, in one pass: both take math.log10, the same number."""
    out = np.empty(rsrp_mw.size)
    for n in range(rsrp_mw.size):
        out[n] = 10 * math.log10(rsrp_mw[n]) if rsrp_mw[n] > 0 else -math.inf
    return out


def rsrp_texts(rsrp_dbm) -> list[str]:
    """The log's text of PSSCH-RSRPs in dBm: the nearest tenth (rint of 10 x), one decimal; "-inf" for none.
    Beyond what any receiver measures (RSRP_TEXT_RANGE_DBM) Python's "%.1f", whatever the value."""
    dbm = np.asarray(rsrp_dbm, float).ravel()
    text, lengths = _rsrp_column(dbm)
    ends = np.cumsum(lengths)
    raw = text.tobytes().decode("ascii")
    out = [raw[e - n:e] for e, n in zip(ends.tolist(), lengths.tolist())]
    lo, hi = RSRP_TEXT_RANGE_DBM
    for i in np.flatnonzero((dbm < lo) | (dbm > hi) | np.isnan(dbm)).tolist():
        if dbm[i] != -np.inf:
            out[i] = f"{dbm[i]:.1f}"
    return out


def log_line(row: dict) -> str:
    """One row as csv.DictWriter writes it (LOG_FIELDS order, missing fields empty, \\r\\n)."""
    return ",".join([str(row.get(name, "")) for name in LOG_FIELDS]) + "\r\n"


def tx_row(subframe: int, packet) -> dict:
    """The row of a packet (node.traffic.Packet) sent in this subframe."""
    return dict(subframe=subframe, event="tx", peer="", seq=packet.seq, subchannel=packet.subchannel,
                created_subframe=packet.created_subframe, rsrp_dbm="", n_subchannels=packet.n_subchannels)


def cbr_row(subframe: int, cbr: float) -> dict:
    """The row of a channel busy ratio (empty when NaN: nothing sensed in the window)."""
    return dict(subframe=subframe, event="cbr", cbr="" if cbr != cbr else f"{cbr:.4f}")


def presence_row(subframe: int, present: bool) -> dict:
    """The row of a vehicle entering the road (`enter`: on it from this subframe) or leaving it (`leave`:
    off it from this subframe; at subframe 0, a vehicle not on the road when the run starts)."""
    return dict(subframe=subframe, event="enter" if present else "leave")


def end_row(completed: int) -> dict:
    """The log's last row: the subframes the vehicle fully processed (an interrupted run is judged up to there)."""
    return dict(subframe=completed, event="end", peer="", seq="", subchannel="", created_subframe="", rsrp_dbm="")


def reception_rows(k: int, tx, crc_ok, rsrp_dbm, sender_id, seq, subchannel, created, n_subchannels
                   ) -> tuple[np.ndarray, np.ndarray]:
    """The rows VehicleStack.hear writes for decoded SCIs of subframe k, as ASCII bytes (uint8) and each
    row's length: an "rx" row where the PSSCH passed its CRC, a "pssch_crc_fail" row where not. Entry n
    is transmission tx[n], whose sender id, sequence number, subchannel, created subframe and L_subCH
    are those arrays at tx[n]."""
    return _reception_rows(int(k), np.asarray(tx, np.int64), np.asarray(crc_ok, np.bool_),
                           np.asarray(rsrp_dbm, np.float64), np.asarray(sender_id, np.int64),
                           np.asarray(seq, np.int64), np.asarray(subchannel, np.int64),
                           np.asarray(created, np.int64), np.asarray(n_subchannels, np.int64))


def tx_rows(k: int, seq, subchannel, created, n_subchannels) -> tuple[np.ndarray, np.ndarray]:
    """The "tx" rows (tx_row) of packets sent in subframe k, as ASCII bytes and each row's length, the
    bytes log_line writes: a compiled pass for a caller with many vehicles (the system level)."""
    return _tx_rows(int(k), np.asarray(seq, np.int64), np.asarray(subchannel, np.int64),
                    np.asarray(created, np.int64), np.asarray(n_subchannels, np.int64))


_TX = np.frombuffer(b",tx,,", np.uint8)
_RX = np.frombuffer(b",rx,", np.uint8)
_FAIL = np.frombuffer(b",pssch_crc_fail,,,", np.uint8)
_MINUS_INF = np.frombuffer(b"-inf", np.uint8)
_ROW_END = np.frombuffer(b",\r\n", np.uint8)
_POWERS_OF_TEN = np.array([10 ** n for n in range(19)], np.int64)
_ROW_BYTES = 128  # longer than any row: five 20-digit integers, an RSRP and the fixed text


@njit(cache=True, nogil=True)
def _put_int(out, pos, value):
    """Decimal digits of an integer at out[pos:], as str(int) writes them; the position after them."""
    if value < 0:
        out[pos] = 45  # '-'
        pos += 1
        value = -value
    n = 1
    while n < _POWERS_OF_TEN.size and value >= _POWERS_OF_TEN[n]:
        n += 1
    for d in range(n - 1, -1, -1):
        out[pos + d] = 48 + value % 10
        value //= 10
    return pos + n


@njit(cache=True, nogil=True)
def _put_bytes(out, pos, text):
    for i in range(text.size):
        out[pos + i] = text[i]
    return pos + text.size


@njit(cache=True, nogil=True)
def _put_rsrp(out, pos, dbm):
    """An RSRP as rsrp_texts writes it: "-inf", or the nearest tenth with one decimal ("-0.0" is "0.0")."""
    if not np.isfinite(dbm):
        return _put_bytes(out, pos, _MINUS_INF)
    tenths = int(np.rint(dbm * 10.0))
    if tenths < 0:
        out[pos] = 45
        pos += 1
        tenths = -tenths
    pos = _put_int(out, pos, tenths // 10)
    out[pos] = 46  # '.'
    out[pos + 1] = 48 + tenths % 10
    return pos + 2


@njit(cache=True, nogil=True)
def _rsrp_column(dbm):
    out = np.empty(dbm.size * 24, np.uint8)
    lengths = np.empty(dbm.size, np.int64)
    pos = 0
    for n in range(dbm.size):
        end = _put_rsrp(out, pos, dbm[n])
        lengths[n] = end - pos
        pos = end
    return out[:pos], lengths


@njit(cache=True, nogil=True)
def _tx_rows(k, seq, subchannel, created, n_subchannels):
    #   k,tx,,seq,subchannel,created_subframe,,n_subchannels,\r\n
    out = np.empty(seq.size * _ROW_BYTES, np.uint8)
    lengths = np.empty(seq.size, np.int64)
    pos = 0
    for n in range(seq.size):
        start = pos
        pos = _put_bytes(out, _put_int(out, pos, k), _TX)
        for value in (seq[n], subchannel[n], created[n]):
            pos = _put_int(out, pos, value)
            out[pos] = 44
            pos += 1
        out[pos] = 44
        pos = _put_int(out, pos + 1, n_subchannels[n])
        out[pos:pos + 3] = _ROW_END
        pos += 3
        lengths[n] = pos - start
    return out[:pos], lengths


@njit(cache=True, nogil=True)
def _reception_rows(k, tx, crc_ok, rsrp_dbm, sender_id, seq, subchannel, created, n_subchannels):
    # A row is subframe + its transmission's fixed text (formatted once per transmission, a CRC
    # pass and a fail each) around its RSRP:
    #   k,rx,peer,seq,subchannel,created_subframe,  rsrp  ,n_subchannels,\r\n
    #   k,pssch_crc_fail,,,subchannel,,              rsrp  ,,\r\n
    n_tx = sender_id.size
    fixed = np.empty((n_tx, 4, _ROW_BYTES), np.uint8)  # per transmission: rx head, rx tail, fail head, fail tail
    size = np.zeros((n_tx, 4), np.int64)
    for t in range(n_tx):
        pos = _put_bytes(fixed[t, 0], 0, _RX)
        for value in (sender_id[t], seq[t], subchannel[t]):
            pos = _put_int(fixed[t, 0], pos, value)
            fixed[t, 0, pos] = 44
            pos += 1
        pos = _put_int(fixed[t, 0], pos, created[t])
        fixed[t, 0, pos] = 44
        size[t, 0] = pos + 1
        fixed[t, 1, 0] = 44
        pos = _put_int(fixed[t, 1], 1, n_subchannels[t])
        fixed[t, 1, pos:pos + 3] = _ROW_END
        size[t, 1] = pos + 3
        pos = _put_int(fixed[t, 2], _put_bytes(fixed[t, 2], 0, _FAIL), subchannel[t])
        fixed[t, 2, pos] = 44
        fixed[t, 2, pos + 1] = 44
        size[t, 2] = pos + 2
        fixed[t, 3, 0] = 44
        fixed[t, 3, 1:4] = _ROW_END
        size[t, 3] = 4
    head = np.empty(24, np.uint8)
    n_head = _put_int(head, 0, k)
    out = np.empty(tx.size * _ROW_BYTES, np.uint8)
    lengths = np.empty(tx.size, np.int64)
    pos = 0
    for n in range(tx.size):
        t = tx[n]
        start = pos
        out[pos:pos + n_head] = head[:n_head]
        pos += n_head
        part = 0 if crc_ok[n] else 2
        out[pos:pos + size[t, part]] = fixed[t, part, :size[t, part]]
        pos = _put_rsrp(out, pos + size[t, part], rsrp_dbm[n])
        out[pos:pos + size[t, part + 1]] = fixed[t, part + 1, :size[t, part + 1]]
        pos += size[t, part + 1]
        lengths[n] = pos - start
    return out[:pos], lengths
