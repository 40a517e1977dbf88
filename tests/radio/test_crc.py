"""CRCs of 36.212 §5.1.1 against the CRC catalogue check values (reveng: the CRC of ASCII '123456789')."""
import numpy as np
import pytest

from radio import crc

ASCII_123456789 = np.unpackbits(np.frombuffer(b"123456789", dtype=np.uint8))

# reveng catalogue: CRC-24/LTE-A, CRC-24/LTE-B, CRC-16/XMODEM (=gCRC16, init 0), CRC-8/LTE.
CATALOGUE = {"24A": 0xCDE703, "24B": 0x23EF52, "16": 0x31C3, "8": 0xEA}


@pytest.mark.parametrize("kind,check_value", CATALOGUE.items())
def test_catalogue_check_value(kind, check_value):
    assert crc.crc(ASCII_123456789, kind) == check_value


def _long_division(bits, poly_with_top, length):
    """Remainder of b(D) D^L / g(D) by schoolbook polynomial division (the clause's definition)."""
    reg = list(bits) + [0] * length
    for i in range(len(bits)):
        if reg[i]:
            for j in range(length + 1):
                reg[i + j] ^= (poly_with_top >> (length - j)) & 1
    return int("".join(map(str, reg[-length:])) or "0", 2)


@pytest.mark.parametrize(
    "kind,poly,length",
    [("24A", 0x1864CFB, 24), ("24B", 0x1800063, 24), ("16", 0x11021, 16), ("8", 0x19B, 8)],
)
def test_matches_polynomial_division_for_odd_lengths(kind, poly, length):
    rng = np.random.default_rng(1)
    for n in (1, 7, 13, 40, 101):
        bits = rng.integers(0, 2, n)
        assert crc.crc(bits, kind) == _long_division(bits.tolist(), poly, length)


@pytest.mark.parametrize("kind", CATALOGUE)
def test_attach_then_check_and_single_error_detected(kind):
    rng = np.random.default_rng(2)
    block = crc.attach(rng.integers(0, 2, 200), kind)
    assert crc.check(block, kind)
    block[17] ^= 1
    assert not crc.check(block, kind)


def test_bad_input():
    with pytest.raises(ValueError, match="kind"):
        crc.crc([0, 1], "32")
    with pytest.raises(ValueError, match="0 and 1"):
        crc.crc([0, 2], "16")
    with pytest.raises(ValueError, match="at least"):
        crc.check([0, 1], "24A")


@pytest.mark.parametrize("kind", ["24A", "24B", "16", "8"])
def test_unchecked_remainder_and_parity_value(kind):
    rng = np.random.default_rng(7)
    bits = rng.integers(0, 2, 333).astype(np.uint8)
    assert crc.remainder_checked(bits, kind) == crc.crc(bits, kind)
    block = crc.attach(bits, kind)
    assert crc.remainder_checked(block, kind) == 0
    assert crc.bits_value(block[bits.size:]) == crc.crc(bits, kind)
