"""Headless OpenGL, set up when the first renderer is made, never at import.

OSMesa renders without a display. PyOpenGL fixes its platform when it is first imported, so
`pyrender` here is imported on first use, after PYOPENGL_PLATFORM is set: a host application
(a DCC with its own display) that imports this package keeps its OpenGL until a preview is
rendered. Mesa's shader cache stays on: without it every frame recompiles its shaders (~20x
slower).
"""

import importlib
import os
import sys
from pathlib import Path


def load_pyrender():
    """The pyrender module, with OSMesa and Mesa's shader cache set up first (where the caller's
    environment has not chosen otherwise)."""
    if "pyrender" not in sys.modules:
        os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")
        cache = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "matfuse_usd" / "mesa"
        try:
            cache.mkdir(parents=True, exist_ok=True)
            os.environ.setdefault("MESA_SHADER_CACHE_DIR", str(cache))
        except OSError:  # a read-only home: Mesa falls back to its default
            pass
    return importlib.import_module("pyrender")


class _OnFirstUse:
    """Stands for the pyrender module; imports it (load_pyrender) at the first attribute used."""

    def __getattr__(self, name):
        return getattr(load_pyrender(), name)


pyrender = _OnFirstUse()
