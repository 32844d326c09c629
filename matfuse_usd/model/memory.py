"""Freed memory handed back to the system between a material's stages.

glibc's malloc keeps the blocks a stage frees for its own reuse (its mmap threshold rises as large
blocks come and go, so later tensors come from the heap, not from mappings it would unmap). The
UNet's steps and the decoder need their largest tensors at different shapes, so the decoder's land
on new pages and the process's peak is the sum of both stages' leftovers. Trimming between them
took the official-size model's 512² material from 3.06 to 2.87 GB peak (docs/model.md).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import functools


@functools.cache
def _malloc_trim():
    """glibc's malloc_trim, or None where the C library has none (macOS, musl, Windows)."""
    name = ctypes.util.find_library("c")
    try:
        return getattr(ctypes.CDLL(name), "malloc_trim", None) if name else None
    except OSError:
        return None


def release_freed_memory() -> None:
    """Returns the heap's free blocks to the system where the C library can (a few ms); else nothing."""
    trim = _malloc_trim()
    if trim is not None:
        trim(0)
