"""`hil link` as a user runs it: a real process, its files, its errors, Ctrl-C."""
import csv
import json
import os
import signal
import time

import pytest
from conftest import hil, hil_popen, wait_until_gone

pytestmark = pytest.mark.processes


def test_json_output_csv_and_plot(tmp_path):
    result = hil("link", "uncoded", "--scheme", "QPSK", "--snr-db", "0:4:2", "--max-frames", "20",
                 "--json", "--out", str(tmp_path))
    assert result.returncode == 0, result.stderr
    document = json.loads(result.stdout)
    assert [p["snr_db"] for p in document["points"]] == [0.0, 2.0, 4.0]
    assert document["complete"] and document["config"]["scheme"] == "QPSK"
    bers = [p["ber"] for p in document["points"]]
    assert bers == sorted(bers, reverse=True) and 0.05 < bers[0] < 0.1  # Q(sqrt(2)) = 0.0786 at 0 dB
    rows = list(csv.DictReader((tmp_path / "uncoded.csv").open()))
    assert len(rows) == 3
    assert (tmp_path / "uncoded.png").stat().st_size > 10_000
    assert "SNR dB" in result.stderr  # the table goes to stderr when --json takes stdout


def test_same_seed_same_result(tmp_path):
    args = ("link", "pssch", "--mcs", "5", "--snr-db=-2,-1", "--max-frames", "40", "--json", "--workers", "2")
    first = json.loads(hil(*args, "--out", str(tmp_path / "a")).stdout)
    second = json.loads(hil(*args, "--out", str(tmp_path / "b")).stdout)
    assert first["points"] == second["points"]


@pytest.mark.parametrize(
    "args,message",
    [
        (("link", "pssch", "--payload-bytes", "5000"), "payload"),
        (("link", "pssch", "--subchannel-size", "60"), "do not fit"),
        (("link", "pssch", "--mcs", "40"), "MCS"),
        (("link", "turbo", "--channel", "eva"), "multipath"),
        (("link", "uncoded", "--snr-db", "5:1:1"), "START:STOP:STEP"),
    ],
)
def test_bad_arguments_are_clear_errors(args, message, tmp_path):
    result = hil(*args, "--out", str(tmp_path))
    assert result.returncode == 2
    assert message in result.stderr
    assert "Traceback" not in result.stderr


def test_ctrl_c_keeps_finished_points_and_leaves_no_workers(tmp_path):
    proc = hil_popen("link", "turbo", "--snr-db", "0:1.2:0.1", "--max-frames", "400", "--min-errors", "1000000",
                     "--out", tmp_path, start_new_session=True)
    csv_path = tmp_path / "turbo.csv"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and (not csv_path.exists() or len(csv_path.read_text().splitlines()) < 2):
        time.sleep(0.2)
    os.killpg(proc.pid, signal.SIGINT)  # what the terminal does on Ctrl-C: the whole process group
    try:
        _, err = proc.communicate(timeout=60)
    finally:  # a run that does not stop must not outlive the test
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == 130, err
    assert "interrupted" in err
    rows = list(csv.DictReader(csv_path.open()))
    assert len(rows) >= 1 and int(rows[0]["frames"]) == 400
    saved = json.loads((tmp_path / "turbo.json").read_text())
    assert saved["complete"] is False and len(saved["points"]) == len(rows)
    # No worker process of that run survives it.
    assert wait_until_gone("-g", str(proc.pid)) == []
