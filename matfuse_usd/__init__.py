"""matfuse_usd: MatFuse-generated PBR materials for USD pipelines."""

import importlib

from .version import __version__

try:
    from .usd import schema as _schema
except ImportError:  # no usd-core: the model and training code still work without USD
    _schema = None
else:
    _schema.register()  # before any stage is opened: USD ignores schema plug-ins registered later

# Read on first use (PEP 562), so that a command that needs none of them (`matfuse-usd --help`)
# does not pay for numpy, OpenImageIO or USD.
_LAZY = {"MAP_NAMES": "maps", "MaterialMaps": "maps", "MaterialRequest": "request", "JobOptions": "options",
         "Delivery": "delivery", "generate_scene": "generate", "run_batch": "batch"}

__all__ = ["MAP_NAMES", "Delivery", "JobOptions", "MaterialMaps", "MaterialRequest", "__version__", "generate_scene",
           "run_batch"]


def __getattr__(name: str):
    if name not in _LAZY:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)


def __dir__():
    return sorted({*globals(), *_LAZY})
