"""The firmware's C core (hardware/firmware/fw_core.c) built for this PC: its CRC, COBS and
quadrature step against independent references. Its duties are in tests/test_conformance.py."""

from __future__ import annotations

import ctypes

import pytest
from cobs import cobs
from hypothesis import given, settings
from hypothesis import strategies as st

from tests.fw_targets import core_library
from tests.common import crc16_bitwise


@pytest.fixture(scope="module")
def lib():
    return core_library()


def test_crc_check_value(lib):
    assert lib.fw_crc16(b"123456789", 9) == 0x29B1


@settings(max_examples=300, deadline=None, derandomize=True)
@given(data=st.binary(max_size=40))
def test_crc_agrees_with_a_bitwise_reference(lib, data):
    assert lib.fw_crc16(data, len(data)) == crc16_bitwise(data)


@settings(max_examples=300, deadline=None, derandomize=True)
@given(data=st.binary(max_size=19))
def test_cobs_encode_and_decode_agree_with_the_cobs_package(lib, data):
    out = ctypes.create_string_buffer(32)
    n = lib.fw_cobs_encode(data, len(data), out)
    assert out.raw[:n] == cobs.encode(data)
    back = ctypes.create_string_buffer(32)
    assert lib.fw_cobs_decode(out.raw[:n], n, back) == len(data)
    assert back.raw[: len(data)] == data


@settings(max_examples=300, deadline=None, derandomize=True)
@given(data=st.binary(min_size=1, max_size=20))
def test_cobs_decode_rejects_what_the_cobs_package_rejects(lib, data):
    back = ctypes.create_string_buffer(32)
    n = lib.fw_cobs_decode(data, len(data), back)
    try:
        want = cobs.decode(data)
    except cobs.DecodeError:
        assert n == -1
    else:
        assert n == len(want) and back.raw[:n] == want


def test_quadrature_step_counts_a_gray_sequence_both_ways(lib):
    """x2 decoding: forward 00 -> 10 -> 11 -> 01 -> 00 is +1 at each edge of A, backward
    -1; a whole cycle is two counts."""
    forward = [(0, 0), (1, 0), (1, 1), (0, 1)] * 5 + [(0, 0)]
    count = 0
    for (a0, b0), (a1, b1) in zip(forward, forward[1:]):
        if a1 != a0:
            count += lib.fw_quad_step_exported(a1, b1)
    assert count == 10
    backward = forward[::-1]
    for (a0, b0), (a1, b1) in zip(backward, backward[1:]):
        if a1 != a0:
            count += lib.fw_quad_step_exported(a1, b1)
    assert count == 0
