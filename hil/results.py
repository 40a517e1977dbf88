"""Run metrics from the vehicles' event logs: packet reception ratio by distance with the losses by
cause, packet delay, update delay, data age, channel busy ratio, channel occupancy.

Every transmission (sender, subframe, subchannels, seq) is judged at every other vehicle: received;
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
- data age (age of information): every 100 ms (t = 100, 200, ...), on each link within
  `link_range_m` at t that has received at least once before t: t - the newest created_subframe
  received in a subframe before t (so it equals the packet delay just after a reception).
- CBR: the `cbr` rows (36.214 §5.1.30, node.mac.SpsMac.channel_busy_ratio), one per vehicle every
  100 ms, NaN rows (nothing sensed) left out.
Percentiles are the nearest rank (numpy's "inverted_cdf": the smallest value whose CDF reaches q).

The logs are read by a numba CSV parser of our own flat format (no quoting). Two passes keep memory
bounded by one log's receptions plus the transmissions: the first reads every log's transmissions,
CRC failures, CBR and `end` rows; the second, one receiver at a time, its receptions, judged against
the transmissions CHUNK_TRANSMISSIONS at a time.
"""
from __future__ import annotations

import csv
import math
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import numba
import numpy as np

DISTANCE_BIN_M = 50.0  # metrics.json's prr_by_distance
DISTANCE_BINS_M = (20.0, 50.0)  # prr_by_distance.csv
LINK_RANGE_M = 300.0  # update delay and data age: links within this distance (a parameter of compute_metrics)
SAMPLE_EVERY_MS = 100  # data age sampling, as the CBR rows
OUTCOMES = ("received", "half_duplex", "collision_sci_lost", "collision_data_lost",
            "propagation_sci_lost", "propagation_data_lost")
EVENTS = ("tx", "rx", "pssch_crc_fail", "cbr", "end")  # codes 1..5 in parsed logs; 0: any other event
TX, RX, CRC_FAIL, CBR, END = range(1, 6)
TIMELINESS = ("packet_delay", "update_delay", "data_age")  # <name>.csv: <name>_ms, count


# ---- reading the logs -------------------------------------------------------------------------------

def _read_log(path: Path) -> list[dict]:
    """The rows of a CSV log; a last line cut off mid-write (a process killed with SIGKILL) is dropped."""
    text = path.read_text()
    if text and not text.endswith("\n"):
        text = text[:text.rfind("\n") + 1]
    return [row for row in csv.DictReader(text.splitlines()) if None not in row.values()]


@numba.njit(cache=True)
def _parse_number(buf, s, e):
    """(value, ok) of the ASCII number buf[s:e]: NaN for an empty field; decimal with an optional
    exponent, or nan / inf. Up to 17 significant digits are kept (a float64 holds no more)."""
    if s == e:
        return np.nan, True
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
def _parse_rows(buf, start, n_fields, columns, event_field, names, name_ends, wanted, out, events):
    """Parses the rows of a flat CSV body buf[start:] (every line ends in \\n; \\r\\n too) into out
    (one row per kept line, columns[f] >= 0 the out column of field f) and events (the code of the
    event field: 1 + the index in names, 0 for another name). A line with fewer fields than the header
    is dropped (as csv.DictReader leaves None in it), a blank line skipped, and only rows whose event
    code is wanted kept. Returns (rows kept, the largest value of out column 0 over every parsed line,
    the 1-based line number of a malformed number or 0, its field)."""
    starts = np.empty(n_fields, np.int64)
    ends = np.empty(n_fields, np.int64)
    n_out, n_names = out.shape[1], name_ends.shape[0]
    row, line, pos, n = 0, 1, start, buf.shape[0]
    top = -np.inf
    while pos < n:
        line += 1
        eol = pos
        while buf[eol] != 10:
            eol += 1
        stop = eol - 1 if eol > pos and buf[eol - 1] == 13 else eol
        f, s = 0, pos
        if stop > pos:
            for i in range(pos, stop + 1):
                if i == stop or buf[i] == 44:
                    if f < n_fields:
                        starts[f] = s
                        ends[f] = i
                    f += 1
                    s = i + 1
        next_pos = eol + 1
        if f < n_fields:  # blank or short
            pos = next_pos
            continue
        code = 0
        if event_field >= 0:
            s, e = starts[event_field], ends[event_field]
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
        keep = wanted[code]
        for f in range(n_fields):
            o = columns[f]
            if o < 0 or (o > 0 and not keep):
                continue
            value, ok = _parse_number(buf, starts[f], ends[f])
            if not ok:
                return row, top, line, f
            if o == 0 and value > top:
                top = value
            if keep:
                out[row, o] = value
        if keep:
            events[row] = code
            row += 1
        pos = next_pos
    return row, top, 0, 0


_NAME_BYTES = np.frombuffer("".join(EVENTS).encode(), np.uint8)
_NAME_ENDS = np.cumsum([len(e) for e in EVENTS]).astype(np.int64)


@dataclass
class _Table:
    """Columns of a parsed log (float64; NaN where a field was empty), the event code per row, and the
    largest first column over every row, kept or not (nan without rows)."""

    columns: dict
    events: np.ndarray
    top: float

    def __getitem__(self, name: str) -> np.ndarray:
        return self.columns[name]


def _read_table(path: Path, names: tuple[str, ...], keep_events=None, optional=()) -> _Table:
    """The columns `names` of a CSV log as float arrays, only rows whose event is in keep_events (codes;
    None: every row); names[0] is the one whose maximum over all rows is returned. A missing column of
    `optional` reads as empty; any other missing column, or a field that is not a number, is an error
    naming the file, line and column. A last line cut off mid-write is dropped, as in _read_log."""
    data = path.read_bytes()
    data = data[:data.rfind(b"\n") + 1]
    header_end = data.find(b"\n")
    header = data[:header_end].decode("utf-8", "replace").rstrip("\r").split(",") if header_end >= 0 else []
    columns = np.full(len(header), -1, np.int64)
    for o, name in enumerate(names):
        if name in header:
            columns[header.index(name)] = o
        elif name not in optional and header:
            raise ValueError(f"{path}: no column {name!r} in its header {header}")
    wanted = np.zeros(len(EVENTS) + 1, np.bool_)
    if keep_events is None:
        wanted[:] = True
    else:
        wanted[list(keep_events)] = True
    buf = np.frombuffer(data, np.uint8)
    max_rows = int(np.count_nonzero(buf == 10))
    out = np.full((max_rows, len(names)), np.nan)
    events = np.zeros(max_rows, np.int8)
    event_field = header.index("event") if "event" in header else -1
    if max_rows and header:
        rows, top, bad_line, bad_field = _parse_rows(buf, header_end + 1, len(header), columns, event_field,
                                                     _NAME_BYTES, _NAME_ENDS, wanted, out, events)
    else:
        rows, top, bad_line, bad_field = 0, -np.inf, 0, 0
    if bad_line:
        text = data.split(b"\n")[bad_line - 1].decode("utf-8", "replace").rstrip("\r")
        raise ValueError(f"{path}: line {bad_line}: column {header[bad_field]!r} is not a number: {text!r}")
    return _Table({name: out[:rows, o] for o, name in enumerate(names)}, events[:rows],
                  top if top > -np.inf else math.nan)


def _ints(values: np.ndarray, what: str, path: Path, default=None) -> np.ndarray:
    """A parsed column as int64; empty fields become `default`, or are an error naming what was empty."""
    empty = np.isnan(values)
    if empty.any():
        if default is None:
            raise ValueError(f"{path}: {what} with an empty field ({int(empty.sum())} rows)")
        values = np.where(empty, default, values)
    if not np.all(np.isfinite(values)) or np.any(values != np.round(values)):
        raise ValueError(f"{path}: {what} is not an integer")
    return values.astype(np.int64)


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
        t = _read_table(path, ("k", "vehicle", "x_m", "y_m", "z_m"))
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
        index = np.broadcast_to(np.asarray(index, np.int64), k.shape)
        out = self.start[index] + self.velocity[index] * (k * 1e-3)[:, None]
        tabled = self.has_table[index]
        if tabled.any():
            v = index[tabled]
            row = np.searchsorted(self.keys, v * _K_SPAN + k[tabled], side="right") - 1
            out[tabled] = self.xyz[np.maximum(row, self.first_row[v])]
        return out

    def distance(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """|b - a| (m) of positions (..., 3) (broadcast), round the road when it wraps."""
        from radio.channel.scene import separation

        d = separation(a, b, self.wrap_x_m)
        return np.sqrt((d * d).sum(-1))


# ---- the logs of one vehicle ------------------------------------------------------------------------

_MISSING = -(1 << 62)  # an empty integer field where one may be empty
_FIRST_PASS = ("subframe", "seq", "subchannel", "created_subframe", "n_subchannels", "cbr")
_SECOND_PASS = ("subframe", "peer", "seq", "created_subframe")


@dataclass
class _VehicleLog:
    """What the first pass keeps of a vehicle-<id>.csv: its transmissions, CRC failures, CBR rows, `end`
    rows and the last subframe it logged; the receptions come in the second pass (`receptions`)."""

    path: Path
    tx: dict
    crc: tuple  # (subframe, subchannel)
    cbr: tuple  # (subframe, cbr)
    ends: np.ndarray
    last: int

    @classmethod
    def read(cls, path: Path) -> "_VehicleLog":
        t = _read_table(path, _FIRST_PASS, (TX, CRC_FAIL, CBR, END),
                        optional=("created_subframe", "n_subchannels", "cbr"))
        ev, k = t.events, _ints(t["subframe"], "subframe", path)
        tx = ev == TX
        tx = {"k": k[tx], "seq": _ints(t["seq"][tx], "a tx row's seq", path),
              "sub": _ints(t["subchannel"][tx], "a tx row's subchannel", path),
              "n": _ints(t["n_subchannels"][tx], "a tx row's n_subchannels", path, default=1)}  # older logs: one
        crc = ev == CRC_FAIL
        crc = (k[crc], _ints(t["subchannel"][crc], "a pssch_crc_fail row's subchannel", path))
        cbr = ev == CBR
        last = 0 if math.isnan(t.top) else int(t.top)
        return cls(path, tx, crc, (k[cbr], t["cbr"][cbr]), k[ev == END], last)

    def receptions(self, index_of: np.ndarray):
        """(peer index, seq, subframe, created_subframe) of the `rx` rows (peer index -1: not a
        scenario vehicle)."""
        t = _read_table(self.path, _SECOND_PASS, (RX,))
        peer = _ints(t["peer"], "an rx row's peer", self.path)
        known = (peer >= 0) & (peer < index_of.size)
        peer = np.where(known, index_of[np.where(known, peer, 0)], -1)
        return (peer, _ints(t["seq"], "an rx row's seq", self.path), _ints(t["subframe"], "subframe", self.path),
                _ints(t["created_subframe"], "an rx row's created_subframe", self.path, default=_MISSING))


def _heard_until(logs: dict, done: int) -> dict:
    """{vehicle: first subframe its log cannot vouch for} for the vehicles that died without their
    `end` row (SIGKILL): a log is flushed in batches, and a vehicle writes its TX_{k+1} row before its
    RX_k rows, so of a log whose last row is subframe m only the receptions of subframes before m - 1
    are surely all there. Judging the dead vehicle up to the emulator's count instead invented losses
    (issue 10: two "channel" losses, PRR 0.998 for a perfect link)."""
    return {node: min(done, max(0, log.last - 1)) for node, log in logs.items() if not log.ends.size}


def _member(values: np.ndarray, sorted_set: np.ndarray) -> np.ndarray:
    """values[i] in sorted_set, elementwise."""
    if not sorted_set.size:
        return np.zeros(values.shape, bool)
    at = np.minimum(np.searchsorted(sorted_set, values), sorted_set.size - 1)
    return sorted_set[at] == values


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


class _Histogram:
    """Counts per non-negative integer value, growing as values come."""

    def __init__(self):
        self.counts = np.zeros(0, np.int64)

    def add(self, values: np.ndarray, what: str) -> None:
        if not values.size:
            return
        if values.min() < 0:
            raise ValueError(f"negative {what} ({int(values.min())} ms): a log row's subframes are inconsistent")
        c = np.bincount(values)
        if c.size > self.counts.size:
            self.counts = np.pad(self.counts, (0, c.size - self.counts.size))
        self.counts[:c.size] += c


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


def _attribute_crc_failures(lost: np.ndarray, key: np.ndarray, distance: np.ndarray,
                            crc_keys: np.ndarray, crc_counts: np.ndarray) -> np.ndarray:
    """Which of the `lost` transmissions lost their data after the SCI: those starting on the
    (subframe, subchannel) `key` of a pssch_crc_fail row, up to as many as there are rows there, the
    nearest first (the strongest SCI is the likeliest decoded)."""
    out = np.zeros(lost.size, bool)
    candidate = np.flatnonzero(lost)
    if not candidate.size or not crc_keys.size:
        return out
    ck = key[candidate]
    at = np.minimum(np.searchsorted(crc_keys, ck), crc_keys.size - 1)
    hit = crc_keys[at] == ck
    candidate, ck, at = candidate[hit], ck[hit], at[hit]
    order = np.lexsort((distance[candidate], ck))
    candidate, ck, at = candidate[order], ck[order], at[order]
    rank = np.arange(ck.size) - np.searchsorted(ck, ck, "left")
    out[candidate[rank < crc_counts[at]]] = True
    return out


def _add_rows(total: np.ndarray, bins: np.ndarray, codes: np.ndarray) -> np.ndarray:
    """total (bins x OUTCOMES counts) plus these judgements, grown to the largest bin."""
    width = len(OUTCOMES)
    counts = np.bincount(bins * width + codes).astype(np.int64)
    counts = np.pad(counts, (0, -counts.size % width)).reshape(-1, width)
    if counts.shape[0] > total.shape[0]:
        total = np.pad(total, ((0, counts.shape[0] - total.shape[0]), (0, 0)))
    total[:counts.shape[0]] += counts
    return total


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
    logs = {i: _VehicleLog.read(run_dir / f"vehicle-{v}.csv") for i, v in enumerate(ids)
            if (run_dir / f"vehicle-{v}.csv").exists()}
    for log in logs.values():  # a vehicle stopped mid-subframe may not have logged what it received
        if log.ends.size:
            done = min(done, int(log.ends.min()))
    heard_until = _heard_until(logs, done)

    # every transmission of the judged subframes, in subframe order
    cat = lambda name: np.concatenate([log.tx[name] for log in logs.values()] + [np.zeros(0, np.int64)])  # noqa: E731
    sender = np.concatenate([np.full(log.tx["k"].size, i) for i, log in logs.items()] + [np.zeros(0, np.int64)])
    k, seq, sub, n_sub = cat("k"), cat("seq"), cat("sub"), cat("n")
    order = np.flatnonzero(k < done)
    order = order[np.lexsort((sender[order], k[order]))]
    sender, k, seq, sub, n_sub = sender[order], k[order], seq[order], sub[order], n_sub[order]
    collided = _collided(k, sender, sub, n_sub)
    sender_at = positions.at(sender, k)
    start_key = k * 65536 + sub  # a pssch_crc_fail row's (subframe, subchannel) names the transmission starting there
    tx_index = _TxIndex(sender, seq, n_vehicles)
    cuts = np.unique(np.searchsorted(k, k[CHUNK_TRANSMISSIONS::CHUNK_TRANSMISSIONS]))  # chunks of whole subframes
    bounds = np.concatenate(([0], cuts[cuts > 0], [k.size])).astype(np.int64)

    tally = np.zeros(len(OUTCOMES), np.int64)
    by_bin = {w: np.zeros((0, len(OUTCOMES)), np.int64) for w in DISTANCE_BINS_M}
    timeliness = {name: _Histogram() for name in TIMELINESS}
    samples_t = np.arange(SAMPLE_EVERY_MS, done + 1, SAMPLE_EVERY_MS, dtype=np.int64)
    at_samples = positions.at(np.tile(np.arange(n_vehicles), samples_t.size),
                              np.repeat(samples_t, n_vehicles)).reshape(samples_t.size, n_vehicles, 3)
    cbr_rows, crc_failures, unattributed = [], 0, 0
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
            own = np.unique(log.tx["k"])
            cbr_k, cbr = log.cbr
            keep = (cbr_k < until) & ~np.isnan(cbr)
            cbr_rows.append(np.column_stack([cbr_k[keep], np.full(keep.sum(), ids[i]), cbr[keep]]))
        else:
            peer = rx_seq = rx_k = created = crc_keys = crc_counts = own = empty
        # judgements, a chunk of transmissions at a time
        heard = tx_index.find(np.where(rx_k < done, peer, -1), rx_seq)
        attributed = 0
        for a, b in zip(bounds[:-1], bounds[1:]):
            judged = (sender[a:b] != i) & (k[a:b] < until)
            if not judged.any():
                continue
            received = np.zeros(b - a, bool)
            received[heard[(heard >= a) & (heard < b)] - a] = True
            half_duplex = _member(k[a:b], own) & ~received
            distance = positions.distance(sender_at[a:b], positions.at(i, k[a:b]))
            lost = judged & ~received & ~half_duplex
            data_lost = _attribute_crc_failures(lost, start_key[a:b], distance, crc_keys, crc_counts)
            attributed += int(data_lost.sum())
            code = np.where(received, 0, np.where(half_duplex, 1, 2 + 2 * ~collided[a:b] + data_lost))[judged]
            tally += np.bincount(code, minlength=len(OUTCOMES))
            for w in DISTANCE_BINS_M:
                by_bin[w] = _add_rows(by_bin[w], (distance[judged] // w).astype(np.int64), code)
        unattributed += int(crc_counts.sum()) - attributed
        _timeliness(i, peer, rx_seq, rx_k, created, until, positions, samples_t, at_samples, link_range_m,
                    timeliness, log.path if log is not None else None)

    attempts = int(tally.sum())
    counts = dict(zip(OUTCOMES, (int(c) for c in tally)))
    n_sub_pool = scenario.radio.n_subchannels
    prr_rows = [_bin_row(w, b, row) for w in DISTANCE_BINS_M for b, row in enumerate(by_bin[w]) if row.sum()]
    cbr = np.concatenate(cbr_rows) if cbr_rows else np.zeros((0, 3))
    cbr = cbr[np.lexsort((cbr[:, 1], cbr[:, 0]))] if cbr.size else cbr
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
        **{f"{name}_ms": histogram_stats(timeliness[name].counts) for name in TIMELINESS},
        "cbr": sample_stats(cbr[:, 2]),
    }
    return RunAnalysis(metrics, prr_rows, {name: h.counts for name, h in timeliness.items()}, cbr)


def _bin_row(width: float, b: int, counts: np.ndarray) -> dict:
    attempts = int(counts.sum())
    return {"bin_m": width, "from_m": b * width, "to_m": (b + 1) * width, "attempts": attempts,
            "prr": int(counts[0]) / attempts, **dict(zip(OUTCOMES, (int(c) for c in counts)))}


def _timeliness(i, peer, seq, k, created, until, positions, samples_t, at_samples, link_range_m, out, path):
    """Packet delay, update delay and data age (module docstring) of receiver i's `rx` rows before
    `until`, added to the histograms in `out`."""
    ok = (peer >= 0) & (k < until)
    peer, seq, k, created = peer[ok], seq[ok], k[ok], created[ok]
    if not k.size:
        return
    if np.any(created == _MISSING):
        raise ValueError(f"{path}: an rx row without created_subframe")
    order = np.lexsort((k, seq, peer))
    peer, seq, k, created = peer[order], seq[order], k[order], created[order]
    first = np.ones(k.size, bool)  # the first reception of each packet
    first[1:] = (peer[1:] != peer[:-1]) | (seq[1:] != seq[:-1])
    peer, k, created = peer[first], k[first], created[first]
    out["packet_delay"].add(k + 1 - created, f"packet delay at vehicle log {path}")
    order = np.lexsort((k, peer))
    peer, k, created = peer[order], k[order], created[order]
    same = peer[1:] == peer[:-1]
    later, source = k[1:][same], peer[1:][same]
    near = positions.distance(positions.at(source, later), positions.at(i, later)) <= link_range_m
    out["update_delay"].add((k[1:] - k[:-1])[same][near], f"update delay at vehicle log {path}")
    n_samples = int(np.count_nonzero(samples_t <= until))
    if not n_samples:
        return
    sample = k // SAMPLE_EVERY_MS  # the first sample instant after subframe k: (k // 100 + 1) * 100
    use = sample < n_samples
    none = np.iinfo(np.int64).min
    newest = np.full((n_samples, at_samples.shape[1]), none, np.int64)
    np.maximum.at(newest, (sample[use], peer[use]), created[use])
    newest = np.maximum.accumulate(newest, axis=0)
    near = positions.distance(at_samples[:n_samples, i:i + 1, :], at_samples[:n_samples]) <= link_range_m
    valid = (newest > none) & near
    valid[:, i] = False
    out["data_age"].add((samples_t[:n_samples, None] - newest)[valid], f"data age at vehicle log {path}")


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
        path.write_text(f"{name}_ms,count\n" + "".join(f"{v},{c}\n" for v, c in zip(values.tolist(), counts[values].tolist())))
        written.append(path)
    path = run_dir / "cbr.csv"
    path.write_text("subframe,vehicle,cbr\n" + "".join(
        f"{int(k)},{int(v)},{c:.4f}\n" for k, v, c in analysis.cbr.tolist()))
    written.append(path)
    return written


# ---- the platoon application --------------------------------------------------------------------

def _column(rows: list[dict], name: str) -> np.ndarray:
    return np.array([float(r[name]) if r[name] != "" else math.nan for r in rows])


def compute_status_metrics(scenario, run_dir: Path) -> dict | None:
    """The platoon application's figures (paper §3-4), per follower: OTA status packets per second,
    channel use (`all_packets_per_s`: its MAC transmissions per second, the `tx` rows of its
    vehicle log; `messages_per_s`: the application messages they carried, of every kind), the
    leader's status recovery error |d_hat - d| + |v_hat - v| (mean, 95th percentile, max; the l1
    norm of the threshold test), the share of ms at which leader and follower hold the same estimate,
    and the largest shortfall from the desired gap (the minimum safe distance of §4) over the 1 ms
    true gaps of its status log, from the first ms it had a command from the leader on
    (`gap_shortfall_from_ms`; before it, SUMO drove the vehicle, not the platoon: the start-up).
    The leader's own transmissions and messages per second are under "leader_channel"."""
    if scenario.app.mode == "none":
        return None
    import json

    platoon = scenario.app_platoon()
    leader = platoon[0]
    leader_path = run_dir / f"status-{leader}.csv"
    if not leader_path.exists():
        return None
    by_vehicle = defaultdict(list)
    for row in _read_log(leader_path):
        by_vehicle[int(row["vehicle"])].append(row)
    out = {"mode": scenario.app.mode, "leader": leader, "followers": {}}
    seconds = len(by_vehicle[platoon[1]]) / 1000 if len(platoon) > 1 else 0
    out["leader_channel"] = _channel_use(run_dir, leader, seconds)
    for follower in platoon[1:]:
        path = run_dir / f"status-{follower}.csv"
        if not path.exists():
            continue
        mine = _read_log(path)
        theirs = {int(r["k"]): r for r in by_vehicle[follower]}
        rows = [(r, theirs[int(r["k"])]) for r in mine if int(r["k"]) in theirs and theirs[int(r["k"])]["d_hat_m"] != ""]
        true = [r for r, _ in rows]
        seen = [t for _, t in rows]
        d, v = _column(true, "d_m"), _column(true, "v_mps")
        d_hat, v_hat = _column(seen, "d_hat_m"), _column(seen, "v_hat_mps")
        error = np.abs(d_hat - d) + np.abs(v_hat - v)
        aligned = np.sum((_column(true, "d_hat_m") == d_hat) & (_column(true, "v_hat_mps") == v_hat))
        app_path = run_dir / f"app-{follower}.json"
        app = json.loads(app_path.read_text()) if app_path.exists() else {}
        sent = app.get("sent", {})
        seconds = len(mine) / 1000
        from_ms = app.get("first_command_ms")
        from_ms = 0 if from_ms is None else from_ms
        gaps = [float(r["d_m"]) for r in mine if int(r["k"]) >= from_ms]
        shortfall = scenario.control.desired_gap_m - min(gaps) if gaps else math.nan
        use = _channel_use(run_dir, follower, seconds)
        out["followers"][str(follower)] = {
            "status_packets_per_s": sent.get("status", 0) / seconds if seconds else math.nan,
            "all_packets_per_s": use["transmissions_per_s"],
            "messages_per_s": use["messages_per_s"],
            "sent": sent,
            "error_mean": float(error.mean()) if error.size else math.nan,
            "error_p95": float(np.percentile(error, 95)) if error.size else math.nan,
            "error_max": float(error.max()) if error.size else math.nan,
            "aligned_fraction": float(aligned / len(rows)) if rows else math.nan,
            "max_gap_shortfall_m": float(shortfall),
            "gap_shortfall_from_ms": from_ms,
        }
    return out


def _channel_use(run_dir: Path, vehicle: int, seconds: float) -> dict:
    """A vehicle's MAC transmissions (its log's `tx` rows) and application messages (app-<id>.json)
    per second over the `seconds` its status log covers."""
    import json

    log = run_dir / f"vehicle-{vehicle}.csv"
    app = run_dir / f"app-{vehicle}.json"
    tx = sum(1 for r in _read_log(log) if r["event"] == "tx" and int(r["subframe"]) < seconds * 1000) if log.exists() else 0
    messages = sum(json.loads(app.read_text())["sent"].values()) if app.exists() else 0
    return {"transmissions_per_s": tx / seconds if seconds else math.nan,
            "messages_per_s": messages / seconds if seconds else math.nan}
