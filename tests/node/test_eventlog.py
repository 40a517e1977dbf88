"""The vehicle log's compiled row formatting against what csv.DictWriter writes for the same rows."""
from __future__ import annotations

import csv
import io

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from types import SimpleNamespace

from node.eventlog import LOG_FIELDS, log_line, reception_rows, rsrp_texts, tx_row, tx_rows


def dict_writer(rows) -> str:
    out = io.StringIO()
    csv.DictWriter(out, fieldnames=LOG_FIELDS).writerows(rows)
    return out.getvalue()


def test_rsrp_text_is_the_nearest_tenth():
    dbm = [-95.25, -95.35, -0.04, -0.06, 0.0, 12.349, -np.inf, -120.0, 49.96]
    assert rsrp_texts(dbm) == ["-95.2", "-95.4", "0.0", "-0.1", "0.0", "12.3", "-inf", "-120.0", "50.0"]
    assert rsrp_texts([]) == []
    # Beyond any receiver's range (a careless caller), Python's own format, not a wrapped integer.
    assert rsrp_texts([1e300, -1e20, np.nan, 60.04]) == [f"{1e300:.1f}", f"{-1e20:.1f}", "nan", "60.0"]


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 10**9), st.data())
def test_reception_rows_are_the_bytes_dict_writer_writes(k, data):
    n_tx = data.draw(st.integers(1, 4))
    ints = st.integers(0, 2**40)
    sender, seq, sub, created, n_sub = (np.array(data.draw(st.lists(ints, min_size=n_tx, max_size=n_tx)))
                                        for _ in range(5))
    n = data.draw(st.integers(0, 12))
    tx = np.array(data.draw(st.lists(st.integers(0, n_tx - 1), min_size=n, max_size=n)), np.int64)
    ok = np.array(data.draw(st.lists(st.booleans(), min_size=n, max_size=n)), bool)
    dbm = np.array(data.draw(st.lists(st.floats(-299.0, 49.0), min_size=n, max_size=n)), float)
    text, lengths = reception_rows(k, tx, ok, dbm, sender, seq, sub, created, n_sub)
    rows = []
    for t, passed, rsrp in zip(tx.tolist(), ok.tolist(), rsrp_texts(dbm)):
        if passed:
            rows.append(dict(subframe=k, event="rx", peer=int(sender[t]), seq=int(seq[t]), subchannel=int(sub[t]),
                             created_subframe=int(created[t]), rsrp_dbm=rsrp, n_subchannels=int(n_sub[t])))
        else:
            rows.append(dict(subframe=k, event="pssch_crc_fail", peer="", seq="", subchannel=int(sub[t]),
                             created_subframe="", rsrp_dbm=rsrp))
    expected = dict_writer(rows)
    assert text.tobytes().decode() == expected == "".join(log_line(r) for r in rows)
    assert lengths.tolist() == [len(log_line(r)) for r in rows]


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 10**9), st.lists(st.tuples(*[st.integers(0, 2**40)] * 4), max_size=8))
def test_tx_rows_are_the_bytes_dict_writer_writes(k, packets):
    seq, sub, created, n_sub = (np.array([p[i] for p in packets], np.int64) for i in range(4))
    text, lengths = tx_rows(k, seq, sub, created, n_sub)
    rows = [tx_row(k, SimpleNamespace(seq=a, subchannel=b, created_subframe=c, n_subchannels=d))
            for a, b, c, d in packets]
    assert text.tobytes().decode() == dict_writer(rows) == "".join(log_line(r) for r in rows)
    assert lengths.tolist() == [len(log_line(r)) for r in rows]
