"""`hil compare`: one table of the platoon figures of finished runs, null figures as '-'."""
import json

from hil.cli import main


def _run(tmp_path, name, mode, tx_per_s, messages_per_s, p95):
    run = tmp_path / name
    run.mkdir()
    follower = {"status_packets_per_s": 100.0 if mode == "baseline" else 0.2, "all_packets_per_s": tx_per_s,
                "messages_per_s": messages_per_s, "error_mean": 0.03, "error_p95": p95, "error_max": 0.2,
                "aligned_fraction": 0.98, "max_gap_shortfall_m": 0.06}
    run.joinpath("metrics.json").write_text(json.dumps(
        {"status": {"mode": mode, "followers": {"2": follower}}, "losses": {"half_duplex": 62, "collision": 14}}))
    return run


def test_compare_prints_transmissions_and_messages_per_run(tmp_path, capsys):
    a = _run(tmp_path, "pred", "predictive", 10.8, 11.8, 0.083)
    b = _run(tmp_path, "base", "baseline", 61.9, 100.0, None)  # a NaN in the run, written as null
    assert main(["compare", str(a), str(b)]) == 0
    header, pred, base = capsys.readouterr().out.splitlines()
    assert header.split()[4:6] == ["tx/s", "msg/s"]
    assert pred.split()[:7] == ["pred", "predictive", "2", "0.2", "10.8", "11.8", "0.030"]
    assert base.split()[3:8] == ["100.0", "61.9", "100.0", "0.030", "-"] and base.endswith("62, 14, 0")


def test_compare_names_a_run_without_figures(tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    assert main(["compare", str(tmp_path / "empty")]) == 2
    assert "empty: no readable metrics.json" in capsys.readouterr().err
