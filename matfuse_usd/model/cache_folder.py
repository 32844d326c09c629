"""The runtime's cache folder (exported ONNX graphs, the CPU's bf16 probe) and whether it may be trusted.

Its own module because both the backends (their graphs) and the device choice (its probe) keep
files there, and the device choice comes before any backend.
"""

from __future__ import annotations

import os
import stat
import warnings
from pathlib import Path

SHARED_CACHE_VARIABLE = "MATFUSE_CACHE_SHARED"  # "1": a group-writable cache is trusted as the group's


def cache_dir() -> Path:
    if os.environ.get("MATFUSE_CACHE_DIR"):
        return Path(os.environ["MATFUSE_CACHE_DIR"])
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "matfuse_usd"


def is_private(folder: Path) -> bool:
    """Whether what is kept in the cache folder (created here if missing) may be run: a real folder (not a
    link) of this user's that no one else may write. A graph's record is a hash anyone who can
    write the folder can recompute, so trust rests on these permissions: a group-writable cache
    (a studio sharing one) is used only where $MATFUSE_CACHE_SHARED is 1, trusting the group."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
        info = folder.lstat()
    except OSError:
        return False
    if not stat.S_ISDIR(info.st_mode) or (hasattr(os, "getuid") and info.st_uid != os.getuid()):
        return False
    if info.st_mode & stat.S_IWOTH:
        return False
    if info.st_mode & stat.S_IWGRP and os.environ.get(SHARED_CACHE_VARIABLE) != "1":
        warnings.warn(f"{folder}: the cache folder is group-writable, so anyone in the group could plant a graph "
                      f"or a record in it; not used (set {SHARED_CACHE_VARIABLE}=1 to trust the group)", RuntimeWarning,
                      stacklevel=2)
        return False
    return True
