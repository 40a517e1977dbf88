"""Throughput of the PHY abstraction: effective SINR and BLER lookup for many receptions at once.

Run: python benchmarks/bench_abstraction.py [--receptions 5000] [--repeats 20]

Each reception: a 24-PRB PSSCH (paper subchannel) with one SINR per RB (the system level's view) and
its 2-PRB PSCCH, the MCS drawn from the scenarios' (7, 9, 10 and format-1 21). Rows: the batched calls
the system level makes per subframe (pssch_effective_sinr_db + pssch_bler + the PSCCH's pair), and
per RB and data symbol (9 x 24 SINRs). Baseline, measured in the same run: the same receptions one
call each (a Python loop of scalar calls), as a per-link implementation would make them.
"""
from __future__ import annotations

import argparse

import numpy as np

from _timing import median_us  # noqa: E402
from radio.abstraction import pscch_bler, pscch_effective_sinr_db, pssch_bler, pssch_effective_sinr_db

FORMATS = [(7, 0, 2), (9, 0, 2), (10, 0, 2), (21, 1, 6)]  # (MCS, format, bits per symbol)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--receptions", type=int, default=5000)
    parser.add_argument("--repeats", type=int, default=20)
    args = parser.parse_args()
    n = args.receptions
    rng = np.random.default_rng(1)
    pick = rng.integers(0, len(FORMATS), n)
    mcs = np.array([FORMATS[i][0] for i in pick])
    fmt = np.array([FORMATS[i][1] for i in pick])
    q = np.array([FORMATS[i][2] for i in pick])
    mean_db = rng.uniform(-5, 25, n)
    sinr_rb = 10 ** ((mean_db[:, None] + rng.normal(0, 5, (n, 24))) / 10)
    sinr_pscch = 10 ** ((mean_db[:, None] + rng.normal(0, 5, (n, 2))) / 10)
    sinr_sym = 10 ** ((mean_db[:, None, None] + rng.normal(0, 5, (n, 9, 24))) / 10)
    n_re = max(1, n // 5)  # per subcarrier: 9 x 288 SINRs a reception, a fifth of the receptions
    sinr_re = 10 ** ((mean_db[:n_re, None, None] + rng.normal(0, 5, (n_re, 9, 288))) / 10)

    def batched(_k, sinr=sinr_rb, per_symbol=False):
        m = sinr.shape[0]
        eff = np.empty(m)
        for bits in (2, 6):  # one call per modulation present
            sel = q[:m] == bits
            eff[sel] = pssch_effective_sinr_db(sinr[sel], bits, per_symbol)
        ok_sci = 1 - pscch_bler(pscch_effective_sinr_db(sinr_pscch[:m]))
        return ok_sci * (1 - pssch_bler(mcs[:m], 24, fmt[:m], eff))

    def one_by_one(_k):
        out = np.empty(n)
        for i in range(n):
            eff = pssch_effective_sinr_db(sinr_rb[i], int(q[i]))
            ok_sci = 1 - pscch_bler(pscch_effective_sinr_db(sinr_pscch[i]))
            out[i] = ok_sci * (1 - pssch_bler(int(mcs[i]), 24, int(fmt[i]), eff))
        return out

    assert np.allclose(batched(0), one_by_one(0))
    rows = [
        ("batched, one SINR per RB", n, median_us(batched, args.repeats)),
        ("batched, per RB and data symbol", n, median_us(lambda k: batched(k, sinr_sym, True), args.repeats)),
        ("batched, per subcarrier and symbol", n_re, median_us(lambda k: batched(k, sinr_re, True), args.repeats)),
        ("baseline: one call per reception", n, median_us(one_by_one, max(3, args.repeats // 10))),
    ]
    print(f"24-PRB PSSCH + PSCCH receptions, median of {args.repeats} repeats")
    print(f"{'':36} {'receptions':>10} {'ms per call':>12} {'receptions/s':>14}")
    for name, m, us in rows:
        print(f"{name:36} {m:10d} {us / 1e3:12.2f} {m / (us * 1e-6):14.3e}")
    print(f"speed-up of the batched call (one SINR per RB) over the baseline: {rows[3][2] / rows[0][2]:.0f}x")


if __name__ == "__main__":
    main()
