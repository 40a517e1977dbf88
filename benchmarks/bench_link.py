"""Per-link delay, CFO and shadowing cost per 1 ms subframe (30,720 samples at 30.72 Msps; 32 vehicles).

Run: python benchmarks/bench_link.py [--repeats N]

Baselines, measured in the same run:
- fractional delay: (a) the FFT phase-ramp delay of the subframe (what a scipy.signal.resample-style
  delay does; circular, so it is not even the same operation at the edges), (b) np.convolve of the
  same 32 windowed-sinc taps in complex128;
- CFO: exp(j 2 pi f (start + n) / fs) evaluated per sample in float64, times x, cast to complex64;
- one emulator link (LinkPath.add_to: delay, CFO, gain and the sum in one pass): the same done by
  DelayLine.apply, then apply_cfo, then acc += gain * y, the functions it fuses;
- shadowing: the same AR(1) update written as a Python loop over the 496 links (one math.exp and one
  Generator.standard_normal call per link), the way simulators usually write it.
"""
from __future__ import annotations

import argparse
import math

import numpy as np

from radio.channel.link import DelayLine, LinkPath, apply_cfo, fractional_delay, fractional_delay_taps
from radio.channel.shadowing import ShadowingField, all_pairs
from _timing import median_us  # noqa: E402

FS_HZ = 30.72e6
SUBFRAME = 30720
N_VEHICLES = 32


def _fft_delay(x: np.ndarray, delay: float) -> np.ndarray:
    f = np.fft.fftfreq(x.size)
    return np.fft.ifft(np.fft.fft(x) * np.exp(-2j * np.pi * f * delay)).astype(np.complex64)


def _convolve_delay(x: np.ndarray, delay: float) -> np.ndarray:
    i = math.floor(delay)
    h = fractional_delay_taps(delay - i)
    y = np.convolve(x.astype(np.complex128), h)  # y[n] has delay 15 + mu
    shift = i - 15
    out = np.zeros(x.size, np.complex128)
    if shift >= 0:
        out[shift:] = y[:x.size - shift]
    else:
        out[:] = y[-shift:-shift + x.size]
    return out.astype(np.complex64)


def _naive_cfo(x: np.ndarray, f_cfo: float, start: int) -> np.ndarray:
    n = start + np.arange(x.size)
    return (x * np.exp(2j * np.pi * f_cfo * n / FS_HZ)).astype(np.complex64)


class _LoopShadowing:
    """The textbook per-link loop: dict state, one exp and one normal draw per link."""

    def __init__(self, std_db: float, dcorr_m: float, seed: int) -> None:
        self.std = std_db
        self.dcorr = dcorr_m
        self.rng = np.random.default_rng(seed)
        self.state: dict[tuple[int, int], tuple[float, np.ndarray, np.ndarray]] = {}

    def update(self, pos: np.ndarray) -> list[float]:
        out = []
        n = pos.shape[0]
        for i in range(n):
            for j in range(i + 1, n):
                prev = self.state.get((i, j))
                if prev is None:
                    s = self.std * self.rng.standard_normal()
                else:
                    s_old, pa, pb = prev
                    d = math.dist(pos[i], pa) + math.dist(pos[j], pb)
                    rho = math.exp(-d / self.dcorr)
                    s = rho * s_old + math.sqrt(1 - rho * rho) * self.std * self.rng.standard_normal()
                self.state[(i, j)] = (s, pos[i].copy(), pos[j].copy())
                out.append(s)
        return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=300, help="timed subframes per case")
    parser.add_argument("--naive-repeats", type=int, default=30, help="timed subframes per naive baseline")
    args = parser.parse_args()

    rng = np.random.default_rng(0)
    x = ((rng.standard_normal(SUBFRAME) + 1j * rng.standard_normal(SUBFRAME)) / np.sqrt(2)).astype(np.complex64)

    print(f"subframe = {SUBFRAME} samples at {FS_HZ / 1e6:.2f} Msps, {N_VEHICLES} vehicles "
          f"({N_VEHICLES * (N_VEHICLES - 1) // 2} links); median of {args.repeats} subframes")
    print(f"{'case':<34}{'us/subframe':>12}{'Msample/s':>11}{'baseline':>26}{'base us':>10}{'speed-up':>10}")

    def row(case, fast, base_name, base, samples=SUBFRAME):
        rate = f"{samples / fast:>11.1f}" if samples else f"{'-':>11}"
        print(f"{case:<34}{fast:>12.1f}{rate}{base_name:>26}{base:>10.0f}{base / fast:>9.1f}x")

    delay = 51.77  # 530 m
    fast = median_us(lambda k: fractional_delay(x, delay + 1e-3 * k), args.repeats)
    fft = median_us(lambda k: _fft_delay(x, delay + 1e-3 * k), args.naive_repeats)
    conv = median_us(lambda k: _convolve_delay(x, delay + 1e-3 * k), args.naive_repeats)
    row("fractional_delay (32 taps)", fast, "FFT phase ramp", fft)
    row("", fast, "np.convolve complex128", conv)
    line = DelayLine(max_delay_samples=1024)
    fast_line = median_us(lambda k: line.apply(x, delay, k * SUBFRAME), args.repeats)
    row("DelayLine.apply (with history)", fast_line, "FFT phase ramp", fft)
    fast_int = median_us(lambda k: fractional_delay(x, 52.0), args.repeats)
    row("fractional_delay, integer delay", fast_int, "FFT phase ramp", fft)

    start0 = 36_000_000 * SUBFRAME  # 10 hours into a run
    fast = median_us(lambda k: apply_cfo(x, 1180.0, FS_HZ, start0 + k * SUBFRAME), args.repeats)
    naive = median_us(lambda k: _naive_cfo(x, 1180.0, start0 + k * SUBFRAME), args.naive_repeats)
    row("apply_cfo", fast, "per-sample float64 exp", naive)

    acc = np.zeros(SUBFRAME, np.complex64)
    path = LinkPath(1180.0, FS_HZ)
    fused = median_us(lambda k: path.add_to(acc, x, delay, start0 + k * SUBFRAME, 0.5), args.repeats)
    line = DelayLine(max_delay_samples=1024)

    def composed(k):
        start = start0 + k * SUBFRAME
        acc[:] += np.float32(0.5) * apply_cfo(line.apply(x, delay, start), 1180.0, FS_HZ, start)

    apart = median_us(composed, args.repeats)
    row("LinkPath.add_to (one link)", fused, "DelayLine+apply_cfo+add", apart)

    pos0 = rng.uniform(0.0, 2000.0, (N_VEHICLES, 3))
    vel = rng.uniform(20.0, 35.0, (N_VEHICLES, 1)) * np.array([[1.0, 0.0, 0.0]])
    field = ShadowingField(3.0, 25.0, 1)
    fast = median_us(lambda k: field.update(pos0 + vel * (k * 1e-3)), args.repeats)
    matrix = median_us(lambda k: field.matrix_db(pos0 + vel * (k * 1e-3)), args.repeats)
    loop = _LoopShadowing(3.0, 25.0, 1)
    naive = median_us(lambda k: loop.update(pos0 + vel * (k * 1e-3)), args.naive_repeats)
    n_links = len(all_pairs(N_VEHICLES))
    row(f"ShadowingField.update ({n_links} links)", fast, "Python loop over links", naive, 0)
    row("ShadowingField.matrix_db (32x32)", matrix, "Python loop over links", naive, 0)


if __name__ == "__main__":
    main()
