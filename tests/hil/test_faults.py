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
from radio.iq import IqHeader, encode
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


# ---------------------------------------------------------------------------------------------------
# The launcher: signals, its children's lifetime, the metrics of a broken run
# ---------------------------------------------------------------------------------------------------

import os  # noqa: E402
import signal  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

HIL = [sys.executable, "-m", "hil.cli"]


def two_vehicles(tmp_path, duration=100_000, timeout_s=60.0, traffic=True):
    """Vehicles 1 and 2, 50 m apart (a link that loses nothing), 300 B every 10 ms each, or silent."""
    on = "" if traffic else "enabled = false\n"
    body = "".join(f"[[vehicles]]\nid = {v}\nposition_m = [{x}, 0.0, 1.5]\n[vehicles.traffic]\n{on}period_ms = 10\n"
                   f"offset_ms = {off}\nsubchannel = -1\npayload_bytes = 300\nmcs = 10\n"
                   for v, x, off in ((1, 0, 0), (2, 50, 5)))
    path = tmp_path / "scenario.toml"
    path.write_text(f'name = "t"\n[run]\nduration_ms = {duration}\npeer_timeout_s = {timeout_s}\n[channel]\n'
                    f'shadowing = false\nfading = "none"\n{body}')
    return path


def mine(out: Path) -> list[int]:
    """Pids of the processes whose command line names this run directory (the launcher's children)."""
    pids = subprocess.run(["pgrep", "-f", str(out)], capture_output=True, text=True).stdout.split()
    return [int(p) for p in pids if int(p) != os.getpid()]


@pytest.fixture
def launched():
    """Launchers started by a test; whatever the test's outcome, their process groups are killed."""
    procs = []
    yield procs
    for proc in procs:
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        proc.communicate()


def start_run(path, out, launched):
    proc = subprocess.Popen([*HIL, "run", str(path), "--out", str(out)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    launched.append(proc)
    log = out / "vehicle-2.csv"
    deadline = time.monotonic() + 180
    while time.monotonic() < deadline and not (log.exists() and log.stat().st_size > 2000):
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.2)
    return proc


def wait_gone(out: Path, seconds: float = 30.0) -> list[int]:
    deadline = time.monotonic() + seconds
    while mine(out) and time.monotonic() < deadline:
        time.sleep(0.2)
    return mine(out)


def test_a_second_signal_pending_with_the_first_does_not_cut_the_results_off():
    # SIGTERM and an impatient Ctrl-C both pending when the interpreter next looks (a compiled kernel
    # was running): the first interrupts the run, the second must not interrupt its except/finally
    # (where the results are written); it only hurries the stop. Seen as a 1-in-10 failure of the
    # SIGTERM + SIGINT test of the system level on the loaded 2-core machine.
    from hil.launcher import RunSignals, Terminated

    import threading

    both = {signal.SIGTERM, signal.SIGINT}
    written = False
    with RunSignals() as signals:
        # Blocked in this thread and sent to it (not to the process: another thread of pytest's, e.g. one
        # an earlier test left, would take a process signal at once), both stay pending until unblocked.
        signal.pthread_sigmask(signal.SIG_BLOCK, both)
        signal.pthread_kill(threading.get_ident(), signal.SIGTERM)
        signal.pthread_kill(threading.get_ident(), signal.SIGINT)
        try:
            signal.pthread_sigmask(signal.SIG_UNBLOCK, both)  # both are delivered at the next bytecodes
            time.sleep(5)
        except (Terminated, KeyboardInterrupt):
            sum(range(100_000))  # the results being written: many bytecodes, any pending signal runs here
            written = True
    assert written and signals.hurry.is_set()


def strict_json(path: Path):
    def refuse(constant):
        raise ValueError(f"{path.name} holds the non-JSON constant {constant}")

    return json.loads(path.read_text(), parse_constant=refuse)


@pytest.mark.processes
def test_sigterm_stops_the_launcher_like_ctrl_c_and_a_second_signal_only_hurries_it(tmp_path, launched):
    # Before: SIGTERM killed the launcher outright (no metrics.json, vehicles left running), and a
    # second Ctrl-C while it stopped raised KeyboardInterrupt in its clean-up (a traceback, no metrics).
    out = tmp_path / "run"
    proc = start_run(two_vehicles(tmp_path), out, launched)
    proc.send_signal(signal.SIGTERM)  # the launcher alone, as a service manager or `kill` does
    time.sleep(0.1)
    try:
        proc.send_signal(signal.SIGINT)  # ... and an impatient Ctrl-C while it stops
    except ProcessLookupError:
        pass
    out_text, err = proc.communicate(timeout=120)
    assert proc.returncode == 143, out_text + err
    assert "terminated" in out_text and "Traceback" not in err
    metrics = strict_json(out / "metrics.json")
    assert not metrics["complete"] and metrics["transmissions"] > 0 and metrics["prr"] == 1.0
    assert wait_gone(out) == []


@pytest.mark.processes
def test_sigkill_of_the_launcher_leaves_no_orphans(tmp_path, launched):
    # Before: the vehicles ran on until their peer timeout (60 s here). Now the kernel tells each child
    # its parent died (PR_SET_PDEATHSIG) and it stops in an orderly way, writing its results.
    out = tmp_path / "run"
    proc = start_run(two_vehicles(tmp_path, timeout_s=60.0), out, launched)
    children = set(mine(out)) - {proc.pid}
    assert len(children) == 3  # the emulator and two vehicles
    proc.kill()
    proc.communicate(timeout=30)
    assert wait_gone(out, 20.0) == []
    assert strict_json(out / "emulator.json")["status"] == "interrupted"


@pytest.mark.processes
def test_kill_9_of_a_vehicle_invents_no_losses_and_metrics_are_json(tmp_path, launched):
    # Vehicle 2's log is flushed in batches: judged up to the emulator's count, the receptions it had
    # not flushed were counted as channel losses (PRR 0.998 for a link that loses nothing).
    out = tmp_path / "run"
    proc = start_run(two_vehicles(tmp_path), out, launched)
    victim = [p for p in mine(out) if "--id 2 " in Path(f"/proc/{p}/cmdline").read_text().replace("\0", " ")]
    os.kill(victim[0], signal.SIGKILL)
    proc.communicate(timeout=120)
    metrics = strict_json(out / "metrics.json")
    assert metrics["transmissions"] > 0 and metrics["attempts"] > 0
    assert metrics["losses"] == {"half_duplex": 0, "collision": 0, "channel": 0}
    assert metrics["prr"] == 1.0
    assert wait_gone(out) == []


@pytest.mark.processes
def test_metrics_of_a_run_with_no_traffic_are_standard_json(tmp_path):
    out = tmp_path / "run"
    result = subprocess.run([*HIL, "run", str(two_vehicles(tmp_path, duration=50, traffic=False)), "--out", str(out)],
                            capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    metrics = strict_json(out / "metrics.json")  # bare NaN before: no JSON parser reads it
    assert metrics["attempts"] == 0 and metrics["prr"] is None


def test_hil_run_refuses_more_processes_than_the_machine_can_hold(tmp_path, monkeypatch, capsys):
    from hil import cli, launcher

    monkeypatch.setattr(launcher, "available_memory_mb", lambda: 4 * 1024.0)  # a 4 GB machine
    vehicles = "".join(f"[[vehicles]]\nid = {i}\nposition_m = [{10 * i}.0, 0.0, 1.5]\n" for i in range(40))
    path = tmp_path / "many.toml"
    path.write_text('name = "many"\n' + vehicles)
    assert cli.main(["run", str(path), "--out", str(tmp_path / "run")]) == 2
    err = capsys.readouterr().err
    assert "40 vehicles make 41 processes" in err and "--yes" in err
    assert not (tmp_path / "run").exists()  # nothing was started
    assert launcher.memory_shortfall(load(two_vehicles(tmp_path))) is None


def test_a_signal_inside_a_kernels_call_back_is_a_stop_not_a_crash():
    # numba boxes a kernel's returned arrays through a Python call back; a signal handled there reaches
    # the caller as a SystemError whose cause is the handler's exception (seen on a loaded machine:
    # SIGTERM reported as a crash). signal_behind finds it, through causes and contexts.
    from hil.launcher import Terminated
    from hil.lifetime import signal_behind

    def wrapped(stop):
        try:
            try:
                raise stop
            except BaseException as inner:
                raise SystemError("returned a result with an exception set") from inner
        except SystemError as outer:
            return outer

    assert isinstance(signal_behind(wrapped(Terminated()), (KeyboardInterrupt, Terminated)), Terminated)
    assert isinstance(signal_behind(wrapped(KeyboardInterrupt()), (KeyboardInterrupt,)), KeyboardInterrupt)
    assert signal_behind(wrapped(ValueError("bad")), (KeyboardInterrupt, Terminated)) is None
    assert signal_behind(SystemError("plain"), (KeyboardInterrupt,)) is None
