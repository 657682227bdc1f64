"""malloc tuning (secad/allocator.py): the policies take effect, the environment wins, bad values are named."""

from __future__ import annotations

import platform
import subprocess
import sys

import pytest

from secad.allocator import ENVIRONMENT_VARIABLE, POLICIES, configure_allocator
from secad.cli import main
from secad.errors import SecadError

GLIBC = platform.system() == "Linux" and platform.libc_ver()[0] == "glibc"

# Bytes glibc holds in mmapped blocks while a 16 MiB tensor (a fine-tune activation) is alive.
MAPPED_WHILE_ALLOCATED = """
import ctypes, sys
import torch
from secad.allocator import configure_allocator

class MallInfo2(ctypes.Structure):
    _fields_ = [(name, ctypes.c_size_t) for name in
                ("arena", "ordblks", "smblks", "hblks", "hblkhd", "usmblks", "fsmblks", "uordblks", "fordblks",
                 "keepcost")]

libc = ctypes.CDLL("libc.so.6")
libc.mallinfo2.restype = MallInfo2
print(configure_allocator(sys.argv[1]))
before = libc.mallinfo2().hblkhd
activation = torch.empty(8 * 2**20, dtype=torch.bfloat16)
print(libc.mallinfo2().hblkhd - before)
"""


def mapped_bytes_for_a_16_mib_tensor(policy: str) -> tuple[str, int]:
    result = subprocess.run(
        [sys.executable, "-c", MAPPED_WHILE_ALLOCATED, policy],
        capture_output=True,
        text=True,
        check=True,
        env={"PATH": "/usr/bin:/bin"},
    )
    applied, mapped = result.stdout.split()
    return applied, int(mapped)


@pytest.mark.skipif(not GLIBC, reason="malloc is only tuned on glibc")
def test_reuse_and_heap_serve_an_activation_from_the_heap_where_glibc_would_map_it() -> None:
    assert mapped_bytes_for_a_16_mib_tensor("system") == ("system", pytest.approx(16 * 2**20, rel=0.01))
    assert mapped_bytes_for_a_16_mib_tensor("reuse") == ("reuse", 0)
    assert mapped_bytes_for_a_16_mib_tensor("heap") == ("heap", 0)


def test_the_environment_overrides_a_commands_default(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(ENVIRONMENT_VARIABLE, "system")
    assert configure_allocator("heap") == "system"
    monkeypatch.delenv(ENVIRONMENT_VARIABLE)
    assert configure_allocator("system") == "system"
    assert set(POLICIES) == {"reuse", "heap", "system"}


def test_an_unknown_policy_is_named(monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.setenv(ENVIRONMENT_VARIABLE, "jemalloc")
    with pytest.raises(SecadError, match="SECAD_MALLOC='jemalloc' is not an allocator policy"):
        configure_allocator()
    assert main(["prepare", "missing.stl", "-o", "unused.h5"]) == 1
    assert "SECAD_MALLOC='jemalloc'" in capsys.readouterr().err
