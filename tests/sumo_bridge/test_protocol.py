"""The bridge protocol's messages: round trips and every rejection names its field."""
import math

import msgpack
import numpy as np
import pytest

from sumo_bridge.protocol import (VERSION, Command, ProtocolError, WorldState, command_from_message, decode, encode_command,
                                  encode_state, state_from_message)

LIMITS = {1: (-2.94, 4.0), 2: (-2.94, 4.0)}


def _state(n=3, k=7):
    rng = np.random.default_rng(1)
    return WorldState(k=k, ids=np.arange(1, n + 1, dtype=np.int32), position_m=rng.normal(size=(n, 3)),
                      velocity_mps=rng.normal(size=(n, 3)), speed_mps=rng.random(n), accel_mps2=rng.normal(size=n),
                      heading_rad=rng.random(n), lane=np.zeros(n, np.int32), gap_m=np.r_[np.nan, rng.random(n - 1)],
                      front=np.r_[-1, np.arange(1, n)].astype(np.int32), collisions=((2, 1),))


def test_state_round_trip_is_exact():
    state = _state()
    back = state_from_message(decode(encode_state(state)))
    assert back.k == 7 and back.collisions == ((2, 1),)
    for name in ("ids", "position_m", "velocity_mps", "speed_mps", "accel_mps2", "heading_rad", "lane", "gap_m", "front"):
        np.testing.assert_array_equal(getattr(back, name), getattr(state, name))


@pytest.mark.parametrize("accel", [None, 1.5, (0.1, -0.2, 0.3)])
def test_command_round_trip(accel):
    command = Command(12, 2, accel)
    assert command_from_message(decode(encode_command(command)), "node-2", {1, 2}, LIMITS) == command


def _raw(**fields):
    return msgpack.packb({"v": VERSION, "type": "command", "k": 3, "vehicle": 1, "accel_mps2": 0.0, **fields})


@pytest.mark.parametrize("fields, field", [
    ({"accel_mps2": math.nan}, "accel_mps2"),
    ({"accel_mps2": math.inf}, "accel_mps2"),
    ({"accel_mps2": 4.5}, "accel_mps2"),  # above the paper's +4 m/s^2
    ({"accel_mps2": -3.0}, "accel_mps2"),  # below -2.94
    ({"accel_mps2": "fast"}, "accel_mps2"),
    ({"accel_mps2": [1.0, 2.0]}, "accel_mps2"),
    ({"vehicle": 9}, "vehicle"),
    ({"k": 1.5}, "k"),
    ({"v": VERSION - 1}, "v"),  # the previous version (no `present` mask)
    ({"v": VERSION + 1}, "v"),
    ({"type": "teleport"}, "type"),
])
def test_bad_commands_are_rejected_naming_the_field(fields, field):
    with pytest.raises(ProtocolError) as error:
        command_from_message(decode(_raw(**fields), "node-1"), "node-1", {1, 2}, LIMITS)
    assert error.value.field == field and "node-1" in str(error.value)


def test_garbage_is_rejected_not_crashed():
    for data in (b"", b"\xc1\xc1", msgpack.packb([1, 2])):
        with pytest.raises(ProtocolError):
            decode(data, "node-1")


def test_truncated_state_arrays_are_rejected():
    message = decode(encode_state(_state()))
    message["gap_m"] = message["gap_m"][:-8]
    with pytest.raises(ProtocolError) as error:
        state_from_message(message)
    assert error.value.field == "gap_m"


def test_presence_mask_round_trips_and_defaults_to_everyone():
    state = _state(4)
    assert state.present.all() and state.present.shape == (4,)
    back = state_from_message(decode(encode_state(state)))
    assert back.present.dtype == bool and back.present.all()
    state.present = np.array([True, False, True, False])
    back = state_from_message(decode(encode_state(state)))
    np.testing.assert_array_equal(back.present, [True, False, True, False])


@pytest.mark.parametrize("raw", [bytes([1, 2, 1]), bytes([1, 1]), b"", 3])
def test_a_malformed_presence_mask_is_rejected_naming_it(raw):
    message = decode(encode_state(_state(3)))
    message["present"] = raw
    with pytest.raises(ProtocolError) as error:
        state_from_message(message)
    assert error.value.field == "present"


def test_a_state_without_presence_is_rejected_naming_it():
    message = decode(encode_state(_state(3)))
    del message["present"]
    with pytest.raises(ProtocolError) as error:
        state_from_message(message)
    assert error.value.field == "present"


def test_index_finds_every_vehicle_and_names_a_missing_or_repeated_id():
    state = _state(5)
    assert [state.index(v) for v in (5, 1, 3)] == [4, 0, 2]
    assert state.index(np.int64(2)) == 1  # an id as numpy gives it
    with pytest.raises(ProtocolError, match="no vehicle 9"):
        state.index(9)
    other = _state(3)  # another state's ids array: its own rows
    assert other.index(3) == 2
    with pytest.raises(ProtocolError, match="no vehicle 4"):
        other.index(4)
    repeated = _state(3)
    repeated.ids[:] = [1, 1, 2]
    repeated = WorldState(**{**repeated.__dict__, "ids": repeated.ids.copy()})
    with pytest.raises(ProtocolError, match="no vehicle 1"):
        repeated.index(1)
