"""NR numerology and DL-PRS: CP lengths, the Gold sequence, c_init, comb mapping, Point A, validation."""

from __future__ import annotations

import numpy as np
import pytest

from toa5g.radio import Numerology, PrsConfig, gold_sequence, legal_periodicities_slots, prs_c_init, qpsk


@pytest.mark.parametrize(("scs", "fs", "long_cp", "n_sym"), [
    (15e3, 61.44e6, 320, 7), (30e3, 122.88e6, 352, 14), (60e3, 245.76e6, 416, 28), (120e3, 491.52e6, 544, 56)])
def test_cp_and_samples_per_half_subframe_match_the_table(scs, fs, long_cp, n_sym):
    num = Numerology(scs)
    assert num.sample_rate_hz == fs
    assert num.cp_samples == 288 and num.long_cp_samples == long_cp
    assert num.symbols_per_half_subframe == n_sym
    # one half-subframe: one long CP, the rest normal, exactly 0.5 ms of samples
    slots_per_half = max(n_sym // 14, 1)
    lengths = np.concatenate([num.cp_lengths(s) for s in range(2 * slots_per_half)])[:n_sym]
    assert lengths[0] == long_cp and np.all(lengths[1:] == 288)
    assert np.sum(lengths + 4096) == num.samples_per_half_subframe == round(0.5e-3 * fs)


def test_long_cp_positions_and_symbol_starts():
    num = Numerology(60e3)  # 2 slots per 0.5 ms: the long CP only on the first slot's symbol 0
    assert num.cp_lengths(0)[0] == 416 and num.cp_lengths(1)[0] == 288
    assert num.cp_lengths(2)[0] == 416  # next half-subframe
    starts = num.symbol_starts(0)
    assert starts[0] == 0 and starts[1] == 416 + 4096 and starts[2] == starts[1] + 288 + 4096
    assert num.slot_samples(0) + num.slot_samples(1) == num.samples_per_half_subframe


def test_smaller_fft_scales_the_cp():
    assert Numerology(30e3, 2048).cp_samples == 144 and Numerology(30e3, 2048).long_cp_samples == 176


@pytest.mark.parametrize(("kwargs", "match"), [({"scs_hz": 45e3}, "scs_hz"), ({"scs_hz": 30e3, "fft_size": 3000},
                                                                              "power of two")])
def test_bad_numerology_raises(kwargs, match):
    with pytest.raises(ValueError, match=match):
        Numerology(**kwargs)


def test_occupied_bandwidth_and_fit():
    assert Numerology(120e3).occupied_bandwidth_hz(275) == pytest.approx(396e6)
    with pytest.raises(ValueError, match="do not fit"):
        Numerology(30e3, 2048).occupied_bandwidth_hz(275)


# First 32 bits of c(n) as an integer (MSB = c(0)), checked against an independent implementation.
GOLD_KNOWN = {0: 35263098, 1: 42140532, 12345: 1717826768, 2 ** 31 - 1: 4245418894}


def _bits_to_int(bits: np.ndarray) -> int:
    return int("".join(map(str, bits)), 2)


@pytest.mark.parametrize(("c_init", "value"), sorted(GOLD_KNOWN.items()))
def test_gold_sequence_known_values(c_init, value):
    assert _bits_to_int(gold_sequence(c_init, 32)) == value


def _gold_by_the_letter(c_init: int, length: int) -> list[int]:
    """TS 38.211 §5.2.1 written out term by term (slow, independent of the vectorised version)."""
    n_c = 1600
    x1 = [1] + [0] * 30
    x2 = [(c_init >> i) & 1 for i in range(31)]
    for n in range(length + n_c - 31):
        x1.append((x1[n + 3] + x1[n]) % 2)
        x2.append((x2[n + 3] + x2[n + 2] + x2[n + 1] + x2[n]) % 2)
    return [(x1[n + n_c] + x2[n + n_c]) % 2 for n in range(length)]


def test_gold_sequence_matches_the_spec_recursion_and_is_balanced():
    c_init = prs_c_init(517, 3, 5)
    assert gold_sequence(c_init, 5000).tolist() == _gold_by_the_letter(c_init, 5000)
    long = gold_sequence(c_init, 100_000)
    assert abs(long.mean() - 0.5) < 0.01
    other = gold_sequence(c_init + 1, 100_000)
    assert abs(np.mean(long == other) - 0.5) < 0.01  # different inits: uncorrelated
    with pytest.raises(ValueError, match="c_init"):
        gold_sequence(2 ** 31, 8)


def test_prs_c_init_formula():
    assert prs_c_init(3, 0, 0) == 2 ** 10 * 7 + 3
    assert prs_c_init(1024 + 5, 2, 4) == (2 ** 22 + 2 ** 10 * (14 * 2 + 4 + 1) * 11 + 5) % 2 ** 31
    assert prs_c_init(4095, 159, 13) < 2 ** 31
    for bad in ({"sequence_id": 4096, "slot": 0, "symbol": 0}, {"sequence_id": 0, "slot": 0, "symbol": 14}):
        with pytest.raises(ValueError):
            prs_c_init(**bad)


def test_qpsk_is_unit_power():
    r = qpsk(gold_sequence(7, 2000))
    assert np.allclose(np.abs(r), 1.0)
    assert set(np.round(r * np.sqrt(2)).tolist()) == {1 + 1j, 1 - 1j, -1 + 1j, -1 - 1j}


def test_comb6_six_symbols_cover_every_subcarrier_once():
    prs = PrsConfig(comb_size=6, n_symbols=6, n_rb=275)
    k = prs.subcarriers()
    assert k.shape == (6, 550)
    assert np.array_equal(np.sort(k.ravel()), np.arange(3300))


@pytest.mark.parametrize(("comb", "n_sym"), [(2, 2), (2, 4), (2, 6), (2, 12), (4, 4), (4, 12), (6, 12), (12, 12)])
def test_every_allowed_pattern_covers_every_subcarrier_equally(comb, n_sym):
    prs = PrsConfig(comb_size=comb, n_symbols=n_sym, n_rb=272, re_offset=comb - 1)
    counts = np.bincount(prs.subcarriers().ravel(), minlength=prs.n_subcarriers)
    assert np.all(counts == n_sym // comb)


@pytest.mark.parametrize(("kwargs", "match"), [
    ({"comb_size": 5}, "comb_size"), ({"comb_size": 6, "n_symbols": 4}, "allows n_symbols"),
    ({"n_rb": 275, "allow_275_rb": False}, "allow_275_rb"), ({"n_rb": 101}, "steps of 4"),
    ({"n_rb": 272, "rb_offset": 4}, "within the 275"), ({"start_symbol": 10}, "fit"),
    ({"re_offset": 6}, "re_offset")])
def test_invalid_prs_configurations_raise(kwargs, match):
    with pytest.raises(ValueError, match=match):
        PrsConfig(**kwargs)


def test_rb_offset_counts_the_sequence_from_point_a():
    """A PRS starting at RB R carries, at each subcarrier k, the symbol a PRS from RB 0 has there."""
    full = PrsConfig(n_rb=272, allow_275_rb=False)
    shifted = PrsConfig(n_rb=264, rb_offset=8, allow_275_rb=False)
    g_full, g_shift = full.grid(7, 3), shifted.grid(7, 3)
    band = slice(12 * 8, 12 * 272)
    assert np.count_nonzero(g_shift) == 264 * 12 * 6 // 6
    assert np.array_equal(g_shift[band], g_full[band])
    assert not np.any(g_shift[:12 * 8])


def test_sequence_differs_per_bs_and_slot():
    prs = PrsConfig()
    assert not np.array_equal(prs.sequence(0, 0), prs.sequence(1, 0))
    assert not np.array_equal(prs.sequence(0, 0), prs.sequence(0, 1))


def test_legal_periodicities():
    assert legal_periodicities_slots(3)[:3] == (32, 40, 64)
    assert 200e-3 / Numerology(120e3).slot_s not in legal_periodicities_slots(3)  # 5 Hz is not a legal period
