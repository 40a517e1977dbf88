"""A recorded trace as the bridge's world (`[world] kind = "trace"`): every vehicle's positions read
from a CSV file instead of simulated, for vehicles that enter and leave the road during a run.

The file (`world.trace_file`, relative to the scenario file) has a header naming at least the columns
`t_ms,vehicle,x_m,y_m,z_m` (any order; other columns are ignored), and one row per (time, vehicle):

- a vehicle is on the road from its first row to its last (subframes t_first <= k <= t_last), and
  off it before and after: one interval per vehicle;
- between rows its position is interpolated linearly at each 1 ms step; its velocity is the
  difference quotient of the two rows around k (the exact derivative of that interpolation, constant
  between rows; the last segment's at the last row, zero for a vehicle with one row). Velocity
  columns in the file are not read: a trace of positions is what recorders (and SUMO's fcd-output)
  give, and differences keep position and velocity consistent;
- speed is |velocity|, the heading its direction in the x-y plane, the acceleration the change of
  speed over the last step; there are no lanes, gaps or fronts (-1, NaN, -1) and no collisions.

A trace vehicle is not commanded: the bridge's accelerations (a controller's, a leader's profile) are
taken and ignored, the trace alone says where a vehicle is. Off the road, a vehicle's row holds its
first (before) or last (after) traced position, at rest: placeholders nobody uses (protocol `present`).

A file that cannot be a trace (a missing column, a value that is not a finite number, a vehicle that
is not one of the scenario's or not an integer, times not increasing for a vehicle, a scenario vehicle
with no row) raises TraceError (a ValueError) naming the file, the line and the column.
"""
from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np

from sumo_bridge.protocol import WorldState, all_present
from sumo_bridge.world import STEP_S, WorldSpec

COLUMNS = ("t_ms", "vehicle", "x_m", "y_m", "z_m")


class TraceError(ValueError):
    """A trace file that breaks the format; names the file, line and column."""

    def __init__(self, path, line: int, column: str | None, message: str):
        where = f"{path}: line {line}" + (f", column '{column}'" if column else "")
        super().__init__(f"{where}: {message}")
        self.path, self.line, self.column = str(path), line, column


class Trace:
    """A trace file's rows per vehicle, in scenario order: times (ms) and positions (m)."""

    def __init__(self, path: str | Path, ids):
        self.path = Path(path)
        self.ids = tuple(int(v) for v in ids)
        times: dict[int, list[float]] = {v: [] for v in self.ids}
        points: dict[int, list[tuple[float, float, float]]] = {v: [] for v in self.ids}
        last_line: dict[int, int] = {}
        try:
            handle = self.path.open(newline="", encoding="utf-8")
        except OSError as error:
            raise TraceError(self.path, 0, None, f"cannot read the trace: {error.strerror or error}") from None
        with handle:
            reader = csv.reader(handle)
            try:
                header = [name.strip() for name in next(reader)]
            except StopIteration:
                raise TraceError(self.path, 1, None, f"empty: expected a header naming {', '.join(COLUMNS)}") from None
            except (csv.Error, UnicodeDecodeError) as error:
                raise TraceError(self.path, 1, None, f"not CSV text: {error}") from None
            for name in COLUMNS:
                if name not in header:
                    raise TraceError(self.path, 1, name, f"missing (the header is {','.join(header)})")
            at = {name: header.index(name) for name in COLUMNS}
            try:
                for fields in reader:
                    line = reader.line_num
                    if not fields or (len(fields) == 1 and not fields[0].strip()):
                        continue  # a blank line
                    if len(fields) != len(header):
                        raise TraceError(self.path, line, None, f"{len(fields)} fields, the header has {len(header)}")
                    t, x, y, z = (self._number(fields[at[c]], line, c) for c in ("t_ms", "x_m", "y_m", "z_m"))
                    vehicle = self._vehicle(fields[at["vehicle"]], line)
                    if times[vehicle] and not t > times[vehicle][-1]:
                        raise TraceError(self.path, line, "t_ms",
                                         f"{t:g} is not after vehicle {vehicle}'s previous row "
                                         f"(line {last_line[vehicle]}, t_ms {times[vehicle][-1]:g}): times must increase")
                    times[vehicle].append(t)
                    points[vehicle].append((x, y, z))
                    last_line[vehicle] = line
            except csv.Error as error:
                raise TraceError(self.path, reader.line_num, None, f"not CSV: {error}") from None
            except UnicodeDecodeError as error:
                raise TraceError(self.path, reader.line_num + 1, None, f"not UTF-8 text: {error}") from None
        missing = [v for v in self.ids if not times[v]]
        if missing:
            raise TraceError(self.path, reader.line_num, "vehicle", f"no row for scenario vehicle(s) {missing}")
        self.times_ms = [np.array(times[v]) for v in self.ids]
        self.positions_m = [np.array(points[v]).reshape(-1, 3) for v in self.ids]

    def _number(self, text: str, line: int, column: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise TraceError(self.path, line, column, f"{text.strip()!r} is not a number") from None
        if not math.isfinite(value):
            raise TraceError(self.path, line, column, f"{text.strip()!r} is not finite")
        return value

    def _vehicle(self, text: str, line: int) -> int:
        try:
            vehicle = int(text)
        except ValueError:
            raise TraceError(self.path, line, "vehicle", f"{text.strip()!r} is not a vehicle id (an integer)") from None
        if vehicle not in self.ids:
            raise TraceError(self.path, line, "vehicle", f"{vehicle} is not a scenario vehicle (ids {list(self.ids)})")
        return vehicle

    def span_ms(self, vehicle_row: int) -> tuple[float, float]:
        """(first, last) row time (ms) of the vehicle in this scenario row."""
        t = self.times_ms[vehicle_row]
        return float(t[0]), float(t[-1])


class TraceWorld:
    """The World of sumo_bridge.world over a Trace: positions interpolated each 1 ms step, presence from
    each vehicle's first row to its last (module docstring). Commands are ignored."""

    def __init__(self, spec: WorldSpec):
        if spec.kind != "trace":
            raise ValueError(f"world kind {spec.kind!r}: TraceWorld runs 'trace'")
        self.spec = spec
        trace = Trace(spec.trace_file, spec.ids)
        n = len(spec.ids)
        self._ids = np.array(spec.ids, np.int32)
        # Every vehicle's rows one after another; per vehicle its first and last row in them.
        self._t = np.concatenate(trace.times_ms)
        self._p = np.concatenate(trace.positions_m)
        counts = np.array([t.size for t in trace.times_ms])
        self._first = np.concatenate(([0], np.cumsum(counts)[:-1]))
        self._last = self._first + counts - 1
        self._t_first, self._t_last = self._t[self._first], self._t[self._last]
        self._row = self._first.copy()  # the row each vehicle's segment starts at (t[row] <= k)
        self._fixed = np.full(n, -1, np.int32)
        self._lane = np.full(n, -1, np.int32)
        for array in (self._ids, self._fixed, self._lane):
            array.flags.writeable = False  # shared by every state
        self._present = None
        self._speed = np.zeros(n)
        self.k = 0

    def start(self) -> WorldState:
        """The state at subframe 0."""
        self.k = 0
        return self._state()

    def step(self, commands: dict) -> WorldState:
        """Advance 1 ms; `commands` are ignored (a traced vehicle goes where its trace says)."""
        self.k += 1
        return self._state()

    def close(self) -> None:
        """Nothing to release (idempotent)."""

    def _state(self) -> WorldState:
        k = float(self.k)
        t, p, row, last = self._t, self._p, self._row, self._last
        # Move each vehicle's segment on to the one holding k (rows are usually >= 1 ms apart: one pass).
        while True:
            on = (row < last) & (t[np.minimum(row + 1, last)] <= k)
            if not on.any():
                break
            row[on] += 1
        nxt = np.minimum(row + 1, last)
        moving = nxt > row
        dt_ms = np.where(moving, t[nxt] - t[row], 1.0)
        slope = np.where(moving[:, None], (p[nxt] - p[row]) / dt_ms[:, None], 0.0)  # m per ms
        # Before its first row or after its last a vehicle is held where it was (a placeholder).
        at = np.clip(k, self._t_first, self._t_last)
        begun = at >= t[row]
        position = p[row] + slope * np.where(begun, at - t[row], 0.0)[:, None]
        present = (k >= self._t_first) & (k <= self._t_last)
        # Velocity: the segment's slope, and that of the segment before at the last row.
        before = np.maximum(row - 1, self._first)
        at_end = (row == last) & (before < row)
        slope[at_end] = (p[row[at_end]] - p[before[at_end]]) / (t[row[at_end]] - t[before[at_end]])[:, None]
        velocity = np.where(present[:, None], slope * 1e3, 0.0)
        speed = np.sqrt(np.einsum("ij,ij->i", velocity, velocity))
        # The change of speed over the last step, where the vehicle was on the road for both ends of it.
        was = self._present if self._present is not None else np.zeros(present.size, bool)
        accel = np.where(present & was, (speed - self._speed) / STEP_S, 0.0)
        self._speed = speed
        if present.all():
            present = all_present(present.size)
        elif self._present is not None and np.array_equal(present, self._present):
            present = self._present  # one object while nothing changes
        else:
            present.flags.writeable = False
        self._present = present
        return WorldState(k=self.k, ids=self._ids, position_m=position, velocity_mps=velocity, speed_mps=speed,
                          accel_mps2=accel, heading_rad=np.arctan2(velocity[:, 1], velocity[:, 0]), lane=self._lane,
                          gap_m=np.full(speed.size, np.nan), front=self._fixed, present=present)
