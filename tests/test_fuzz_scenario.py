"""Fuzzing the scenario loader (issue 10, part 3): whatever the file, the document or the `--set`
override, `load` returns a Scenario every process can run or raises ScenarioError naming a key; never
another exception (a traceback). Deterministic (derandomize) and bounded (fixed max_examples)."""
from __future__ import annotations

import tomllib
from pathlib import Path

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hil.scenario import MAX_COORDINATE_M, MAX_VEHICLES, Scenario, ScenarioError, load

FUZZ = settings(max_examples=250, derandomize=True, deadline=None, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])

BASE = {"name": "f", "run": {"duration_ms": 10}, "vehicles": [{"id": 1}, {"id": 2, "position_m": [50.0, 0.0, 1.5]}]}
SECTIONS = {"run": ("duration_ms", "seed", "mode", "peer_timeout_s", "wait"),
            "radio": ("bandwidth_mhz", "n_subchannels", "subchannel_size_rb", "tx_power_dbm"),
            "channel": ("path_loss", "fading", "k_factor_db"),
            "traffic": ("period_ms", "payload_bytes", "mcs", "subchannel", "transmission_format", "scheduler"),
            "world": ("kind", "length_m", "interface")}
scalars = st.one_of(st.booleans(), st.integers(-2**64, 2**64), st.floats(allow_nan=True), st.text(max_size=12))
values = st.recursive(scalars, lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner,
                                                                                               max_size=3), max_leaves=6)


def assert_runnable(scenario: Scenario) -> None:
    """What the processes later rely on, true of every scenario the loader accepts."""
    assert 2 <= len(scenario.vehicles) <= MAX_VEHICLES and scenario.run.seed >= 0
    assert 0 < scenario.run.peer_timeout_s <= 3600
    assert "/" not in scenario.name and not scenario.name.startswith(".")
    for v in scenario.vehicles:
        assert all(abs(p) <= MAX_COORDINATE_M for p in v.position_m)
    pool = scenario.radio.pool()
    for v in scenario.vehicles:
        assert scenario.traffic_of(v).subchannel < pool.n_subchannels


@st.composite
def documents(draw):
    doc = {"name": "f", "run": {"duration_ms": 10}, "vehicles": [{"id": 1}, {"id": 2}]}
    for _ in range(draw(st.integers(1, 4))):
        where = draw(st.sampled_from(sorted(SECTIONS) + ["vehicles", "name", "top"]))
        if where == "name":
            doc["name"] = draw(values)
        elif where == "top":
            doc[draw(st.text(max_size=6))] = draw(values)
        elif where == "vehicles":
            vehicle = draw(st.sampled_from(doc["vehicles"])) if isinstance(doc["vehicles"], list) else {}
            key = draw(st.sampled_from(("id", "position_m", "velocity_mps", "cfo_ppm", "traffic")))
            if isinstance(vehicle, dict):
                vehicle[key] = draw(values)
        else:
            section = doc.setdefault(where, {})
            if isinstance(section, dict):
                section[draw(st.sampled_from(SECTIONS[where]))] = draw(values)
    return doc


@FUZZ
@given(documents())
def test_any_document_is_a_runnable_scenario_or_a_scenario_error(doc):
    try:
        scenario = load(doc)
    except ScenarioError as error:
        assert str(error)  # names the key
        return
    assert_runnable(scenario)


@FUZZ
@given(st.text(max_size=30), st.text(max_size=12))
def test_any_override_is_applied_or_a_scenario_error(key, value):
    try:
        scenario = load({**BASE, "vehicles": [dict(v) for v in BASE["vehicles"]]}, [f"{key}={value}"])
    except ScenarioError:
        return
    assert_runnable(scenario)


@FUZZ
@given(st.binary(max_size=200) | st.text(max_size=200).map(str.encode))
def test_any_file_is_a_scenario_or_a_scenario_error(tmp_path_factory, data):
    path = Path(tmp_path_factory.mktemp("fuzz")) / "s.toml"
    path.write_bytes(data)
    try:
        scenario = load(path)
    except ScenarioError:
        return
    assert_runnable(scenario)
    assert tomllib.loads(data.decode()) is not None
