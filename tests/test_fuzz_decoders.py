"""Fuzzing every decoder a peer can reach (issue 10, part 3): the native IQ format, raw IQ, the bridge's
state/command protocol. Whatever the bytes, a decoder returns a valid message or raises its own
format error (a ValueError naming the field); never another exception. Deterministic (derandomize)
and bounded (fixed max_examples)."""
from __future__ import annotations

import math

import msgpack
import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from radio.iq import Expectation, IqFormatError, IqHeader, decode, encode
from radio.iq.native import StaleSubframeError
from radio.iq.raw import decode_raw
from sumo_bridge.protocol import (STATE_ARRAYS, VERSION as BRIDGE_VERSION, Command, ProtocolError, WorldState, command_from_message, decode as bridge_decode,
                                  encode_command, encode_state, state_from_message)

FUZZ = settings(max_examples=300, derandomize=True, deadline=None, database=None,
                suppress_health_check=[HealthCheck.too_slow])

N = 64  # a short subframe keeps examples small; the decoder checks sizes against the expectation
scalars = st.one_of(st.none(), st.booleans(), st.integers(-2**63, 2**64 - 1), st.floats(allow_nan=True),
                    st.text(max_size=8), st.binary(max_size=16))
values = st.recursive(scalars, lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner,
                                                                                               max_size=4), max_leaves=8)
HEADER_KEYS = ("version", "node", "subframe", "flags", "sample_rate_hz", "center_frequency_hz", "tx_power_dbm",
               "n_samples", "noise_power_dbm")


@st.composite
def native_messages(draw):
    """Headers near the valid ones (every field present, some mutated or dropped) and sample frames of
    any length, NaN and inf included; plus plain garbage."""
    header = IqHeader(node=draw(st.integers(0, 5)), subframe=draw(st.integers(0, 5)), flags=0,
                      sample_rate_hz=30.72e6, tx_power_dbm=23.0, n_samples=N).to_map()
    for key in draw(st.lists(st.sampled_from(HEADER_KEYS), max_size=3)):
        action = draw(st.sampled_from(("drop", "mutate")))
        if action == "drop":
            header.pop(key, None)
        else:
            header[key] = draw(values)
    if draw(st.booleans()):
        header[draw(st.text(max_size=5))] = draw(scalars)
    samples = draw(st.binary(max_size=8 * N + 9) | st.builds(
        lambda xs: np.array(xs, np.float32).tobytes(),
        st.lists(st.floats(width=32, allow_nan=True, allow_infinity=True), min_size=2 * N, max_size=2 * N)))
    first = draw(st.sampled_from(("map", "map", "garbage")))
    frame0 = msgpack.packb(header, use_bin_type=True) if first == "map" else draw(st.binary(max_size=40))
    frames = draw(st.sampled_from(([frame0, samples], [frame0], [frame0, samples, b"x"], [])))
    return frames


@FUZZ
@given(native_messages(), st.booleans())
def test_native_decode_returns_a_valid_message_or_names_the_field(frames, expect):
    expected = Expectation(n_samples=N, sample_rate_hz=30.72e6, subframe=2) if expect else None
    try:
        header, samples = decode(frames, expected)
    except StaleSubframeError as error:
        assert error.field == "subframe" and error.subframe < 2
        return
    except IqFormatError as error:
        assert str(error).startswith("IQ message")
        return
    # Accepted: it is what a sender could have encoded, samples finite, sizes consistent.
    if samples is None:
        assert header.flags & 0x3 and header.n_samples == 0
    else:
        assert samples.size == header.n_samples > 0 and np.isfinite(samples.view(np.float32)).all()
        if expect:
            assert samples.size == N and header.subframe == 2
        again = decode(encode(header, samples), expected)
        assert again[0] == header and np.array_equal(again[1], samples)
    assert math.isfinite(header.tx_power_dbm) and header.node >= 0 and header.subframe >= 0


@FUZZ
@given(st.lists(st.binary(max_size=8 * N + 20), min_size=0, max_size=3))
def test_raw_decode_returns_finite_samples_or_names_the_peer(frames):
    try:
        samples = decode_raw(frames, "peer X")
    except IqFormatError as error:
        assert "peer X" in str(error)
        return
    assert len(frames) == 1 and samples.size * 8 == len(frames[0])
    assert np.isfinite(samples.view(np.float32)).all()


@FUZZ
@given(st.binary(max_size=64) | st.builds(lambda v: msgpack.packb(v, use_bin_type=True), values))
def test_bridge_decode_returns_a_map_of_a_known_type_or_a_protocol_error(data):
    try:
        message = bridge_decode(data, "peer X")
    except ProtocolError:
        return
    assert isinstance(message, dict) and message["v"] == BRIDGE_VERSION
    assert message["type"] in ("sync", "ready", "state", "end", "command", "error")


@st.composite
def commands(draw):
    message = {"v": BRIDGE_VERSION, "type": "command", "k": 0, "vehicle": 2, "accel_mps2": 1.0}
    for key in draw(st.lists(st.sampled_from(("type", "k", "vehicle", "accel_mps2")), max_size=3)):
        message[key] = draw(values)
    return message


@FUZZ
@given(commands())
def test_commands_are_valid_or_rejected_naming_the_field(message):
    limits = {1: (-2.94, 4.0), 2: (-2.94, 4.0)}
    try:
        command = command_from_message(message, "node-2", {1, 2}, limits)
    except ProtocolError as error:
        assert error.field in ("type", "k", "vehicle", "accel_mps2")
        return
    assert isinstance(command, Command) and command.vehicle in (1, 2) and type(command.k) is int
    accel = command.accel_mps2
    numbers = [] if accel is None else (list(accel) if isinstance(accel, tuple) else [accel])
    assert not isinstance(accel, tuple) or len(accel) == 3  # a number, three numbers or nil
    assert all(math.isfinite(x) and -2.94 - 1e-9 <= x <= 4.0 + 1e-9 for x in numbers)
    # What the bridge accepted goes back on the wire the same
    assert command_from_message(msgpack.unpackb(encode_command(command)), "node-2", {1, 2}, limits) == command


def _state(n):
    return WorldState(k=3, ids=np.arange(n, dtype=np.int32), position_m=np.zeros((n, 3)), velocity_mps=np.zeros((n, 3)),
                      speed_mps=np.zeros(n), accel_mps2=np.zeros(n), heading_rad=np.zeros(n),
                      lane=np.zeros(n, np.int32), gap_m=np.full(n, np.nan), front=np.full(n, -1, np.int32),
                      collisions=())


@FUZZ
@given(st.integers(0, 4), st.lists(st.sampled_from(("k", "ids", "position_m", "gap_m", "front", "present", "collisions")),
                                   max_size=3), st.data())
def test_states_are_valid_or_rejected_naming_the_field(n, mutated, data):
    message = msgpack.unpackb(encode_state(_state(n)))
    for key in mutated:
        message[key] = data.draw(values | st.binary(max_size=40))
    try:
        state = state_from_message(message)
    except ProtocolError as error:
        assert error.field in ("k", "collisions", *STATE_ARRAYS)  # a bad ids length fails the arrays after it
        return
    m = state.ids.size
    assert state.position_m.shape == (m, 3) and state.gap_m.shape == (m,) and state.front.shape == (m,)
