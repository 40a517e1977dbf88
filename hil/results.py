"""Run metrics from the vehicles' event logs: packet reception ratio by distance with the losses by
cause, packet delay, update delay, data age, channel busy ratio, channel occupancy.

Every transmission (sender, subframe, subchannels, seq) is judged at every other vehicle on the road in
its subframe (a vehicle's `enter`/`leave` rows give its stay; off the road it is nobody's receiver):
received;
lost to half duplex (the receiver was itself on air in that subframe); lost to a collision (another
vehicle transmitted on any of the same subchannels in the same subframe: allocations of L_subCH
subchannels overlap anywhere, not only in their first); or lost to propagation (path loss,
shadowing, fading, noise: "channel" in metrics.json's `losses`). Causes are attributed in that order,
so a collision loss is one where the overlap existed, whatever its strength. A collision or
propagation loss is further split by what the receiver logged (`loss_breakdown`): the data lost
after the SCI (a `pssch_crc_fail` row on the transmission's first subchannel in its subframe: the
receiver decoded the SCI, 36.213 §14.2, and the PSSCH failed) or the SCI lost (no such row). When
more `pssch_crc_fail` rows than candidates fall on one (subframe, subchannel), the extra rows are
counted as unattributed; when fewer, they are given to the nearest candidate senders (the strongest,
so the likeliest decoded SCIs: an assumption, the log does not name the sender).

Distances are 3-D between the antennas at the start of the subframe, round the road when its ends
wrap (radio.channel.scene.separation); PRR and the breakdown come per 20 m and per 50 m bin.

Timeliness, in integer ms (every figure is a count of 1 ms subframes, so the CSV histograms are the
exact distributions):
- packet delay: subframe of the reception + 1 - created_subframe: from the generation of the packet
  (the start of its ms) to the end of the subframe it was received in (the transport block is whole
  only at the end of its 1 ms TTI). A packet generated and sent in the same subframe takes 1 ms.
- update delay (per link sender -> receiver): the time between successive receptions of distinct
  packets, counted where the link is within `link_range_m` at the later reception.
- data age (age of information): every 100 ms (t = 100, 200, ...), on each link whose two ends are on
  the road and within `link_range_m` at t that has received at least once before t: t - the newest created_subframe
  received in a subframe before t (so it equals the packet delay just after a reception).
- an `rx` row whose created_subframe is empty, negative or after its subframe times nothing (counted
  as `rx_rows_untimed`); a row repeating the peer's previous seq is not a new packet.
- CBR: the `cbr` rows (36.214 §5.1.30, node.mac.SpsMac.channel_busy_ratio), one per vehicle every
  100 ms, NaN rows (nothing sensed) left out.
Percentiles are the nearest rank (numpy's "inverted_cdf": the smallest value whose CDF reaches q).

The logs are read by a numba CSV parser of our own flat format (no quoting). The first pass reads
every log's transmissions, CRC failures, CBR and `end` rows, and its receptions while they fit
RX_CACHE_BYTES; the second, one receiver at a time (its receptions read again if they were not
kept), judges every transmission at it, CHUNK_TRANSMISSIONS at a time, and times its receptions.
Memory is the transmissions, one log, and the receptions kept.
"""
from __future__ import annotations

import csv
import math
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import numba
import numpy as np

from radio.channel.scene import link_distance

DISTANCE_BIN_M = 50.0  # metrics.json's prr_by_distance
DISTANCE_BINS_M = (20.0, 50.0)  # prr_by_distance.csv
LINK_RANGE_M = 300.0  # update delay and data age: links within this distance (a parameter of compute_metrics)
SAMPLE_EVERY_MS = 100  # data age sampling, as the CBR rows
OUTCOMES = ("received", "half_duplex", "collision_sci_lost", "collision_data_lost",
            "propagation_sci_lost", "propagation_data_lost")
EVENTS = ("tx", "rx", "pssch_crc_fail", "cbr", "end", "enter", "leave")  # codes 1..7 in parsed logs; 0: any other
TX, RX, CRC_FAIL, CBR, END, ENTER, LEAVE = range(1, 8)
TIMELINESS = ("packet_delay", "update_delay", "data_age")  # <name>.csv: <name>_ms, count
_MISSING = -(1 << 62)  # an empty integer field


# ---- reading the logs -------------------------------------------------------------------------------

@numba.njit(cache=True)
def _parse_number(buf, s, e):
    """(value, ok) of the ASCII number buf[s:e]: NaN for an empty field; decimal with an optional
    exponent, or nan / inf. Up to 17 significant digits are kept (a float64 holds no more)."""
    if s == e:
        return np.nan, True
    mantissa, j = 0, s
    while j < e and 48 <= buf[j] <= 57:  # the common case first: a plain non-negative integer
        mantissa = mantissa * 10 + (buf[j] - 48)
        j += 1
    if j == e and e - s <= 17:
        return float(mantissa), True
    i, negative = s, False
    if buf[i] == 45 or buf[i] == 43:  # - +
        negative = buf[i] == 45
        i += 1
    if e - i == 3:
        a, b, c = buf[i] | 32, buf[i + 1] | 32, buf[i + 2] | 32  # lower case
        if a == 110 and b == 97 and c == 110:  # nan
            return np.nan, True
        if a == 105 and b == 110 and c == 102:  # inf
            return (-np.inf if negative else np.inf), True
    mantissa, exponent, digits = 0, 0, False
    while i < e and 48 <= buf[i] <= 57:
        if mantissa < 10**17:
            mantissa = mantissa * 10 + (buf[i] - 48)
        else:
            exponent += 1
        digits = True
        i += 1
    if i < e and buf[i] == 46:  # .
        i += 1
        while i < e and 48 <= buf[i] <= 57:
            if mantissa < 10**17:
                mantissa = mantissa * 10 + (buf[i] - 48)
                exponent -= 1
            digits = True
            i += 1
    if not digits:
        return np.nan, False
    if i < e and (buf[i] | 32) == 101:  # e
        i += 1
        sign = 1
        if i < e and (buf[i] == 45 or buf[i] == 43):
            sign = -1 if buf[i] == 45 else 1
            i += 1
        if i == e:
            return np.nan, False
        power = 0
        while i < e and 48 <= buf[i] <= 57:
            power = min(power * 10 + (buf[i] - 48), 100000)
            i += 1
        exponent += sign * power
    if i != e:
        return np.nan, False
    value = float(mantissa)
    if exponent > 0:
        value *= 10.0 ** exponent
    elif exponent < 0:
        value /= 10.0 ** (-exponent)
    return (-value if negative else value), True


@numba.njit(cache=True)
def _parse_int(buf, s, e):
    """(value, ok) of the ASCII integer buf[s:e] (an optional minus, at most 18 digits); _MISSING for an
    empty field."""
    if s == e:
        return _MISSING, True
    i, negative = s, buf[s] == 45
    if negative:
        i += 1
    if i == e or e - i > 18:
        return 0, False
    value = 0
    while i < e:
        d = buf[i]
        if d < 48 or d > 57:
            return 0, False
        value = value * 10 + (d - 48)
        i += 1
    return (-value if negative else value), True


@numba.njit(cache=True)
def _clear(out, float_out, is_float, needed, row):
    """Marks the columns a row needs as empty (_MISSING, NaN) before its fields are read: the caller's
    arrays are not filled, and a row's other columns are never read. Column 0 is always read."""
    for o in range(1, out.shape[0]):
        if needed[o]:
            if is_float[o]:
                float_out[o, row] = np.nan
            else:
                out[o, row] = _MISSING


@numba.njit(cache=True)
def _parse_rows(buf, start, n_fields, columns, first_field, event_field, names, name_ends, needed, last_field,
                is_float, out, float_out, events):
    """Parses the rows of a flat CSV body buf[start:] (every line ends in \\n; \\r\\n too) into out
    (int64, _MISSING where empty) or float_out (where is_float: NaN where empty) (column-major: out[o]
    is column o, one entry per kept line; columns[f] >= 0 the out column of field f; column 0 an
    integer) and events (the code of the
    event field: 1 + the index in names, 0 for another name). A line with fewer fields than the header
    is dropped (as csv.DictReader leaves None in it), a blank line skipped, and only rows whose event
    code is wanted kept (needed[code]: the out columns its rows need, any of them; last_field[code]:
    the last field of those, -1 if the event is not wanted): the rest of a line past it is only
    scanned for its commas (first_field: the field of out column 0, -1 if none, read in every line).
    Returns (rows kept, the largest value of out column 0 over every full line, the 1-based line
    number of a malformed number or 0, its field)."""
    n_names = name_ends.shape[0]
    row, line, pos, n = 0, 1, start, buf.shape[0]
    top = _MISSING
    while pos < n:
        line += 1
        i, f, code, keep, first = pos, 0, 0, True, _MISSING
        known = event_field < 0  # the event of the line
        if known:
            _clear(out, float_out, is_float, needed[0], row)
        while True:  # one field
            s, whole, plain = i, 0, True
            c = buf[i]
            while c != 44 and c != 10:  # find its end, reading it as a plain integer on the way
                d = np.int64(c) - 48
                if 0 <= d <= 9:
                    whole = whole * 10 + d
                else:
                    plain = False
                i += 1
                c = buf[i]
            e = i - 1 if c == 10 and i > s and buf[i - 1] == 13 else i
            if f == event_field:
                begin = 0
                for c in range(n_names):
                    if name_ends[c] - begin == e - s:
                        same = True
                        for j in range(e - s):
                            if names[begin + j] != buf[s + j]:
                                same = False
                                break
                        if same:
                            code = c + 1
                            break
                    begin = name_ends[c]
                keep = last_field[code] >= 0
                known = True
                if keep:
                    _clear(out, float_out, is_float, needed[code], row)
            elif f < n_fields and columns[f] >= 0 and (columns[f] == 0 or (keep and needed[code, columns[f]])):
                o = columns[f]
                if is_float[o]:
                    value, ok = _parse_number(buf, s, e)
                    float_out[o, row] = value
                else:
                    if plain and s < e <= s + 18:
                        ok = True
                    else:
                        whole, ok = _parse_int(buf, s, e)
                    out[o, row] = whole
                    if o == 0:
                        first = whole
                if not ok:
                    return row, top, line, f
            f += 1
            if buf[i] == 10:
                break
            i += 1
            if known and f > last_field[code] and first_field < f:
                while buf[i] != 10:  # nothing more wanted: count the remaining fields only
                    if buf[i] == 44:
                        f += 1
                    i += 1
                f += 1
                break
        blank = i == pos or (i == pos + 1 and buf[pos] == 13)
        if not blank and f >= n_fields:
            if first > top:
                top = first
            if keep:
                events[row] = code
                row += 1
        pos = i + 1
    return row, top, 0, 0


_NAME_BYTES = np.frombuffer("".join(EVENTS).encode(), np.uint8)
_NAME_ENDS = np.cumsum([len(e) for e in EVENTS]).astype(np.int64)


@numba.njit(cache=True)
def _newlines(buf):
    """(number of \\n in buf, index of the first, index of the last; -1 without)."""
    count = 0
    for i in range(buf.shape[0]):  # a plain sum: LLVM vectorises it
        count += buf[i] == 10
    first, last = 0, buf.shape[0] - 1
    while first < buf.shape[0] and buf[first] != 10:
        first += 1
    while last >= 0 and buf[last] != 10:
        last -= 1
    return count, (first if count else -1), last


@dataclass
class _Table:
    """Columns of a parsed log (int64 with _MISSING where a field was empty, or float64 with NaN), the
    event code per row, and the largest first column over every full row, kept or not (None without).
    The columns are views of _scratch arrays: valid until the next _read_table, copy what you keep; a
    row holds only the columns its event needs (`needs`), the others are undefined."""

    columns: dict
    events: np.ndarray
    top: int | None

    def __getitem__(self, name: str) -> np.ndarray:
        return self.columns[name]


def _read_table(path: Path, names: tuple[str, ...], keep_events=None, optional=(), needs=None, floats=()) -> _Table:
    """The columns `names` of a CSV log (integers, but those in `floats`), only rows whose event is in
    keep_events (codes; None: every row); names[0] is read in every row and its maximum over all rows
    returned. needs ({code: names}) limits what a kept event's rows read (the rest is empty). A missing
    column of `optional` reads as empty; any other missing column, or a field that is not a number, is
    an error naming the file, line and column. A last line cut off mid-write (a killed process) is dropped."""
    buf = np.fromfile(path, np.uint8)  # writable: numba reads a read-only buffer at half the speed
    count, header_end, last = _newlines(buf)
    buf = buf[:last + 1]
    header = bytes(buf[:header_end]).decode("utf-8", "replace").rstrip("\r").split(",") if header_end >= 0 else []
    columns = np.full(len(header), -1, np.int64)
    for o, name in enumerate(names):
        if name in header:
            columns[header.index(name)] = o
        elif name not in optional and header:
            raise ValueError(f"{path}: no column {name!r} in its header {header}")
    codes = list(range(len(EVENTS) + 1) if keep_events is None else keep_events)
    needed = np.zeros((len(EVENTS) + 1, len(names)), np.bool_)
    for code in codes:
        needed[code, [names.index(n) for n in (needs or {}).get(code, names)]] = True
    last_field = np.array([max((f for f in range(len(header)) if columns[f] >= 0 and row[columns[f]]), default=-1)
                           if row.any() else -1 for row in needed], np.int64)
    event_field = header.index("event") if "event" in header else -1
    if event_field >= 0:
        last_field[codes] = np.maximum(last_field[codes], event_field)
    is_float = np.array([name in floats for name in names], np.bool_)
    out = _scratch("int", (len(names), count), np.int64)  # _parse_rows marks each row's empty fields
    float_out = _scratch("float", (len(names), count if floats else 0), np.float64)
    events = np.zeros(count, np.int8)
    rows, top, bad_line, bad_field = 0, _MISSING, 0, 0
    if count > 1 and header:
        first_field = int(np.flatnonzero(columns == 0)[0]) if (columns == 0).any() else -1
        rows, top, bad_line, bad_field = _parse_rows(buf, header_end + 1, len(header), columns, first_field,
                                                     event_field, _NAME_BYTES, _NAME_ENDS, needed, last_field,
                                                     is_float, out, float_out, events)
    if bad_line:
        text = bytes(buf).split(b"\n")[bad_line - 1].decode("utf-8", "replace").rstrip("\r")
        raise ValueError(f"{path}: line {bad_line}: column {header[bad_field]!r} is not a number: {text!r}")
    return _Table({name: (float_out if is_float[o] else out)[o, :rows] for o, name in enumerate(names)},
                  events[:rows], None if top == _MISSING else int(top))


_SCRATCH: dict = {}


def _scratch(name: str, shape: tuple, dtype) -> np.ndarray:
    """A work array of `shape`, the same memory from one log to the next (fresh pages for every log's
    rows cost as much as parsing them); its content is the caller's to set."""
    size = int(np.prod(shape))
    held = _SCRATCH.get(name)
    if held is None or held.size < size:
        held = _SCRATCH[name] = np.empty(max(size, 1 << 16), dtype)
    return held[:size].reshape(shape)


def _ints(values: np.ndarray, what: str, path: Path, default=None) -> np.ndarray:
    """A parsed integer column with its empty fields `default`, or an error naming what was empty."""
    empty = values == _MISSING
    if not empty.any():
        return values
    if default is None:
        raise ValueError(f"{path}: {what} with an empty field ({int(empty.sum())} rows)")
    return np.where(empty, default, values)


def json_safe(value):
    """`value` with every NaN or infinite float replaced by None, so json.dumps(allow_nan=False) writes
    standard JSON (null) rather than the bare NaN a JSON parser refuses."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    if isinstance(value, np.generic):
        return json_safe(value.item())
    return value


# ---- where the vehicles were ------------------------------------------------------------------------

_K_SPAN = 1 << 40  # trajectory look-up key: vehicle index * _K_SPAN + subframe
_NEVER = 1 << 62  # a subframe no run reaches


class _Positions:
    """Vehicle positions (m) at subframes: from the bridge's trajectory.csv when a world moved the
    vehicles (the latest row at or before k, the first one before it), else the scenario's constant
    velocity (HighwayConfig vehicles included: not folded, distances go round a wrapping road)."""

    def __init__(self, scenario, run_dir: Path):
        vehicles = scenario.vehicles
        self.start = np.array([v.position_m for v in vehicles], float).reshape(-1, 3)
        self.velocity = np.array([v.velocity_mps for v in vehicles], float).reshape(-1, 3)
        self.wrap_x_m = float(getattr(scenario, "wrap_x_m", 0.0) or 0.0)
        self.has_table = np.zeros(len(vehicles), bool)
        self.first_row = np.zeros(len(vehicles), np.int64)
        self.keys = np.zeros(0, np.int64)
        path = run_dir / "trajectory.csv"
        if scenario.world.kind == "none" or not path.exists():
            return
        t = _read_table(path, ("k", "vehicle", "x_m", "y_m", "z_m"), floats=("x_m", "y_m", "z_m"))
        index_of = {v.id: i for i, v in enumerate(vehicles)}
        vehicle = np.array([index_of.get(v, -1) for v in _ints(t["vehicle"], "trajectory vehicle", path).tolist()],
                           np.int64)
        k = _ints(t["k"], "trajectory k", path)
        mine = vehicle >= 0
        order = np.lexsort((k[mine], vehicle[mine]))  # stable: equal (vehicle, k) rows keep the file's order
        self.keys = (vehicle[mine] * _K_SPAN + k[mine])[order]
        self.xyz = np.column_stack([t["x_m"], t["y_m"], t["z_m"]])[mine][order]
        present, first = np.unique(vehicle[mine][order], return_index=True)
        self.has_table[present] = True
        self.first_row[present] = first

    def at(self, index, k) -> np.ndarray:
        """(n, 3) positions of vehicles `index` (scenario order: one, or (n,)) at subframes k ((n,))."""
        k = np.asarray(k, np.int64)
        if np.ndim(index) == 0 and not self.has_table[index]:
            return self.start[index] + self.velocity[index] * (k * 1e-3)[:, None]
        index = np.broadcast_to(np.asarray(index, np.int64), k.shape)
        out = self.start[index] + self.velocity[index] * (k * 1e-3)[:, None]
        tabled = self.has_table[index]
        if tabled.any():
            v = index[tabled]
            row = np.searchsorted(self.keys, v * _K_SPAN + k[tabled], side="right") - 1
            out[tabled] = self.xyz[np.maximum(row, self.first_row[v])]
        return out

    def table_at(self, index, k) -> np.ndarray:
        """at(index, k), or an empty (0, 3) array when no vehicle has a trajectory (the kernels then
        compute the constant-velocity positions themselves)."""
        return self.at(index, k) if self.keys.size else np.zeros((0, 3))

    def farthest(self, done: int) -> float:
        """A bound (m) on the distance between any two vehicles in subframes 0..done."""
        points = [self.start, self.start + self.velocity * (done * 1e-3)]
        if self.keys.size:
            points.append(self.xyz)
        points = np.concatenate(points)
        if not points.size:
            return 0.0
        extent = points.max(axis=0) - points.min(axis=0)
        if self.wrap_x_m:
            extent[0] = min(extent[0], self.wrap_x_m / 2)
        return float(np.sqrt((extent * extent).sum())) * (1 + 1e-9) + 1e-6


# ---- the logs of one vehicle ------------------------------------------------------------------------

_NO_CREATED = -(1 << 31)  # an rx row's empty created_subframe, as kept
_LOG_COLUMNS = ("subframe", "peer", "seq", "subchannel", "created_subframe", "n_subchannels", "cbr")
_RX_COLUMNS = ("subframe", "peer", "seq", "created_subframe")
_NEEDS = {TX: ("subframe", "seq", "subchannel", "n_subchannels"), RX: _RX_COLUMNS, CRC_FAIL: ("subframe", "subchannel"),
          CBR: ("subframe", "cbr"), END: ("subframe",), ENTER: ("subframe",), LEAVE: ("subframe",)}
RX_CACHE_BYTES = 1 << 30  # receptions kept from the first pass to the second, beyond it read again
_RX_ROW_BYTES = 20


@dataclass
class _VehicleLog:
    """What the first pass keeps of a vehicle-<id>.csv: its transmissions, CRC failures, CBR rows, `end`
    rows, the last subframe it logged, its stay on the road and, if asked, its receptions (else
    `receptions` reads them again)."""

    path: Path
    tx: dict
    crc: tuple  # (subframe, subchannel)
    cbr: tuple  # (subframe, cbr)
    ends: np.ndarray
    last: int
    rx: tuple | None  # (peer id int32 (-1: not an id), seq int64, subframe int32, created int32 or _NO_CREATED)
    on_road: tuple = (0, _NEVER)  # [from, until) subframes on the road (its enter/leave rows)

    @classmethod
    def read(cls, path: Path, keep_rx: bool) -> "_VehicleLog":
        t = cls._table(path, keep_rx)
        ev, k = t.events, _ints(t["subframe"], "subframe", path)
        tx = ev == TX
        tx = {"k": k[tx], "seq": _ints(t["seq"][tx], "a tx row's seq", path),
              "sub": _ints(t["subchannel"][tx], "a tx row's subchannel", path),
              "n": _ints(t["n_subchannels"][tx], "a tx row's n_subchannels", path, default=1)}  # older logs: one
        crc = ev == CRC_FAIL
        crc = (k[crc], _ints(t["subchannel"][crc], "a pssch_crc_fail row's subchannel", path))
        cbr = ev == CBR
        last = 0 if t.top is None else t.top
        rx = None
        if keep_rx:
            mine = ev == RX
            rx = cls._receptions(path, k[mine], t["peer"][mine], t["seq"][mine], t["created_subframe"][mine])
        return cls(path, tx, crc, (k[cbr], t["cbr"][cbr]), k[ev == END], last, rx,
                   _stay(path, k[(ev == ENTER) | (ev == LEAVE)], ev[(ev == ENTER) | (ev == LEAVE)] == ENTER))

    @staticmethod
    def _table(path: Path, keep_rx: bool) -> _Table:
        return _read_table(path, _LOG_COLUMNS, (TX, CRC_FAIL, CBR, END, ENTER, LEAVE) + ((RX,) if keep_rx else ()),
                           optional=("created_subframe", "n_subchannels", "cbr"), needs=_NEEDS, floats=("cbr",))

    @staticmethod
    def _receptions(path, k, peer, seq, created):
        created = _ints(created, "an rx row's created_subframe", path, default=_MISSING)
        if created.size and (created.max() >= 1 << 31 or k.max() >= 1 << 31):
            raise ValueError(f"{path}: an rx row's subframe beyond 2^31")
        peer = _ints(peer, "an rx row's peer", path)
        peer = np.where((peer >= 0) & (peer < 1 << 31), peer, -1).astype(np.int32)
        created = np.where(created == _MISSING, _NO_CREATED, created).astype(np.int32)
        return peer, _ints(seq, "an rx row's seq", path).copy(), k.astype(np.int32), created

    def receptions(self, index_of: np.ndarray):
        """(peer index, seq, subframe, created_subframe) of the `rx` rows (int64; peer index -1: not a
        scenario vehicle; created _NO_CREATED where empty)."""
        rx = self.rx
        if rx is None:
            t = _read_table(self.path, _RX_COLUMNS, (RX,), optional=("created_subframe",))
            rx = self._receptions(self.path, _ints(t["subframe"], "subframe", self.path), t["peer"], t["seq"],
                                  t["created_subframe"])
        peer, seq, k, created = rx
        known = (peer >= 0) & (peer < index_of.size)
        peer = np.where(known, index_of[np.where(known, peer, 0)], -1)
        return peer, seq, k.astype(np.int64), created.astype(np.int64)


def _stay(path: Path, k: np.ndarray, entering: np.ndarray) -> tuple[int, int]:
    """[from, until) of a vehicle's stay on the road from its `enter`/`leave` rows (in log order): on it
    from subframe 0 unless a `leave` at 0 says otherwise; a vehicle enters and leaves once
    (node.stack.VehicleStack.set_present)."""
    since, until = 0, _NEVER
    for subframe, enter in zip(k.tolist(), entering.tolist()):
        on = since <= subframe < until
        if enter == on or (enter and until != _NEVER):
            raise ValueError(f"{path}: an '{'enter' if enter else 'leave'}' row at subframe {subframe} while "
                             f"{'on' if on else 'off'} the road (one stay per run)")
        if enter:
            since = subframe
        elif subframe == 0:
            since = _NEVER
        else:
            until = subframe
    return since, until


def _heard_until(logs: dict, done: int) -> dict:
    """{vehicle: first subframe its log cannot vouch for} for the vehicles that died without their
    `end` row (SIGKILL): a log is flushed in batches, and a vehicle writes its TX_{k+1} row before its
    RX_k rows, so of a log whose last row is subframe m only the receptions of subframes before m - 1
    are surely all there. Judging the dead vehicle up to the emulator's count instead invented losses
    (issue 10: two "channel" losses, PRR 0.998 for a perfect link)."""
    return {node: min(done, max(0, log.last - 1)) for node, log in logs.items() if not log.ends.size}


def _collided(k: np.ndarray, sender: np.ndarray, sub: np.ndarray, n: np.ndarray) -> np.ndarray:
    """Per transmission (sorted by subframe k): another vehicle sent on an overlapping subchannel in k."""
    out = np.zeros(k.size, bool)
    if not k.size:
        return out
    longest = int(np.max(np.unique(k, return_counts=True)[1]))
    for d in range(1, longest):  # pairs d apart in the sorted list: every pair within a subframe once
        a, b = np.arange(k.size - d), np.arange(d, k.size)
        hit = (k[a] == k[b]) & (sender[a] != sender[b]) & (sub[a] < sub[b] + n[b]) & (sub[b] < sub[a] + n[a])
        out[a[hit]] = True
        out[b[hit]] = True
    return out


def histogram_stats(counts: np.ndarray) -> dict:
    """mean, p50, p95, p99 (nearest rank) and count of the integer values counted in `counts`."""
    total = int(counts.sum())
    if not total:
        return {"mean": math.nan, "p50": math.nan, "p95": math.nan, "p99": math.nan, "count": 0}
    cdf = np.cumsum(counts)
    rank = lambda q: int(np.searchsorted(cdf, max(1, math.ceil(q * total - 1e-9))))  # noqa: E731 - CDF >= q first
    return {"mean": float(np.dot(np.arange(counts.size), counts) / total), "p50": rank(0.5), "p95": rank(0.95),
            "p99": rank(0.99), "count": total}


def sample_stats(values: np.ndarray) -> dict:
    """mean, p50, p95, p99 (nearest rank) and count of samples."""
    if not values.size:
        return {"mean": math.nan, "p50": math.nan, "p95": math.nan, "p99": math.nan, "count": 0}
    p = np.percentile(values, [50, 95, 99], method="inverted_cdf")
    return {"mean": float(values.mean()), "p50": float(p[0]), "p95": float(p[1]), "p99": float(p[2]),
            "count": int(values.size)}


class _TxIndex:
    """Which transmissions (by index) a receiver's `rx` rows name: (sender index, seq) -> every
    transmission with that key. A dense table per sender when the keys are unique and their seqs
    compact (the usual counter), else a sorted search."""

    def __init__(self, sender: np.ndarray, seq: np.ndarray, n_vehicles: int):
        self.size = sender.size
        key = sender * (1 << 32) + seq
        self.order = np.argsort(key, kind="stable")
        self.sorted = key[self.order]
        self.table = None
        if not sender.size or np.any(np.diff(self.sorted) == 0) or seq.min() < 0:
            return
        base = np.full(n_vehicles, np.iinfo(np.int64).max)
        top = np.full(n_vehicles, -1)
        np.minimum.at(base, sender, seq)
        np.maximum.at(top, sender, seq)
        span = np.where(top >= 0, top - base + 1, 0)
        if span.sum() > 4 * sender.size + n_vehicles:
            return
        self.base, self.span = np.where(top >= 0, base, 0), span
        self.offset = np.concatenate(([0], np.cumsum(span)[:-1]))
        self.table = np.full(int(span.sum()), -1, np.int64)
        self.table[self.offset[sender] + seq - self.base[sender]] = np.arange(sender.size)

    def find(self, peer: np.ndarray, seq: np.ndarray) -> np.ndarray:
        """Indices of the transmissions that (peer, seq) pairs name (peer -1: none)."""
        if not self.size:
            return np.zeros(0, np.int64)
        ok = peer >= 0
        peer, seq = peer[ok], seq[ok]
        if self.table is not None:
            ok = (seq >= self.base[peer]) & (seq - self.base[peer] < self.span[peer])
            found = self.table[self.offset[peer[ok]] + seq[ok] - self.base[peer[ok]]]
            return found[found >= 0]
        key = peer * (1 << 32) + seq
        lo = np.searchsorted(self.sorted, key, "left")
        count = np.searchsorted(self.sorted, key, "right") - lo
        within = np.arange(count.sum()) - np.repeat(np.cumsum(count) - count, count)
        return self.order[np.repeat(lo, count) + within]


@numba.njit(cache=True)
def _position(table, row, start, velocity, vehicle, k):
    """A vehicle's position at subframe k: table[row] when the caller looked it up (table not empty),
    else at constant velocity, start + velocity * (k * 1e-3) as _Positions.at computes it."""
    if table.shape[0]:
        return table[row, 0], table[row, 1], table[row, 2]
    t_s = k * 1e-3
    return (start[vehicle, 0] + velocity[vehicle, 0] * t_s, start[vehicle, 1] + velocity[vehicle, 1] * t_s,
            start[vehicle, 2] + velocity[vehicle, 2] * t_s)


@numba.njit(cache=True)
def _judge(r, since, until, a, b, sender, k, sub, collided, sender_at, receiver_at, start, velocity, wrap_x_m,
           received, crc_k, crc_sub, crc_count, widths, bins, tally):
    """Judges transmissions a..b-1 (whole subframes, sorted by subframe k) at receiver r, those of
    subframes in [since, until) (r on the road, its log complete) it did not send: received, half duplex (r on air in k), collision or
    propagation, SCI lost or data lost after it (module docstring); receiver_at: r's position at each
    (b - a rows; empty: at constant velocity from start, velocity). The CRC failures (crc_k, crc_sub:
    distinct, sorted; crc_count rows each) go to the nearest candidates. Adds the outcome counts to
    tally and to bins[w, distance // widths[w]]; returns the CRC rows attributed, or -1 if a distance
    falls beyond the bins."""
    m = b - a
    code = np.full(m, -1, np.int8)
    distance = np.zeros(m)
    t = a
    while t < b:
        end = t
        on_air = False
        while end < b and k[end] == k[t]:
            on_air |= sender[end] == r
            end += 1
        for u in range(t, end):
            if sender[u] == r or k[u] >= until or k[u] < since:
                continue
            x, y, z = _position(receiver_at, u - a, start, velocity, r, k[u])
            distance[u - a] = link_distance(sender_at[u, 0], sender_at[u, 1], sender_at[u, 2], x, y, z, wrap_x_m)
            if received[u]:
                code[u - a] = 0
            elif on_air:
                code[u - a] = 1
            else:
                code[u - a] = 2 if collided[u] else 4
        t = end
    attributed = 0
    first = a
    for c in range(np.searchsorted(crc_k, k[a]), np.searchsorted(crc_k, k[b - 1], side="right")):
        while k[first] < crc_k[c]:  # both sorted by subframe: walk the transmissions along
            first += 1
        last = first
        while last < b and k[last] == crc_k[c]:
            last += 1
        for _ in range(crc_count[c]):  # nearest first: the strongest SCI is the likeliest decoded
            best = -1
            for u in range(first, last):
                if sub[u] == crc_sub[c] and (code[u - a] == 2 or code[u - a] == 4):
                    if best < 0 or distance[u - a] < distance[best - a]:
                        best = u
            if best < 0:
                break
            code[best - a] += 1
            attributed += 1
    for u in range(m):
        c = code[u]
        if c < 0:
            continue
        tally[c] += 1
        for w in range(widths.size):
            j = int(distance[u] / widths[w])  # floor (distance >= 0), corrected to the exact floor
            if j * widths[w] > distance[u]:  # of distance // width (j * width is exact for whole widths)
                j -= 1
            elif (j + 1) * widths[w] <= distance[u]:
                j += 1
            if j >= bins.shape[1]:
                return -1
            bins[w, j, c] += 1
    return attributed


@numba.njit(cache=True)
def _timeliness(r, peer, seq, k, created, peer_at, receiver_at, start, velocity, wrap_x_m, link_range_m,
                samples_t, at_samples, on_from, on_until, delay, update, age):
    """Receiver r's packet delay, update delay and data age (module docstring) from its `rx` rows in
    subframe order (peer index >= 0, 0 <= created <= k), added to the histograms delay, update, age
    (counts per ms); peer_at, receiver_at: the two ends' positions at each row (empty: at constant
    velocity from start, velocity); at_samples: every
    vehicle's position at each sample instant samples_t; on_from, on_until: every vehicle's stay on
    the road, [from, until) (a link is sampled while both its ends are on it). A row repeating the peer's previous seq is
    not a new packet (our logs have none; a HARQ repeat would be one)."""
    n_vehicles = at_samples.shape[1]
    last_k = np.full(n_vehicles, -1, np.int64)
    last_seq = np.full(n_vehicles, -1, np.int64)
    newest = np.full(n_vehicles, -1, np.int64)
    j = 0
    for i in range(k.size + 1):
        now = k[i] if i < k.size else samples_t[-1] + 1 if samples_t.size else 0
        while j < samples_t.size and samples_t[j] <= now:  # every sample instant up to this reception
            t = samples_t[j]
            for p in range(n_vehicles):
                if p != r and newest[p] >= 0 and on_from[p] <= t < on_until[p] and on_from[r] <= t < on_until[r] \
                        and link_distance(
                        at_samples[j, r, 0], at_samples[j, r, 1], at_samples[j, r, 2],
                        at_samples[j, p, 0], at_samples[j, p, 1], at_samples[j, p, 2], wrap_x_m) <= link_range_m:
                    age[samples_t[j] - newest[p]] += 1
            j += 1
        if i == k.size:
            break
        p = peer[i]
        if last_k[p] >= 0 and seq[i] == last_seq[p]:
            continue
        delay[k[i] + 1 - created[i]] += 1
        if last_k[p] >= 0:
            ax, ay, az = _position(peer_at, i, start, velocity, p, k[i])
            bx, by, bz = _position(receiver_at, i, start, velocity, r, k[i])
            if link_distance(ax, ay, az, bx, by, bz, wrap_x_m) <= link_range_m:
                update[k[i] - last_k[p]] += 1
        last_k[p], last_seq[p] = k[i], seq[i]
        newest[p] = max(newest[p], created[i])


CHUNK_TRANSMISSIONS = 1 << 18  # judgements are made this many transmissions at a time per receiver


@dataclass
class RunAnalysis:
    """compute_metrics' figures (metrics.json) and the tables behind them (write_tables)."""

    metrics: dict
    prr_rows: list = field(default_factory=list)  # prr_by_distance.csv
    histograms: dict = field(default_factory=dict)  # TIMELINESS name -> counts per ms
    cbr: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))  # subframe, vehicle, CBR


def compute_metrics(scenario, run_dir: Path, subframes_done: int | None = None,
                    link_range_m: float = LINK_RANGE_M) -> dict:
    """metrics.json content from `vehicle-<id>.csv` logs in run_dir (missing logs count as empty); see
    analyse_run."""
    return analyse_run(scenario, run_dir, subframes_done, link_range_m).metrics


def analyse_run(scenario, run_dir: Path, subframes_done: int | None = None,
                link_range_m: float = LINK_RANGE_M) -> RunAnalysis:
    """The metrics of a run directory and their tables (module docstring). Only subframes the emulator
    completed are judged: in an interrupted run, a vehicle may have logged a transmission whose
    receivers never got to log theirs; update delay and data age count links within link_range_m."""
    if not link_range_m > 0:
        raise ValueError(f"link_range_m must be a positive distance in m, got {link_range_m!r}")
    run_dir = Path(run_dir)
    done = scenario.run.duration_ms if subframes_done is None else subframes_done
    ids = [v.id for v in scenario.vehicles]
    n_vehicles = len(ids)
    index_of = np.full(max(ids, default=0) + 1, -1, np.int64)
    index_of[ids] = np.arange(n_vehicles)
    positions = _Positions(scenario, run_dir)
    logs, cache_left = {}, RX_CACHE_BYTES
    for i, v in enumerate(ids):
        path = run_dir / f"vehicle-{v}.csv"
        if path.exists():
            logs[i] = _VehicleLog.read(path, keep_rx=cache_left > 0)
            cache_left -= logs[i].rx[0].size * _RX_ROW_BYTES if logs[i].rx is not None else 0
    for log in logs.values():  # a vehicle stopped mid-subframe may not have logged what it received
        if log.ends.size:
            done = min(done, int(log.ends.min()))
    heard_until = _heard_until(logs, done)
    # Each vehicle's stay on the road: off it, it is nobody's receiver (a log-less vehicle: the whole run).
    on_from = np.array([logs[i].on_road[0] if i in logs else 0 for i in range(n_vehicles)], np.int64)
    on_until = np.array([logs[i].on_road[1] if i in logs else _NEVER for i in range(n_vehicles)], np.int64)

    # every transmission of the judged subframes, in subframe order
    cat = lambda name: np.concatenate([log.tx[name] for log in logs.values()] + [np.zeros(0, np.int64)])  # noqa: E731
    sender = np.concatenate([np.full(log.tx["k"].size, i) for i, log in logs.items()] + [np.zeros(0, np.int64)])
    k, seq, sub, n_sub = cat("k"), cat("seq"), cat("sub"), cat("n")
    order = np.flatnonzero(k < done)
    order = order[np.lexsort((sender[order], k[order]))]
    sender, k, seq, sub, n_sub = sender[order], k[order], seq[order], sub[order], n_sub[order]
    collided = _collided(k, sender, sub, n_sub)
    sender_at = positions.at(sender, k)
    tx_index = _TxIndex(sender, seq, n_vehicles)
    cuts = np.unique(np.searchsorted(k, k[CHUNK_TRANSMISSIONS::CHUNK_TRANSMISSIONS]))  # chunks of whole subframes
    bounds = np.concatenate(([0], cuts[cuts > 0], [k.size])).astype(np.int64)

    widths = np.array(DISTANCE_BINS_M)
    bins = np.zeros((widths.size, int(positions.farthest(done) // widths.min()) + 2, len(OUTCOMES)), np.int64)
    tally = np.zeros(len(OUTCOMES), np.int64)
    timeliness = {name: np.zeros(done + 2, np.int64) for name in TIMELINESS}
    samples_t = np.arange(SAMPLE_EVERY_MS, done + 1, SAMPLE_EVERY_MS, dtype=np.int64)
    at_samples = positions.at(np.tile(np.arange(n_vehicles), samples_t.size),
                              np.repeat(samples_t, n_vehicles)).reshape(samples_t.size, n_vehicles, 3)
    cbr_rows, crc_failures, unattributed, untimed = [], 0, 0, 0
    empty = np.zeros(0, np.int64)
    for i in range(n_vehicles):
        until = heard_until.get(i, done)
        log = logs.get(i)
        if log is not None:
            peer, rx_seq, rx_k, created = log.receptions(index_of)
            crc_k, crc_sub = log.crc
            crc_failures += int(np.count_nonzero(crc_k < done))
            mine = crc_k < until
            crc_keys, crc_counts = np.unique(crc_k[mine] * 65536 + crc_sub[mine], return_counts=True)
            cbr_k, cbr = log.cbr
            keep = (cbr_k < until) & ~np.isnan(cbr)
            cbr_rows.append(np.column_stack([cbr_k[keep], np.full(keep.sum(), ids[i]), cbr[keep]]))
        else:
            peer = rx_seq = rx_k = created = crc_keys = crc_counts = empty
        received = np.zeros(k.size, bool)
        received[tx_index.find(np.where(rx_k < done, peer, -1), rx_seq)] = True
        attributed = 0
        crc_at, crc_on = crc_keys // 65536, crc_keys % 65536  # (subframe, subchannel) of each distinct row
        for a, b in zip(bounds[:-1].tolist(), bounds[1:].tolist()):
            if a == b:
                continue
            got = _judge(i, on_from[i], min(until, on_until[i]), a, b, sender, k, sub, collided, sender_at, positions.table_at(i, k[a:b]),
                         positions.start, positions.velocity, positions.wrap_x_m, received, crc_at, crc_on, crc_counts,
                         widths, bins, tally)
            if got < 0:
                raise RuntimeError("a distance beyond the bound of _Positions.farthest: a bug")
            attributed += got
        unattributed += int(crc_counts.sum()) - attributed
        ok = (peer >= 0) & (rx_k < until)
        timed = (created >= 0) & (created <= rx_k)  # an empty or impossible created_subframe times nothing
        untimed += int(np.count_nonzero(ok & ~timed))
        ok &= timed
        if ok.any():
            peer, rx_seq, rx_k, created = peer[ok], rx_seq[ok], rx_k[ok], created[ok]
            if np.any(np.diff(rx_k) < 0):
                o = np.argsort(rx_k, kind="stable")
                peer, rx_seq, rx_k, created = peer[o], rx_seq[o], rx_k[o], created[o]
            n_samples = int(np.searchsorted(samples_t, until, side="right"))
            _timeliness(i, peer, rx_seq, rx_k, created, positions.table_at(peer, rx_k), positions.table_at(i, rx_k),
                        positions.start, positions.velocity, positions.wrap_x_m, link_range_m, samples_t[:n_samples],
                        at_samples[:n_samples], on_from, on_until, *(timeliness[name] for name in TIMELINESS))

    attempts = int(tally.sum())
    counts = dict(zip(OUTCOMES, (int(c) for c in tally)))
    n_sub_pool = scenario.radio.n_subchannels
    prr_rows = [_bin_row(w, b, row) for w, table in zip(DISTANCE_BINS_M, bins)
                for b, row in enumerate(table) if row.sum()]
    cbr = np.concatenate(cbr_rows) if cbr_rows else np.zeros((0, 3))
    cbr = cbr[np.lexsort((cbr[:, 1], cbr[:, 0]))] if cbr.size else cbr
    histograms = {name: np.trim_zeros(h, "b") for name, h in timeliness.items()}
    metrics = {
        "vehicles": n_vehicles,
        "subframes_judged": done,
        "transmissions": int(k.size),
        "attempts": attempts,
        "prr": counts["received"] / attempts if attempts else math.nan,
        "losses": {"half_duplex": counts["half_duplex"],
                   "collision": counts["collision_sci_lost"] + counts["collision_data_lost"],
                   "channel": counts["propagation_sci_lost"] + counts["propagation_data_lost"]},
        "loss_breakdown": {name: counts[name] for name in OUTCOMES[1:]},
        "pssch_crc_failures": crc_failures,
        "pssch_crc_failures_unattributed": unattributed,
        "prr_by_distance": [{key: row[key] for key in ("from_m", "to_m", "attempts", "prr", *OUTCOMES)}
                            for row in prr_rows if row["bin_m"] == DISTANCE_BIN_M],
        "occupancy": {
            "busy_subframe_fraction": int(np.unique(k).size) / done if done else math.nan,
            "mean_transmitters_per_subframe": int(k.size) / done if done else math.nan,
            "subchannel_utilisation": int(n_sub.sum()) / (done * n_sub_pool) if done else math.nan,
        },
        "link_range_m": link_range_m,
        "rx_rows_untimed": untimed,
        **{f"{name}_ms": histogram_stats(histograms[name]) for name in TIMELINESS},
        "cbr": sample_stats(cbr[:, 2]),
    }
    return RunAnalysis(metrics, prr_rows, histograms, cbr)


def _bin_row(width: float, b: int, counts: np.ndarray) -> dict:
    attempts = int(counts.sum())
    return {"bin_m": width, "from_m": b * width, "to_m": (b + 1) * width, "attempts": attempts,
            "prr": int(counts[0]) / attempts, **dict(zip(OUTCOMES, (int(c) for c in counts)))}


def write_tables(analysis: RunAnalysis, run_dir: Path) -> list[Path]:
    """The CSV files of a run's metrics: prr_by_distance.csv (a row per bin_m of DISTANCE_BINS_M and
    distance bin with attempts: the counts of every outcome, PRR), packet_delay.csv, update_delay.csv,
    data_age.csv (<name>_ms, count: the exact histogram, values with a count only) and cbr.csv
    (subframe, vehicle, cbr: every vehicle's CBR every 100 ms)."""
    run_dir = Path(run_dir)
    written = []
    path = run_dir / "prr_by_distance.csv"
    columns = ("bin_m", "from_m", "to_m", "attempts", "prr", *OUTCOMES)
    with path.open("w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=columns, lineterminator="\n")
        writer.writeheader()
        writer.writerows({**row, "prr": f"{row['prr']:.6f}"} for row in analysis.prr_rows)
    written.append(path)
    for name in TIMELINESS:
        counts = analysis.histograms.get(name, np.zeros(0, np.int64))
        values = np.flatnonzero(counts)
        path = run_dir / f"{name}.csv"
        lines = (f"{v},{c}\n" for v, c in zip(values.tolist(), counts[values].tolist()))
        path.write_text(f"{name}_ms,count\n" + "".join(lines))
        written.append(path)
    path = run_dir / "cbr.csv"
    path.write_text("subframe,vehicle,cbr\n" + "".join(
        f"{int(k)},{int(v)},{c:.4f}\n" for k, v, c in analysis.cbr.tolist()))
    written.append(path)
    return written


# ---- the platoon application --------------------------------------------------------------------

_STATUS_COLUMNS = ("k", "vehicle", "d_m", "v_mps", "d_hat_m", "v_hat_mps")


def read_columns(path: Path, names: tuple[str, ...], floats: tuple[str, ...] = ()) -> dict[str, np.ndarray]:
    """Copies of the columns `names` of a CSV log or status log (integers, but those in `floats`: NaN
    where empty), by the compiled reader (_read_table: its errors name the file, line and column)."""
    table = _read_table(path, names, floats=floats)
    return {name: table[name].copy() for name in names}  # the reader's arrays are reused by its next call


def read_status(path: Path) -> dict:
    """A status-<id>.csv's columns (node.stack.status_text): k and vehicle, the statuses (NaN where empty)."""
    return read_columns(path, _STATUS_COLUMNS, floats=_STATUS_COLUMNS[2:])


def recovery(leader_rows: dict, follower_rows: dict, follower: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(which of the follower's rows the leader holds an estimate for, the leader's d_hat and v_hat at
    those ms): the leader's rows of this follower (one per ms, in order) matched by ms to the
    follower's own (read_status columns of both logs)."""
    theirs = (leader_rows["vehicle"] == follower) & ~np.isnan(leader_rows["d_hat_m"])
    their_k = leader_rows["k"][theirs]
    matched = np.isin(follower_rows["k"], their_k)
    at = np.searchsorted(their_k, follower_rows["k"][matched])
    return matched, leader_rows["d_hat_m"][theirs][at], leader_rows["v_hat_mps"][theirs][at]


def sent_lines(path: Path):
    """(row number from 0, ms, kind) of every message kind a status log's last column, `sent`, names (the
    kinds, ';'-separated, empty in most rows), in order. A cut-off last line is dropped."""
    text = path.read_text()
    if text and not text.endswith("\n"):  # a last line cut off mid-write (a killed process)
        text = text[:text.rfind("\n") + 1]
    for row, line in enumerate(text.splitlines()[1:]):
        if not line.endswith(","):
            for kind in line.rpartition(",")[2].split(";"):
                yield row, int(line.partition(",")[0]), kind


def sent_kinds(path: Path) -> dict[str, np.ndarray]:
    """kind -> the ms a follower's status log says its source produced a message of that kind."""
    found = defaultdict(list)
    for _, k, kind in sent_lines(path):
        found[kind].append(k)
    return {kind: np.array(ks, np.int64) for kind, ks in found.items()}


def compute_status_metrics(scenario, run_dir: Path) -> dict | None:
    """The platoon application's figures (paper §3-4), per follower: OTA status packets per second,
    channel use (`all_packets_per_s`: its MAC transmissions per second, the `tx` rows of its
    vehicle log; `messages_per_s`: the application messages they carried, of every kind), the
    leader's status recovery error |d_hat - d| + |v_hat - v| (mean, 95th percentile, max; the l1
    norm of the threshold test), the share of ms at which leader and follower hold the same estimate,
    and the largest shortfall from the desired gap (the minimum safe distance of §4) over the 1 ms
    true gaps of its status log, from the first ms it had a command from the leader on
    (`gap_shortfall_from_ms`; before it, SUMO drove the vehicle, not the platoon: the start-up).
    "followers" holds every application platoon's followers; "platoons" each platoon's (by leader:
    its followers, its leader's channel use, its worst shortfall, its pooled error) and "overall" the
    same over all of them. "leader" and "leader_channel" are the first platoon's."""
    if scenario.app.mode == "none":
        return None
    out = {"mode": scenario.app.mode, "leader": None, "followers": {}, "platoons": {}}
    pooled = []
    for platoon in scenario.app_platoons():
        followers, errors, leader_channel = _platoon_status(scenario, run_dir, platoon)
        if followers is None:
            continue
        out["followers"].update(followers)
        if out["leader"] is None:
            out["leader"], out["leader_channel"] = platoon[0], leader_channel
        out["platoons"][str(platoon[0])] = {"followers": [int(f) for f in followers], "leader_channel": leader_channel,
                                            **_pooled(followers.values(), errors)}
        pooled.append((list(followers.values()), errors))
    if out["leader"] is None:
        return None
    out["overall"] = _pooled([f for fs, _ in pooled for f in fs], np.concatenate([e for _, e in pooled]))
    return out


def _pooled(followers, errors: np.ndarray) -> dict:
    """A group of followers' figures together: the worst gap shortfall (the minimum safe distance),
    the recovery error over all their ms, their mean status packets per second."""
    followers = list(followers)
    shortfalls = [f["max_gap_shortfall_m"] for f in followers if math.isfinite(f["max_gap_shortfall_m"])]
    rates = [f["status_packets_per_s"] for f in followers if math.isfinite(f["status_packets_per_s"])]
    return {"max_gap_shortfall_m": max(shortfalls) if shortfalls else math.nan,
            "error_mean": float(errors.mean()) if errors.size else math.nan,
            "error_p95": float(np.percentile(errors, 95)) if errors.size else math.nan,
            "status_packets_per_s": float(np.mean(rates)) if rates else math.nan}


def _platoon_status(scenario, run_dir: Path, platoon) -> tuple[dict | None, np.ndarray, dict]:
    """One application platoon's followers' figures (compute_status_metrics), their pooled recovery
    errors and its leader's channel use; (None, ...) without the leader's status log."""
    import json

    leader = platoon[0]
    leader_path = run_dir / f"status-{leader}.csv"
    if not leader_path.exists():
        return None, np.zeros(0), {}
    seen_all = read_status(leader_path)
    seconds = int(np.sum(seen_all["vehicle"] == platoon[1])) / 1000 if len(platoon) > 1 else 0
    leader_channel = _channel_use(run_dir, leader, seconds)
    followers, errors = {}, []
    for follower in platoon[1:]:
        path = run_dir / f"status-{follower}.csv"
        if not path.exists():
            continue
        mine = read_status(path)
        matched, d_hat, v_hat = recovery(seen_all, mine, follower)
        d, v = mine["d_m"][matched], mine["v_mps"][matched]
        error = np.abs(d_hat - d) + np.abs(v_hat - v)
        errors.append(error)
        aligned = np.sum((mine["d_hat_m"][matched] == d_hat) & (mine["v_hat_mps"][matched] == v_hat))
        n_rows = int(matched.sum())
        app_path = run_dir / f"app-{follower}.json"
        app = json.loads(app_path.read_text()) if app_path.exists() else {}
        sent = app.get("sent", {})
        seconds = mine["k"].size / 1000
        from_ms = app.get("first_command_ms")
        from_ms = 0 if from_ms is None else from_ms
        gaps = mine["d_m"][mine["k"] >= from_ms]
        shortfall = scenario.control.desired_gap_m - float(gaps.min()) if gaps.size else math.nan
        use = _channel_use(run_dir, follower, seconds)
        followers[str(follower)] = {
            "status_packets_per_s": sent.get("status", 0) / seconds if seconds else math.nan,
            "all_packets_per_s": use["transmissions_per_s"],
            "messages_per_s": use["messages_per_s"],
            "sent": sent,
            "error_mean": float(error.mean()) if error.size else math.nan,
            "error_p95": float(np.percentile(error, 95)) if error.size else math.nan,
            "error_max": float(error.max()) if error.size else math.nan,
            "aligned_fraction": float(aligned / n_rows) if n_rows else math.nan,
            "max_gap_shortfall_m": float(shortfall),
            "gap_shortfall_from_ms": from_ms,
        }
    return followers, np.concatenate(errors) if errors else np.zeros(0), leader_channel


def _channel_use(run_dir: Path, vehicle: int, seconds: float) -> dict:
    """A vehicle's MAC transmissions (its log's `tx` rows) and application messages (app-<id>.json)
    per second over the `seconds` its status log covers."""
    import json

    log = run_dir / f"vehicle-{vehicle}.csv"
    app = run_dir / f"app-{vehicle}.json"
    tx = int(np.sum(_read_table(log, ("subframe",), (TX,))["subframe"] < seconds * 1000)) if log.exists() else 0
    messages = sum(json.loads(app.read_text())["sent"].values()) if app.exists() else 0
    return {"transmissions_per_s": tx / seconds if seconds else math.nan,
            "messages_per_s": messages / seconds if seconds else math.nan}
