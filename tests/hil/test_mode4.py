"""The Mode 4 MAC over the real testbed: twelve vehicles within 90 m, 190-byte packets every 100 ms
scheduled by sensing-based SPS, against the same vehicles picking resources at random."""
import pytest
from conftest import hil_run


def scenario(path, sensing: bool):
    lines = ['name = "sps"', "[run]", "duration_ms = 3000", "seed = 5", "peer_timeout_s = 30.0", "[channel]",
             "shadowing = false", 'fading = "none"', "[traffic]", "period_ms = 100", "payload_bytes = 190", "mcs = 7",
             'scheduler = "mac"', "[mac]", "rri_ms = 100", "t2 = 100", f"sensing = {'true' if sensing else 'false'}"]
    for i in range(12):
        lines += ["[[vehicles]]", f"id = {i + 1}", f"position_m = [{8.0 * i}, 0.0, 1.5]"]
    path.write_text("\n".join(lines) + "\n")
    return path


SETTLED_MS = 1600  # every first reservation (counter <= 15, 100 ms apart) has been reselected by then


def losses_from(run_dir, scenario_path, start_ms):
    """metrics.json's losses, judging only the transmissions from start_ms on (the logs filtered)."""
    import csv

    from hil.results import compute_metrics
    from hil.scenario import load
    from node.process import LOG_FIELDS

    settled = run_dir.parent / f"{run_dir.name}-from-{start_ms}"
    settled.mkdir()
    for log in run_dir.glob("vehicle-*.csv"):
        with log.open(newline="") as handle:
            rows = [r for r in csv.DictReader(handle) if int(r["subframe"]) >= start_ms]
        with (settled / log.name).open("w", newline="") as handle:
            writer = csv.DictWriter(handle, fieldnames=LOG_FIELDS)
            writer.writeheader()
            writer.writerows(rows)
    return compute_metrics(load(scenario_path), settled)["losses"]


@pytest.mark.processes
def test_sensing_cuts_collisions_against_random_selection(tmp_path):
    losses, settled = {}, {}
    for sensing in (True, False):
        out = tmp_path / f"sensing-{sensing}"
        path = scenario(tmp_path / f"{sensing}.toml", sensing)
        result, metrics = hil_run(path, out)
        assert result.returncode == 0, result.stdout + result.stderr
        assert metrics["transmissions"] >= 12 * 29  # every packet found a resource
        losses[sensing] = metrics["losses"]
        settled[sensing] = losses_from(out, path, SETTLED_MS)
    # Random selection over 2 subchannels x 100 subframes collides ~5 % of the time per packet and
    # keeps doing so. Sensing cannot avoid the first selections, made before anyone was heard: two
    # vehicles that pick the same resource then keep colliding until a counter (5-15) runs out, which
    # alone decides a 3 s total (seed 5: one pair, 6 periods before issue 10's idle sensing, 14 after).
    # Once every first reservation has been reselected, sensing avoids what it has heard.
    assert losses[False]["collision"] > 100
    assert settled[True]["collision"] < 0.3 * settled[False]["collision"]


def test_a_collision_on_any_subchannel_of_an_allocation_is_a_collision(tmp_path):
    """Vehicle 1 sends on subchannels 0-1 (L_subCH = 2), vehicle 2 on subchannel 1 alone, in the same
    subframe; vehicle 3 decodes neither. The allocations overlap in subchannel 1: both losses at 3
    are collisions (comparing first subchannels only, 0 against 1, called them channel losses)."""
    import csv

    from hil.results import compute_metrics
    from hil.scenario import load
    from node.process import LOG_FIELDS

    scenario = load({"run": {"duration_ms": 10}, "channel": {"shadowing": False},
                     "vehicles": [{"id": 1}, {"id": 2, "position_m": [10.0, 0.0, 1.5]},
                                  {"id": 3, "position_m": [20.0, 0.0, 1.5]}]})
    rows = {1: [dict(subframe=5, event="tx", seq=0, subchannel=0, n_subchannels=2, created_subframe=5)],
            2: [dict(subframe=5, event="tx", seq=0, subchannel=1, n_subchannels=1, created_subframe=5)],
            3: []}
    for vehicle, events in rows.items():
        with (tmp_path / f"vehicle-{vehicle}.csv").open("w", newline="") as handle:
            log = csv.DictWriter(handle, fieldnames=LOG_FIELDS)
            log.writeheader()
            log.writerows(events + [dict(subframe=10, event="end")])
    metrics = compute_metrics(scenario, tmp_path)
    # each transmission is judged at 2 receivers: 1 and 2 are each on air (half duplex), 3 hears a collision
    assert metrics["losses"] == {"half_duplex": 2, "collision": 2, "channel": 0}
    assert metrics["occupancy"]["subchannel_utilisation"] == 3 / (10 * 2)
