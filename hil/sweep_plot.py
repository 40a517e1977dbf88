"""sweep.png of `hil sweep`: one metric against the first swept key, the mean over seeds with its 95 %
confidence interval (Student t, n - 1 degrees of freedom), one line per value of the other swept keys."""
from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def mean_ci95(values: list[float]) -> tuple[float, float]:
    """(mean, half width of the 95 % confidence interval of the mean): t_{0.975, n-1} s / sqrt(n), with s
    the sample standard deviation; the half width is NaN for one value (no spread to estimate)."""
    from scipy.stats import t

    n = len(values)
    mean = sum(values) / n
    if n < 2:
        return mean, math.nan
    s = math.sqrt(sum((v - mean) ** 2 for v in values) / (n - 1))
    return mean, float(t.ppf(0.975, n - 1)) * s / math.sqrt(n)


def _number(value) -> float | None:
    if isinstance(value, bool) or value is None or value == "":
        return None
    try:
        number = float(value)
    except (TypeError, ValueError):
        return None
    return number if math.isfinite(number) else None


def summarise(rows: list[dict], keys: list[str], metric: str) -> dict[tuple, list[tuple]]:
    """{values of keys[1:]: [(value of keys[0], mean, ci half width, n), ...] in the grid's order} of the
    runs with a numeric `metric` (failed runs and runs without it do not count)."""
    groups: dict[tuple, dict] = {}
    for row in rows:
        value = _number(row.get(metric))
        if row.get("status") != "ok" or value is None:
            continue
        line = groups.setdefault(tuple(row[k] for k in keys[1:]), {})
        line.setdefault(row[keys[0]], []).append(value)
    return {line: [(x, *mean_ci95(v), len(v)) for x, v in points.items()] for line, points in groups.items()}


def plot_sweep(rows: list[dict], keys: list[str], metric: str, path: Path, title: str) -> Path | None:
    """The figure (None when no run has the metric)."""
    lines = summarise(rows, keys, metric)
    if not lines:
        return None
    xs = [x for points in lines.values() for x, *_ in points]
    numeric = all(_number(x) is not None for x in xs)
    ticks = list(dict.fromkeys(xs))  # categorical axis (strings, booleans): the grid's order
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for n, (line, points) in enumerate(lines.items()):
        x = [float(p[0]) if numeric else ticks.index(p[0]) for p in points]
        mean = [p[1] for p in points]
        half = [0.0 if math.isnan(p[2]) else p[2] for p in points]
        label = ", ".join(f"{k} = {v}" for k, v in zip(keys[1:], line)) or None
        ax.errorbar(x, mean, yerr=half, fmt="o-", capsize=3, color=f"C{n % 10}", label=label)
    if not numeric:
        ax.set_xticks(range(len(ticks)), [str(t) for t in ticks])
    seeds = sorted({p[3] for points in lines.values() for p in points})
    ax.set_xlabel(keys[0])
    ax.set_ylabel(metric)
    ax.set_title(f"{title}: mean and 95 % CI (Student t) over {'/'.join(map(str, seeds))} seeds")
    ax.grid(True, alpha=0.3)
    if len(keys) > 1:
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
