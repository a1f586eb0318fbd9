"""LZF (liblzf) decompression, as PCD's binary_compressed data uses it; bounded for untrusted files."""

from __future__ import annotations

from sparc.errors import SparcError


class LzfError(SparcError, ValueError):
    """A corrupt or oversized LZF stream; the message completes "binary_compressed data ..."."""


def lzf_decompress(src: bytes, out_size: int) -> bytes:
    """`src` decompressed; LzfError unless it decompresses to exactly `out_size` bytes."""
    try:
        out = _lzf_loop(src, out_size)
    except IndexError as err:
        raise LzfError("is corrupt (LZF stream ends inside a token)") from err
    if len(out) != out_size:
        raise LzfError(f"decompresses to {len(out)} bytes, expected {out_size}")
    return bytes(out)


def _lzf_loop(src: bytes, out_size: int) -> bytearray:
    out = bytearray()
    i = 0
    while i < len(src):
        if len(out) > out_size:  # bounded: a back-reference stream may expand ~100x
            raise LzfError(f"decompresses past the {out_size} bytes announced")
        ctrl = src[i]
        i += 1
        if ctrl < 32:  # literal run of ctrl + 1 bytes
            if i + ctrl + 1 > len(src):
                raise IndexError("literal run past the end")
            out += src[i : i + ctrl + 1]
            i += ctrl + 1
            continue
        length = ctrl >> 5
        if length == 7:
            length += src[i]
            i += 1
        ref = len(out) - ((ctrl & 0x1F) << 8) - src[i] - 1
        i += 1
        if ref < 0:
            raise LzfError("is corrupt (LZF back-reference before start)")
        for _ in range(length + 2):  # byte by byte: the copy may overlap its own output
            out.append(out[ref])
            ref += 1
    return out
