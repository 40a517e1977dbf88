"""The Mode 4 MAC over the real testbed: twelve vehicles within 90 m, 190-byte packets every 100 ms
scheduled by sensing-based SPS, against the same vehicles picking resources at random."""
import pytest
from conftest import hil_run

pytestmark = pytest.mark.processes


def scenario(path, sensing: bool):
    lines = ['name = "sps"', "[run]", "duration_ms = 3000", "seed = 5", "peer_timeout_s = 30.0", "[channel]",
             "shadowing = false", 'fading = "none"', "[traffic]", "period_ms = 100", "payload_bytes = 190", "mcs = 7",
             'scheduler = "mac"', "[mac]", "rri_ms = 100", "t2 = 100", f"sensing = {'true' if sensing else 'false'}"]
    for i in range(12):
        lines += ["[[vehicles]]", f"id = {i + 1}", f"position_m = [{8.0 * i}, 0.0, 1.5]"]
    path.write_text("\n".join(lines) + "\n")
    return path


def test_sensing_cuts_collisions_against_random_selection(tmp_path):
    losses = {}
    for sensing in (True, False):
        out = tmp_path / f"sensing-{sensing}"
        result, metrics = hil_run(scenario(tmp_path / f"{sensing}.toml", sensing), out)
        assert result.returncode == 0, result.stdout + result.stderr
        assert metrics["transmissions"] >= 12 * 29  # every packet found a resource
        losses[sensing] = metrics["losses"]
    # Random selection over 2 subchannels x 100 subframes collides ~5 % of the time per packet and
    # keeps doing so; sensing avoids others' reservations once it has heard them (the first selections,
    # with nothing sensed yet, still collide until their counters run out).
    assert losses[True]["collision"] < 0.6 * losses[False]["collision"]
