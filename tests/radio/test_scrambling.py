"""Gold sequence of 36.211 §7.2 against a direct transcription of its two LFSRs."""
import numpy as np
import pytest

from radio.scrambling import descramble_llr, descrambling_signs, gold, scramble


def direct_gold(c_init, n):
    nc = 1600
    x1 = [1] + [0] * 30
    x2 = [(c_init >> i) & 1 for i in range(31)]
    for k in range(n + nc):
        x1.append((x1[k + 3] + x1[k]) % 2)
        x2.append((x2[k + 3] + x2[k + 2] + x2[k + 1] + x2[k]) % 2)
    return np.array([(x1[k + nc] + x2[k + nc]) % 2 for k in range(n)], dtype=np.uint8)


@pytest.mark.parametrize("c_init", [0, 1, 510, 12345 * 2**14 + 7 * 2**9 + 510, 2**31 - 1])
def test_against_direct_lfsr(c_init):
    np.testing.assert_array_equal(gold(c_init, 3000), direct_gold(c_init, 3000))


def test_scramble_is_involution_and_llr_sign_flips():
    rng = np.random.default_rng(0)
    bits = rng.integers(0, 2, 1000).astype(np.uint8)
    np.testing.assert_array_equal(scramble(scramble(bits, 510), 510), bits)
    llr = 1.0 - 2.0 * bits
    np.testing.assert_array_equal(descramble_llr(1.0 - 2.0 * scramble(bits, 999), 999), llr)


def test_bad_input():
    with pytest.raises(ValueError, match="c_init"):
        gold(2**31, 10)
    with pytest.raises(ValueError, match="n must"):
        gold(1, -1)


def test_descrambling_signs():
    c_init = 4321 * 2**14 + 3 * 2**9 + 510
    sign = descrambling_signs(c_init, 5000)
    assert sign.dtype == np.float32 and not sign.flags.writeable
    np.testing.assert_array_equal(sign, 1.0 - 2.0 * direct_gold(c_init, 5000))
