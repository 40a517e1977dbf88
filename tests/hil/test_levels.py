"""Issue 11: the same scenario at both levels of detail. scenarios/levels_highway.toml (12 vehicles on a
two-way highway, EVA fading, 0.1 ppm oscillators, 190 B every 10 ms through sensing-based SPS) runs as
the IQ testbed (13 processes, waveforms through the emulator) and as the system level (one process, the
PHY abstraction); both see the same scene (path loss, shadowing and fading realisations). The
abstraction must give the IQ level's PRR per 50 m bin within 0.05 and its losses by cause within 20 %
(or 10 counts)."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

SCENARIO = Path(__file__).resolve().parents[2] / "scenarios" / "levels_highway.toml"
MIN_BIN_ATTEMPTS = 200  # a bin with fewer judgements says little either way


def run(level: str, out: Path) -> dict:
    result = subprocess.run([sys.executable, "-m", "hil.cli", "run", str(SCENARIO), "--out", str(out),
                             "--set", f'radio.phy="{level}"'], capture_output=True, text=True, timeout=900)
    assert result.returncode == 0, result.stdout + result.stderr
    return json.loads((out / "metrics.json").read_text())


@pytest.mark.processes
def test_system_level_reproduces_the_iq_level(tmp_path):
    iq = run("iq", tmp_path / "iq")
    abstract = run("abstract", tmp_path / "abstract")
    assert iq["attempts"] == abstract["attempts"] > 10_000
    bins = {b["from_m"]: b for b in abstract["prr_by_distance"]}
    compared = 0
    for b in iq["prr_by_distance"]:
        if b["attempts"] < MIN_BIN_ATTEMPTS:
            continue
        other = bins[b["from_m"]]
        assert abs(other["prr"] - b["prr"]) <= 0.05, (b, other)
        compared += 1
    assert compared >= 8
    for cause, n in iq["losses"].items():
        m = abstract["losses"][cause]
        assert abs(m - n) <= max(0.2 * n, 10), (cause, n, m)
