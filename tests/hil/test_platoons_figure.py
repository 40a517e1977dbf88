"""platoons.png, the paper's Fig. "sumoRes" (issue 12): one column per multi-platoon run (gaps of every
follower with the leader's speed, one follower's packet timing, its true gap vs the leader's estimate),
from real system-level runs over SUMO of a small fleet of the paper's scenario."""
from __future__ import annotations

import csv
import json
from pathlib import Path

import matplotlib.image
import numpy as np
import pytest

from hil.cli import main
from hil.plots_platoons import PlatoonsFigureError, RunSettings, default_label, load_run, platoons_figure
from hil.scenario import load
from hil.system import run_system

SCENARIO = Path(__file__).resolve().parents[2] / "scenarios" / "multi_platoon.toml"
SMALL = ["fleet.count=2", "fleet.size=3", "run.duration_ms=2000"]
SCHEMES = {"baseline": ["app.mode=baseline"], "no_corrections": ["predictive.corrections=false", "predictive.repair_lost_status=false"], "predictive": []}


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """The paper's three columns, each a short run of two platoons of three."""
    out = {}
    for name, extra in SCHEMES.items():
        run_dir = tmp_path_factory.mktemp(name)
        assert run_system(load(SCENARIO, SMALL + extra), run_dir).exit_code == 0
        out[name] = run_dir
    return out


def _status(run_dir: Path, vehicle: int) -> list[dict]:
    with (run_dir / f"status-{vehicle}.csv").open(newline="") as handle:
        return list(csv.DictReader(handle))


def _followers(run_dir: Path) -> list[int]:
    return sorted(map(int, json.loads((run_dir / "metrics.json").read_text())["status"]["followers"]))


@pytest.mark.parametrize("scheme", list(SCHEMES))
def test_each_multi_platoon_run_writes_its_own_column(runs, scheme):
    run_dir = runs[scheme]
    image = matplotlib.image.imread(run_dir / "platoons.png")
    assert image.shape[0] == 10 * 120 and image.shape[1] == round((5.2 + 1.5) * 120)  # figsize x dpi, one column
    run = load_run(run_dir)
    fig = platoons_figure([run])
    assert len(fig.axes) == 4  # three rows and, made after them, the leader speed's twin axis
    gap_ax, timing_ax, pred_ax = fig.axes[:3]
    label = {"baseline": "status-unaware, every 40 ms", "no_corrections": "parallel communications, no corrections",
             "predictive": "parallel communications"}[scheme]
    assert gap_ax.get_title().splitlines()[0] == label
    # One gap line per follower of every platoon, drawn from its status log's 1 ms true gaps.
    followers = _followers(run_dir)
    gap_lines = {line.get_gid(): line for line in gap_ax.lines if (line.get_gid() or "").startswith("gap-")}
    assert sorted(gap_lines) == sorted(f"gap-{f}" for f in followers) and len(followers) == 4
    rows = _status(run_dir, followers[-1])
    # (The figure reads with hil.results' compiled parser: within an ulp of float().)
    np.testing.assert_allclose(gap_lines[f"gap-{followers[-1]}"].get_ydata(), [float(r["d_m"]) for r in rows],
                               rtol=1e-15)
    # The leader's speed follows the paper_highway profile: it enters at 10 m/s and accelerates.
    speed = next(line for ax in fig.axes for line in ax.lines if line.get_gid() == "leader-speed").get_ydata()
    assert speed[0] == pytest.approx(10.0, abs=0.05) and speed[-1] > speed[0] + 2
    # Row 2 counts what the source produced: as many as its application reports having sent.
    sent = json.loads((run_dir / f"app-{run.follower}.json").read_text())["sent"]
    assert run.follower == followers[0] == 2 and run.leader == 1
    assert run.produced["status"].size == sent["status"] and run.produced["correction"].size == sent["correction"]
    if scheme == "baseline":  # the status-unaware timer: a status every 40 ms and nothing else
        assert run.produced["status"].size >= 2000 // 40 - 1
        assert np.allclose(np.round(run.produced["status"] * 1000) % 40, 0)
        assert run.produced["correction"].size == run.produced["calibration"].size == 0
    else:
        assert run.produced["calibration"].size >= 2  # every T_model = 500 ms
    if scheme == "predictive":
        assert run.produced["correction"].size >= 4  # every T_correction = 500 ms, and at the start
    if scheme == "no_corrections":
        assert run.produced["correction"].size == 0
    timing = sorted((line for line in timing_ax.lines if (line.get_gid() or "").startswith("timing-")),
                    key=lambda line: line.get_gid())
    assert [line.get_xdata().size for line in timing] == [run.produced["status"].size, run.produced["correction"].size,
                                                          run.produced["calibration"].size, run.follower_on_air.size,
                                                          run.leader_on_air.size]
    assert run.follower_on_air.size > 0 and run.leader_on_air.size > 0
    # Row 3: the follower's own d against what its leader logged of it.
    leader_rows = [r for r in _status(run_dir, 1) if r["vehicle"] == "2" and r["d_hat_m"] != ""]
    estimate = next(line for line in pred_ax.lines if line.get_gid() == "estimate")
    np.testing.assert_allclose(estimate.get_ydata(), [float(r["d_hat_m"]) for r in leader_rows], rtol=1e-15)
    truth = next(line for line in pred_ax.lines if line.get_gid() == "truth")
    np.testing.assert_allclose(truth.get_ydata(), [float(r["d_m"]) for r in _status(run_dir, 2)], rtol=1e-15)


def test_hil_platoons_draws_the_three_columns_in_the_order_given(runs, tmp_path, capsys):
    out = tmp_path / "platoons.png"
    order = [runs["baseline"], runs["no_corrections"], runs["predictive"]]
    assert main(["platoons", *map(str, order), "--out", str(out), "--follower", "5"]) == 0
    image = matplotlib.image.imread(out)
    assert image.shape[:2] == (10 * 120, round((5.2 * 3 + 1.5) * 120))
    columns = [load_run(r, 5) for r in order]
    fig = platoons_figure(columns)
    titles = [ax.get_title().splitlines()[0] for ax in fig.axes if "gaps to the vehicle" in ax.get_title()]
    assert titles == ["status-unaware, every 40 ms", "parallel communications, no corrections", "parallel communications"]
    timing_titles = [ax.get_title() for ax in fig.axes if ax.get_title().startswith("packet timing")]
    assert len(timing_titles) == 3 and all("follower 5" in t and "leader 4" in t for t in timing_titles)
    gap_axes = [ax for ax in fig.axes if "gaps to the vehicle" in ax.get_title()]
    assert len({ax.get_ylim() for ax in gap_axes}) == 1  # the columns share the gap scale
    assert main(["platoons", *map(str, order), "--out", str(out), "--labels", "a", "b", "c"]) == 0
    assert [load_run(r, None, label).label for r, label in zip(order, "abc")] == ["a", "b", "c"]


def test_the_default_labels_say_whether_lost_statuses_are_still_repaired():
    base = dict(mode="predictive", baseline_interval_ms=40, desired_gap_m=5.0, app_platoons=((1, 2),), all_platoons=True)
    assert default_label(RunSettings(**base, corrections=True, repair_lost_status=True)) == "parallel communications"
    assert default_label(RunSettings(**base, corrections=False, repair_lost_status=False)) == (
        "parallel communications, no corrections")
    assert default_label(RunSettings(**base, corrections=False, repair_lost_status=True)) == (
        "parallel communications, no periodic corrections (lost-status repairs on)")
    assert default_label(RunSettings(**{**base, "mode": "baseline", "baseline_interval_ms": 70}, corrections=True,
                                     repair_lost_status=True)) == "status-unaware, every 70 ms"


def test_bad_input_names_what_is_wrong(runs, tmp_path, capsys):
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main(["platoons", str(runs["predictive"]), str(empty), "--out", str(tmp_path / "x.png")]) == 2
    assert f"{empty}: no readable scenario.json" in capsys.readouterr().err
    (empty / "scenario.json").write_text((runs["predictive"] / "scenario.json").read_text())
    assert main(["platoons", str(empty), "--out", str(tmp_path / "x.png")]) == 2
    assert f"{empty}: no status-<leader>.csv" in capsys.readouterr().err
    assert main(["platoons", str(runs["predictive"]), "--follower", "99", "--out", str(tmp_path / "x.png")]) == 2
    err = capsys.readouterr().err
    assert "follower 99" in err and "2, 3, 5, 6" in err
    assert main(["platoons", str(runs["predictive"]), "--follower", "1", "--out", str(tmp_path / "x.png")]) == 2
    assert "follower 1 is not a follower" in capsys.readouterr().err  # a leader is no follower
    assert main(["platoons", str(runs["predictive"]), "--labels", "a", "b", "--out", str(tmp_path / "x.png")]) == 2
    assert "2 labels for 1 runs" in capsys.readouterr().err
    assert not (tmp_path / "x.png").exists()
    assert main(["platoons", str(runs["predictive"]), "--out", str(tmp_path / "no" / "x.png")]) == 2
    assert f"--out {tmp_path / 'no' / 'x.png'}: cannot write it" in capsys.readouterr().err
    with pytest.raises(PlatoonsFigureError, match="not a run directory"):
        load_run(tmp_path / "missing")


def test_a_run_that_logged_nothing_gets_its_other_results_and_says_why_there_is_no_figure(tmp_path, capsys):
    from hil.plots_platoons import platoons_for_run

    scenario = load(SCENARIO, SMALL)
    assert platoons_for_run(scenario, tmp_path) is None and not (tmp_path / "platoons.png").exists()
    assert f"platoons.png not written: {tmp_path}: no status-<leader>.csv" in capsys.readouterr().err
    one_platoon = load(SCENARIO, SMALL + ['app.platoons="first"'])
    assert platoons_for_run(one_platoon, tmp_path) is None and capsys.readouterr().err == ""
