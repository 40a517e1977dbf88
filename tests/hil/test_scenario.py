"""Scenario files: every bad key is an error naming it; overrides reach every field."""
from pathlib import Path

import pytest

from hil.scenario import ScenarioError, load

BASE = """
name = "two"
[run]
duration_ms = 200
[[vehicles]]
id = 1
[[vehicles]]
id = 2
position_m = [50.0, 0.0, 1.5]
"""


def write(tmp_path, text):
    path = tmp_path / "s.toml"
    path.write_text(text)
    return path


def test_defaults_and_values(tmp_path):
    s = load(write(tmp_path, BASE))
    assert s.run.duration_ms == 200 and s.vehicles[1].position_m == (50.0, 0.0, 1.5)
    assert s.radio.pool().pssch_n_prb(1) == 24  # the paper's default pool
    assert s.traffic_of(s.vehicles[0]) == s.traffic


@pytest.mark.parametrize(
    "extra,key",
    [
        ("[run]\nduraton_ms = 3", "run.duraton_ms"),
        ("[radio]\ntx_power_dbm = 'high'", "radio.tx_power_dbm"),
        ("[radio]\nbandwidth_mhz = 15", "radio.bandwidth_mhz"),
        ("[channel]\nfading = 'nakagami'", "channel.fading"),
        ("[channel]\npath_loss = 'hata'", "channel.path_loss"),
        ("[traffic]\nperiod_ms = 0", "traffic.period_ms"),
        ("[radio]\nn_subchannels = 5", "radio"),
        ("[run]\nwait = 'busy'", "run.wait"),
    ],
)
def test_bad_values_name_their_key(tmp_path, extra, key):
    text = BASE.replace("[run]\nduration_ms = 200", "") + "\n" + extra
    with pytest.raises(ScenarioError, match=key.replace(".", r"\.").replace("[", r"\[")):
        load(write(tmp_path, text))


def test_bad_vehicle_fields(tmp_path):
    with pytest.raises(ScenarioError, match=r"vehicles\[1\]\.position_m"):
        load(write(tmp_path, BASE.replace("[50.0, 0.0, 1.5]", "[50.0, 0.0]")))
    with pytest.raises(ScenarioError, match="unique"):
        load(write(tmp_path, BASE.replace("id = 2", "id = 1")))
    with pytest.raises(ScenarioError, match=r"vehicles\[0\]\.id: required"):
        load(write(tmp_path, BASE.replace("id = 1\n", "", 1)))


def test_overrides(tmp_path):
    s = load(write(tmp_path, BASE), ["run.duration_ms=500", "channel.fading=eva", "vehicles[1].cfo_ppm=0.1"])
    assert s.run.duration_ms == 500 and s.channel.fading == "eva" and s.vehicles[1].cfo_ppm == 0.1
    with pytest.raises(ScenarioError, match="unknown key"):
        load(write(tmp_path, BASE), ["run.nope=1"])
    with pytest.raises(ScenarioError, match="KEY=VALUE"):
        load(write(tmp_path, BASE), ["run.duration_ms"])


def test_missing_and_broken_files(tmp_path):
    with pytest.raises(ScenarioError, match="no such scenario"):
        load(tmp_path / "absent.toml")
    with pytest.raises(ScenarioError, match="not valid TOML"):
        load(write(tmp_path, "[run\n"))


def test_application_sections_are_checked_naming_the_key():
    cases = {"predictive.threshold=-1": "predictive.PredictiveConfig.threshold", "mac.rri_ms=10": "mac.MacConfig.rri_ms",
             'app.mode="fast"': "app.mode", "predictive.bogus=1": "predictive.bogus", "app.leader=3": "app.leader",
             'vehicles[1].controller="gap_keeping"': "vehicles[1].controller"}
    for override, key in cases.items():
        with pytest.raises(ScenarioError, match=key.replace("[", r"\[").replace("]", r"\]")):
            load(Path(__file__).resolve().parents[2] / "scenarios" / "sdr2.toml", [override])


def test_run_wait_spins_only_when_the_testbed_fits_the_cpus(tmp_path, monkeypatch):
    import os

    from hil.scenario import SPIN_WAIT_S

    path = write(tmp_path, BASE)
    (tmp_path / "bigger").mkdir()
    bigger = write(tmp_path / "bigger", BASE + "[[vehicles]]\nid = 3\n")
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0})
    assert load(path).spin_wait_s() == SPIN_WAIT_S  # emulator + 2 vehicles on 1 CPU
    assert load(path, ["run.wait=block"]).spin_wait_s() == 0.0
    assert load(bigger).spin_wait_s() == 0.0  # 4 processes on 1 CPU: spinners would take its time
    assert load(bigger, ["run.wait=spin"]).spin_wait_s() == SPIN_WAIT_S


# Issue 10, part 3: the loader leaked Python tracebacks and accepted values that crash a process later.


def test_unreadable_sources_are_scenario_errors(tmp_path):
    path = tmp_path / "latin1.toml"
    path.write_bytes(BASE.replace('"two"', '"caf\xe9"').encode("latin-1"))
    with pytest.raises(ScenarioError, match="not UTF-8"):  # UnicodeDecodeError before
        load(path)
    with pytest.raises(ScenarioError, match="is a directory"):  # IsADirectoryError before
        load(tmp_path)


@pytest.mark.parametrize("override", ["vehicles[x].id=3", "vehicles[0.id=3", "vehicles[-1].id=3", "vehicles[0]x.id=3",
                                      "run..seed=3", "run[0].seed=3", "vehicles[7].id=3", "name[0]=3",
                                      "vehicles.id=3"])
def test_bad_override_paths_are_errors(tmp_path, override):
    # ValueError / KeyError before, and `vehicles[0.id=3` was silently read as `vehicles[0].id=3`.
    with pytest.raises(ScenarioError, match="--set"):
        load(write(tmp_path, BASE), [override])


def test_good_override_paths_still_work(tmp_path):
    s = load(write(tmp_path, BASE), ["vehicles[1].cfo_ppm=0.2", "run.seed=9", "vehicles[1].position_m[2]=2.5"])
    assert s.vehicles[1].cfo_ppm == 0.2 and s.run.seed == 9 and s.vehicles[1].position_m[2] == 2.5


@pytest.mark.parametrize("name", ["../../../x", "/tmp/x", "a/b", ".hidden", "", "x" * 101, "a b"])
def test_a_name_is_a_plain_directory_name(tmp_path, name):
    # `name = "../../../x"` wrote the run outside runs/ before.
    with pytest.raises(ScenarioError, match="^name:"):
        load(write(tmp_path, BASE.replace('name = "two"', f"name = {name!r}".replace("'", '"'))))


def test_the_default_name_from_the_file_is_made_safe(tmp_path):
    path = tmp_path / "my run (2).toml"
    path.write_text(BASE.replace('name = "two"\n', ""))
    assert load(path).name == "my_run__2_"


@pytest.mark.parametrize(
    "override,key",
    [
        ("traffic.payload_bytes=5000", "traffic.payload_bytes"),  # MCS 10 on 24 PRB carries ~1.1 kB
        ("traffic.subchannel=2", "traffic.subchannel"),  # the pool has subchannels 0 and 1
        ("vehicles[1].position_m=[1e300, 0.0, 1.5]", r"vehicles\[1\].position_m"),
        ("vehicles[1].velocity_mps=[3e8, 0.0, 0.0]", r"vehicles\[1\].velocity_mps"),
        ("run.peer_timeout_s=1e300", "run.peer_timeout_s"),
        ("run.seed=-1", "run.seed"),
    ],
)
def test_values_that_would_crash_a_process_later_are_refused_at_load(tmp_path, override, key):
    load(write(tmp_path, BASE))
    with pytest.raises(ScenarioError, match=key):
        load(write(tmp_path, BASE), [override])


def test_a_vehicles_own_traffic_is_checked_against_the_pool_too(tmp_path):
    text = BASE + "[vehicles.traffic]\npayload_bytes = 3000\nmcs = 4\n"
    with pytest.raises(ScenarioError, match=r"vehicles\[1\]\.traffic\.payload_bytes.*MCS 4"):
        load(write(tmp_path, text))


def test_ten_thousand_vehicles_are_refused(tmp_path):
    vehicles = "".join(f"[[vehicles]]\nid = {i}\nposition_m = [{i % 1000}.0, {i // 1000}.0, 1.5]\n" for i in range(10_000))
    with pytest.raises(ScenarioError, match=r"vehicles: needs 2\.\.1024 vehicles, got 10000"):
        load(write(tmp_path, 'name = "many"\n' + vehicles))
