"""LZF decompression of untrusted PCD data: exact output or an LzfError, never unbounded growth."""

import pytest

from sparc.runtime.io.lzf import LzfError, lzf_decompress


def test_literal_runs_and_overlapping_back_references_decompress():
    src = bytes([3]) + b"abcd" + bytes([(2 << 5) | 0, 3])  # "abcd", then copy 4 bytes from 4 back
    assert lzf_decompress(src, 8) == b"abcdabcd"


def test_back_reference_before_the_start_is_an_error():
    with pytest.raises(LzfError, match="back-reference before start"):
        lzf_decompress(bytes([0]) + b"a" + bytes([(1 << 5) | 0, 5]), 4)


def test_a_stream_expanding_past_its_announced_size_stops_there():
    bomb = bytes([0]) + b"a" + bytes([(7 << 5) | 0, 255, 0]) * 1000  # ~264 kB from 3 kB
    with pytest.raises(LzfError, match="past the 16 bytes announced"):
        lzf_decompress(bomb, 16)
