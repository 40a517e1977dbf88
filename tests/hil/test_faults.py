"""Faults and bad input (issue 10, part 3): what a transmitter may put on air, what the processes write
when they fail, the launcher's signals and its children's lifetime, the scenario loader's errors."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from hil.emulator import EmulatorCore, positions_at
from hil.scenario import load
from radio.channel.link import PEAK_MARGIN_DB, transmitted_samples
from radio.iq import IDLE, EmulatorFrontEnd, IqHeader, encode
from radio.numerology import NUMEROLOGY_20MHZ
from radio.sidelink.pool import PAPER_POOL
from radio.sidelink.receiver import SidelinkReceiver
from radio.sidelink.transmitter import SidelinkTransmitter, make_transmission

N = NUMEROLOGY_20MHZ.samples_per_subframe
ACTIVE = transmitted_samples(NUMEROLOGY_20MHZ)


def scenario(n=3, **channel):
    vehicles = [{"id": i + 1, "position_m": [50.0 * i, 0.0, 1.5]} for i in range(n)]
    return load({"run": {"duration_ms": 10, "seed": 3}, "channel": {"shadowing": False, **channel},
                 "vehicles": vehicles})


@pytest.fixture(scope="module")
def subframe():
    tx = SidelinkTransmitter(NUMEROLOGY_20MHZ, PAPER_POOL)
    block = make_transmission(PAPER_POOL, bytes(range(100)), 1, mcs=10)
    return tx.transmit([block], 0), block.transport_block


def quiet_with_huge_guard():
    """A 'quiet allocation': tiny samples before the guard symbol, 1e30 in it (finite, float32-valid)."""
    x = np.full(N, 1e-20 + 0j, np.complex64)
    x[ACTIVE:] = 1e30
    return x


@pytest.mark.parametrize("fading", ["none", "eva"])
def test_a_transmitter_cannot_put_overflowing_samples_on_air(subframe, fading):
    # Before the fix the emulator scaled the guard symbol to 1e30 * 4.5e4 and handed inf/NaN to the
    # other receivers; now the subframe is muted (the sender is half duplex, radiates nothing), the
    # reason is kept for the process to count, and a real transmission on air at the same time still
    # decodes at the third vehicle.
    s = scenario(3, fading=fading)
    core = EmulatorCore(s)
    x, block = subframe
    out = core.step(0, {1: (quiet_with_huge_guard(), 23.0), 2: (x, 23.0)}, positions_at(s.vehicles, 0))
    assert out[1].half_duplex and out[2].half_duplex
    rx = out[3].samples
    assert rx is not None and np.isfinite(rx.view(np.float32)).all()
    assert [r[:2] for r in core.last_rejected] == [(1, "on_air:peak")]
    decoded = SidelinkReceiver(NUMEROLOGY_20MHZ, PAPER_POOL).receive(rx, 0).decoded
    assert any(d.transport_block is not None and np.array_equal(d.transport_block, block) for d in decoded)


@pytest.mark.parametrize("fading", ["none", "eva"])
def test_samples_near_float32_max_are_brought_to_power_not_overflowed(fading):
    # A waveform at an absurd digital level: its power is what tx_power_dbm says, so it goes on air at
    # 23 dBm like the same waveform at a sane level; before the fix the float32 delay filter and
    # fading overflowed (inf, then NaN at the receiver).
    s = scenario(2, fading=fading)
    sane = np.full(N, 1 + 1j, np.complex64)
    loud = np.full(N, 3.3e38 + 3.3e38j, np.complex64)
    core = EmulatorCore(s)
    rx = core.step(0, {1: (loud, 23.0)}, positions_at(s.vehicles, 0))[2].samples
    assert np.isfinite(rx.view(np.float32)).all() and core.last_rejected == []
    reference = EmulatorCore(s).step(0, {1: (sane, 23.0)}, positions_at(s.vehicles, 0))[2].samples
    np.testing.assert_allclose(rx, reference, rtol=0, atol=1e-4 * np.abs(reference).max())


def test_a_real_subframe_is_inside_the_peak_bound(subframe):
    # The bound must not touch a real waveform: a 64QAM sidelink subframe's highest sample is ~11 dB
    # above its mean, far inside PEAK_MARGIN_DB.
    x, _ = subframe
    active = np.abs(x[:ACTIVE].astype(np.complex128)) ** 2
    papr_db = 10 * math.log10(active.max() / active.mean())
    assert 5 < papr_db < PEAK_MARGIN_DB - 10


def test_native_encode_refuses_what_decode_refuses():
    x = np.ones(N, np.complex64)
    x[7] = np.inf
    with pytest.raises(ValueError, match="NaN or inf"):
        encode(IqHeader(node=1, subframe=0), x)
    x[7] = np.nan
    with pytest.raises(ValueError, match="NaN or inf"):
        encode(IqHeader(node=1, subframe=0), x)


def test_an_unexpected_exception_in_the_emulator_is_reported_as_a_crash(tmp_path, monkeypatch):
    """emulator.json said completed / exit 0 when the process died of an exception nobody expected."""
    from hil import emulator
    from hil.launcher import free_tcp_address

    def broken(self):
        raise RuntimeError("injected fault")

    monkeypatch.setattr(emulator.EmulatorCore, "prepare", broken)
    code = emulator.run_emulator(scenario(2), free_tcp_address(), tmp_path)
    result = json.loads((tmp_path / "emulator.json").read_text())
    assert code == emulator.EXIT_CRASHED == result["exit_code"] == 1
    assert result["status"] == "crashed" and "RuntimeError" in result["message"]
