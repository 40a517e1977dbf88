"""The multi-process testbed end to end: `hil run` with real emulator and vehicle processes over ZMQ."""
import csv
import json
import math
import os
import signal

import pytest
from conftest import hil_popen, hil_run, vehicle_pid, wait_for_file, wait_until_gone

from radio.channel.link import noise_power_dbm
from radio.channel.pathloss import get_path_loss_model

pytestmark = pytest.mark.processes


def vehicle(vid, x, offset=None, subchannel=-1, period=10, extra=""):
    text = f"[[vehicles]]\nid = {vid}\nposition_m = [{x}, 0.0, 1.5]\n{extra}"
    if offset is not None:
        text += (f"[vehicles.traffic]\nperiod_ms = {period}\noffset_ms = {offset}\nsubchannel = {subchannel}\n"
                 "payload_bytes = 300\nmcs = 10\n")
    return text


def scenario(tmp_path, body, duration=200, channel='shadowing = false\nfading = "none"'):
    path = tmp_path / "scenario.toml"
    path.write_text(f'name = "t"\n[run]\nduration_ms = {duration}\npeer_timeout_s = 20.0\n[channel]\n{channel}\n'
                    f"[traffic]\nperiod_ms = 10\npayload_bytes = 300\nmcs = 10\n{body}")
    return path


def receptions(out, vid):
    with (out / f"vehicle-{vid}.csv").open() as handle:
        return [row for row in csv.DictReader(handle) if row["event"] == "rx"]


def test_two_vehicles_50_m_apart_lose_nothing(tmp_path):
    path = scenario(tmp_path, vehicle(1, 0, offset=0) + vehicle(2, 50, offset=5))
    result, metrics = hil_run(path, tmp_path / "run")
    assert result.returncode == 0, result.stderr + result.stdout
    assert metrics["complete"] and metrics["transmissions"] == 40
    assert metrics["prr"] == 1.0 and sum(metrics["losses"].values()) == 0
    assert len(receptions(tmp_path / "run", 2)) == 20
    assert not list((tmp_path / "run").glob(".warm-up*"))  # the launcher removes the warm-up turn files


def test_prr_falls_with_distance_where_path_loss_says(tmp_path):
    # One transmitter, listeners from 50 m to 900 m, no shadowing: the SNR per resource element is
    # P_tx - 10 log10(REs on air) - PL(d) - N0 per RE; MCS 10 needs about 5.5 dB (link-level tests).
    xs = [50, 150, 250, 350, 500, 700, 900]
    body = vehicle(1, 0, offset=0) + "".join(vehicle(i + 2, x, offset=0, extra="") .replace(
        "[vehicles.traffic]\n", "[vehicles.traffic]\nenabled = false\n") for i, x in enumerate(xs))
    path = scenario(tmp_path, body, duration=300)
    result, metrics = hil_run(path, tmp_path / "run")
    assert result.returncode == 0, result.stderr
    model = get_path_loss_model("tr36885_highway")
    # 288 PSSCH REs at unit energy + 24 PSCCH REs 3 dB up carry the 23 dBm.
    re_power_dbm = 23.0 - 10 * math.log10(288 + 24 * 10**0.3)
    n0_re_dbm = noise_power_dbm(15_000.0, 9.0)
    for i, x in enumerate(xs):
        snr = re_power_dbm - float(model.loss_db(x, 5.9e9)) - n0_re_dbm
        got = len(receptions(tmp_path / "run", i + 2)) / 30
        if snr > 8.0:
            assert got == 1.0, (x, snr, got)
        elif snr < 3.0:
            assert got == 0.0, (x, snr, got)


def test_collision_and_half_duplex_happen_physically(tmp_path):
    # 1 and 2 send in the same subframes on the same subchannel, equally far from 3: neither decodes at 3
    # (equal power, no capture), and 1 and 2 cannot hear each other (half duplex). 4 sends alone, in
    # other subframes on subchannel 1, and is heard by everyone.
    body = (vehicle(1, -100, offset=0, subchannel=0) + vehicle(2, 100, offset=0, subchannel=0)
            + vehicle(3, 0, offset=3, subchannel=1, extra="").replace("offset_ms = 3", "offset_ms = 3\nenabled = false")
            + vehicle(4, 1, offset=5, subchannel=1))
    path = scenario(tmp_path, body)
    result, metrics = hil_run(path, tmp_path / "run")
    assert result.returncode == 0, result.stderr
    heard_by_3 = {int(r["peer"]) for r in receptions(tmp_path / "run", 3)}
    assert heard_by_3 == {4}
    assert metrics["losses"]["collision"] >= 2 * 20 * 2 - 1  # 1 and 2 at 3 and at 4, 20 packets each
    assert metrics["losses"]["half_duplex"] == 2 * 20
    assert {int(r["peer"]) for r in receptions(tmp_path / "run", 1)} == {4}


def test_cfo_and_delay_inside_the_design_range_still_decode(tmp_path):
    body = (vehicle(1, 0, offset=0, extra="cfo_ppm = 0.2\n") + vehicle(2, 150, offset=5, extra="cfo_ppm = -0.2\n"))
    path = scenario(tmp_path, body, channel='shadowing = false\nfading = "eva"\ncfo = true\npropagation_delay = true')
    result, metrics = hil_run(path, tmp_path / "run")
    assert result.returncode == 0, result.stderr
    assert metrics["prr"] > 0.9  # 2.4 kHz between them, 150 m of delay, EVA fading


def test_same_seed_same_logs_bit_for_bit(tmp_path):
    body = vehicle(1, 0) + vehicle(2, 120) + vehicle(3, 240)
    path = scenario(tmp_path, body, duration=150, channel='shadowing = true\nfading = "epa"')
    for run in ("a", "b"):
        result, _ = hil_run(path, tmp_path / run)
        assert result.returncode == 0, result.stderr
    for vid in (1, 2, 3):
        assert (tmp_path / "a" / f"vehicle-{vid}.csv").read_bytes() == (tmp_path / "b" / f"vehicle-{vid}.csv").read_bytes()


def test_killing_a_vehicle_ends_the_run_cleanly_with_partial_results(tmp_path):
    path = scenario(tmp_path, vehicle(1, 0, offset=0) + vehicle(2, 50, offset=5), duration=100_000)
    out = tmp_path / "run"
    proc = hil_popen("run", path, "--out", out)
    wait_for_file(out / "vehicle-2.csv", min_bytes=2000)
    os.kill(vehicle_pid(out, 2), signal.SIGKILL)
    out_text, err = proc.communicate(timeout=60)
    assert proc.returncode != 0
    assert "vehicle 2" in out_text + err
    metrics = json.loads((out / "metrics.json").read_text())
    assert not metrics["complete"] and metrics["transmissions"] > 0
    assert wait_until_gone("-f", str(out)) == []


def test_bad_scenario_is_a_clear_error(tmp_path):
    path = scenario(tmp_path, vehicle(1, 0) + vehicle(2, 50).replace("[50, 0.0, 1.5]", "[50, 0.0]"))
    result, _ = hil_run(path, tmp_path / "run")
    assert result.returncode == 2 and "vehicles[1].position_m" in result.stderr


def test_ctrl_c_stops_every_process_and_keeps_results(tmp_path):
    path = scenario(tmp_path, vehicle(1, 0, offset=0) + vehicle(2, 50, offset=5), duration=100_000)
    out = tmp_path / "run"
    proc = hil_popen("run", path, "--out", out, start_new_session=True)
    wait_for_file(out / "vehicle-2.csv", min_bytes=2000)
    os.killpg(proc.pid, signal.SIGINT)  # what a terminal's Ctrl-C does: the whole process group
    out_text, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, out_text + err
    assert "interrupted" in out_text
    metrics = json.loads((out / "metrics.json").read_text())
    assert not metrics["complete"] and metrics["prr"] == 1.0
    assert json.loads((out / "emulator.json").read_text())["subframes_completed"] > 0
    assert wait_until_gone("-f", str(out)) == []
