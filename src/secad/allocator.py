"""How glibc's malloc serves PyTorch's CPU tensors: reuse freed memory instead of faulting in fresh pages.

glibc serves each allocation above its mmap threshold (128 KiB, adapting up to 32 MiB) with a fresh
mmap and gives it back with munmap on free. A training or fine-tune step allocates and frees the same
large activations every step, so without reuse every one of them is new memory that the kernel has to
fault in and zero, step after step: on this project's 2-core VM the fine-tune step took 183 ms
untuned and 129 ms with ``reuse`` (BENCHMARKS.md, "Network step"). The policies, which every `secad`
command applies at start:

- ``reuse`` (the default): blocks up to 32 MiB (a fine-tune step's (4, 4096, 512) bf16 activations are
  16 MiB) come from the heap and stay there when freed; up to 1 GiB of free heap is kept rather than
  returned to the system. No change in peak memory was measured.
- ``heap``: no allocation is served by mmap, so the far larger pre-training activations are reused
  too: pre-training steps 6-30 % faster in our runs, at a higher peak resident memory (freed blocks
  stay in the heap, which fragments): 6.0 -> 8.1-10.3 GiB at the paper's batch 24 x 8,192 points.
- ``system``: leave malloc as it is.

The ``SECAD_MALLOC`` environment variable overrides a command's default (and, being inherited, the
policy of the worker processes it spawns, which call `configure_allocator` themselves). Only glibc is
tuned; elsewhere (macOS, musl, Windows) every policy behaves as ``system``.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import logging
import os
import platform

from secad.errors import SecadError

POLICIES = ("reuse", "heap", "system")
ENVIRONMENT_VARIABLE = "SECAD_MALLOC"

# mallopt parameter numbers from glibc's <malloc.h>.
_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3
_M_MMAP_MAX = -4
_MAX_MMAP_THRESHOLD = 32 * 2**20  # glibc's upper limit for M_MMAP_THRESHOLD on 64-bit systems
_KEPT_FREE_HEAP = 2**30

_logger = logging.getLogger(__name__)


def _mallopt_settings(policy: str) -> list[tuple[int, int]]:
    if policy == "reuse":
        return [(_M_MMAP_THRESHOLD, _MAX_MMAP_THRESHOLD), (_M_TRIM_THRESHOLD, _KEPT_FREE_HEAP)]
    if policy == "heap":
        return [(_M_MMAP_MAX, 0), (_M_TRIM_THRESHOLD, _KEPT_FREE_HEAP)]
    return []


def configure_allocator(policy: str | None = None) -> str:
    """Apply `policy` (or ``$SECAD_MALLOC``, else ``reuse``) to this process; returns the policy in force.

    The environment variable wins over `policy` so that a user can switch any command's choice.
    Settings that this platform's C library cannot take leave it as ``system``.
    """
    chosen = os.environ.get(ENVIRONMENT_VARIABLE) or policy or "reuse"
    if chosen not in POLICIES:
        raise SecadError(
            f"{ENVIRONMENT_VARIABLE}={chosen!r} is not an allocator policy; choose one of {', '.join(POLICIES)}"
        )
    settings = _mallopt_settings(chosen)
    if not settings:
        return chosen
    if platform.system() != "Linux" or platform.libc_ver()[0] != "glibc":
        return "system"
    libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
    for parameter, value in settings:
        if libc.mallopt(ctypes.c_int(parameter), ctypes.c_int(value)) != 1:  # mallopt returns 1 on success
            _logger.debug("mallopt(%d, %d) was refused; malloc left as it is", parameter, value)
            return "system"
    return chosen
