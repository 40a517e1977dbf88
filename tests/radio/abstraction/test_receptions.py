"""radio.abstraction.receptions: one subframe's receptions without samples."""
import numpy as np
import pytest

from radio.abstraction import pscch_effective_sinr_db, pssch_effective_sinr_db
from radio.abstraction.receptions import SubframeAbstraction
from radio.channel.scene import ChannelScene, ChannelSpec
from radio.numerology import NUMEROLOGY_20MHZ
from radio.sidelink.pool import SubchannelConfig
from radio.sidelink.transmitter import PSCCH_AMPLITUDE, make_transmission

POOL = SubchannelConfig(n_subchannels=5, subchannel_size_rb=20, n_rb=100)


def test_flat_kernel_equals_the_effective_sinr_functions():
    # The compiled flat path against the per-RE SINRs put through pssch/pscch_effective_sinr_db.
    scene = ChannelScene(ChannelSpec(node_ids=tuple(range(6)), seed=1, shadowing=False))
    phy = SubframeAbstraction(scene, POOL, NUMEROLOGY_20MHZ)
    txs = [make_transmission(POOL, b"x", m, 1, 5) for m in (0, 1, 1)]  # two on subchannel 1 collide
    layouts = [phy._layout(tx) for tx in txs]
    share = np.stack([layout[0] for layout in layouts])
    rng = np.random.default_rng(2)
    power = 10 ** rng.uniform(-12, -7, (3, 5))
    power[0, 2] = 0.0  # a link not heard
    rows = np.array([layout.row for layout in layouts])
    pscch, pssch, rsrp, s_rssi = phy._flat_powers(power, rows, False, segments=False)
    # On segments of constant power (as _flat runs it): the same up to rounding.
    for a, b in zip((pscch, pssch, rsrp, s_rssi), phy._flat_powers(power, rows, False)):
        assert np.allclose(a, b, rtol=1e-12, atol=0)
    own = power[:, :, None] * share[:, None, :]
    full = own.sum(axis=0) + phy.noise_re_mw
    # S-RSSI (36.214 §5.1.28): the power of every RE of the subchannel, noise included; 12 per RB bin.
    assert np.allclose(s_rssi, [[full[r, 20 * m:20 * m + 20].sum() * 12 for m in range(5)] for r in range(5)])
    for t in range(3):
        for r in range(5):
            if power[t, r] == 0:
                assert pssch[t, r] == 0
                continue
            sinr = own[t, r] / (full[r] - own[t, r])
            want = pssch_effective_sinr_db(sinr[layouts[t][2]], 2)
            assert 10 * np.log10(pssch[t, r]) == pytest.approx(want, abs=1e-9)
            want = pscch_effective_sinr_db(sinr[layouts[t][1]] / PSCCH_AMPLITUDE ** 2)
            assert 10 * np.log10(pscch[t, r]) - 3.0 == pytest.approx(want, abs=1e-9)
            assert rsrp[t, r] == pytest.approx(own[t, r][layouts[t][2]].mean())
    # The collision costs both colliding transmissions, not the one alone on subchannel 0.
    assert pssch[1, 0] < power[1, 0] * share[1, layouts[1][2][0]] / phy.noise_re_mw


def test_receptions_decode_near_and_lose_far_and_report_the_noise_floor():
    positions = np.array([[0.0, 0, 1.5], [50.0, 0, 1.5], [3000.0, 0, 1.5], [100000.0, 0, 1.5]])
    scene = ChannelScene(ChannelSpec(node_ids=(1, 2, 3, 4), seed=1, shadowing=False))
    phy = SubframeAbstraction(scene, POOL, NUMEROLOGY_20MHZ)
    tx = make_transmission(POOL, b"hello", 2, 1, 5)
    outcome = phy.receptions(0, {1: (tx, 23.0)}, positions)
    assert outcome.reception(0) is None  # the transmitter: half duplex
    near = outcome.reception(1)
    assert len(near.decoded) == 1 and near.decoded[0].transport_block is tx.transport_block
    assert near.decoded[0].subchannel == 2 and near.s_rssi[2] > 100 * near.s_rssi[0]
    assert outcome.reception(2).decoded == []  # 3 km: nothing
    quiet = outcome.reception(3)  # 100 km: not even heard, the noise floor as an IDLE subframe
    assert quiet.decoded == [] and np.allclose(quiet.s_rssi, phy._noise_floor.s_rssi)


@pytest.mark.parametrize("fading", ["none", "eva"])
def test_inband_emission_raises_the_power_outside_an_allocation_by_36_101s_leakage(fading):
    # A transmitter 20 m away on subchannel 4 (RB 80-99): with the option, the receiver's S-RSSI of the
    # unoccupied subchannel 1 (RB 20-39) is the noise plus leakage_per_rb's share of the received
    # power per RB (fading or not: the leakage is not faded), and a far transmitter on subchannel 0
    # loses SINR to it.
    from radio.abstraction.inband_emission import EVM_LIMIT, leakage_per_rb

    positions = np.array([[0.0, 0, 1.5], [20.0, 0, 1.5], [400.0, 0, 1.5]])
    outcomes = {}
    for on in (False, True):
        scene = ChannelScene(ChannelSpec(node_ids=(1, 2, 3), seed=1, shadowing=False, fading=fading, cfo=False))
        phy = SubframeAbstraction(scene, POOL, NUMEROLOGY_20MHZ, inband_emission=on, tx_power_dbm=23.0)
        near, far = make_transmission(POOL, b"x" * 100, 4, 1, 5), make_transmission(POOL, b"y" * 100, 0, 1, 5)
        outcomes[on] = (phy, phy.receptions(0, {2: (near, 23.0), 3: (far, 23.0)}, positions))
    phy, off = outcomes[False]
    _, on = outcomes[True]
    budget = phy.scene.budget(positions, [1], [0], [23.0])
    leak = leakage_per_rb(100, 80, 20, 23.0, EVM_LIMIT[2])[20:40]  # relative to the mean power per allocated RB
    expected = off.s_rssi_mw[0, 1] + budget.power_mw[0, 0] / 20 * leak.sum()
    assert on.s_rssi_mw[0, 1] == pytest.approx(expected, rel=1e-9)
    assert on.s_rssi_mw[0, 1] > 10 * off.s_rssi_mw[0, 1]  # 20 m away the leakage is far above the noise
    assert np.array_equal(on.s_rssi_mw[0, 4] > 0, True) and on.s_rssi_mw[0, 4] == pytest.approx(off.s_rssi_mw[0, 4],
                                                                                                 rel=1e-3)


def _weak_decoded(strong_subchannel, strong_velocity_x: float, subframes: int = 200) -> float:
    """Share of subframes node 0 decodes node 3's MCS 5 on subchannel 1 at 200 m (EVA, both at 30 m/s)
    while node 2, 15 m away (~40 dB stronger), sends on strong_subchannel (None: silent)."""
    velocities = ((30.0, 0, 0), (strong_velocity_x, 0, 0), (30.0, 0, 0))
    spec = ChannelSpec(node_ids=(1, 2, 3), seed=2, shadowing=False, fading="eva", cfo=False, velocities_mps=velocities)
    phy = SubframeAbstraction(ChannelScene(spec), POOL, NUMEROLOGY_20MHZ)
    weak = make_transmission(POOL, bytes(190), 1, 1, 5)
    positions = np.array([[0.0, 0, 1.5], [15.0, 4, 1.5], [200.0, 0, 1.5]])
    ok = 0
    for k in range(subframes):
        sending = {3: (weak, 23.0)}
        if strong_subchannel is not None:
            sending[2] = (make_transmission(POOL, bytes(190), strong_subchannel, 1, 5), 23.0)
        reception = phy.receptions(k, sending, positions).reception(0)
        ok += sum(d.transport_block is not None and d.subchannel == 1 for d in reception.decoded)
    return ok / subframes


def test_a_near_transmission_at_speed_next_to_a_far_one_drowns_it():
    """Other transmitters' ICI (radio.abstraction.doppler.leakage_coefficient): a near opposite-direction
    transmission (60 m/s relative, f_d 1.2 kHz) on the adjacent subchannel costs the far one, as in the
    IQ level (benchmarks/replay_levels.py); the same near vehicle driving along (f_d ~0), or three
    subchannels away, does not."""
    assert _weak_decoded(None, -30.0) > 0.95
    assert _weak_decoded(0, 30.0) > 0.95  # the near one driving along: little Doppler, little leakage
    assert _weak_decoded(4, -30.0) > 0.95  # three subchannels away
    assert _weak_decoded(0, -30.0) < 0.8  # measured 0.57 with the term, 1.0 without
