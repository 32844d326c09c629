"""Headless OpenGL set-up; must run before anything imports OpenGL.

OSMesa renders without a display. Mesa's shader cache stays on: without it every frame
recompiles its shaders (~20x slower).
"""

import os
from pathlib import Path

os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")
_cache = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "matfuse_usd" / "mesa"
try:
    _cache.mkdir(parents=True, exist_ok=True)
    os.environ.setdefault("MESA_SHADER_CACHE_DIR", str(_cache))
except OSError:  # a read-only home: Mesa falls back to its default
    pass
