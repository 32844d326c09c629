"""matfuse_usd: MatFuse-generated PBR materials for USD pipelines."""

from .version import __version__

try:
    from .usd import schema as _schema
except ImportError:  # no usd-core: the model and training code still work without USD
    _schema = None
else:
    _schema.register()  # before any stage is opened: USD ignores schema plug-ins registered later

from .maps import MAP_NAMES, MaterialMaps  # noqa: E402
from .request import MaterialRequest  # noqa: E402

__all__ = ["MAP_NAMES", "MaterialMaps", "MaterialRequest", "__version__"]
