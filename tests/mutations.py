"""Byte-level mutations of a valid file, shared by the property-based tests of every reader."""

from __future__ import annotations

from hypothesis import strategies as st

BYTE_OPERATIONS = ["truncate", "overwrite", "insert"]


def mutate_bytes(draw: st.DrawFn, data: bytes, operation: str, tokens: list[bytes]) -> bytes:
    """Cut the file short, overwrite up to 16 bytes, or insert one of `tokens` somewhere."""
    mutated = bytearray(data)
    if operation == "truncate":
        return bytes(mutated[: draw(st.integers(0, len(mutated) - 1))])
    if operation == "overwrite":
        for _ in range(draw(st.integers(1, 16))):
            mutated[draw(st.integers(0, len(mutated) - 1))] = draw(st.integers(0, 255))
        return bytes(mutated)
    if operation == "insert":
        at = draw(st.integers(0, len(mutated)))
        mutated[at:at] = draw(st.sampled_from(tokens))
        return bytes(mutated)
    raise ValueError(f"unknown byte operation {operation!r}")
