"""matfuse_usd: MatFuse-generated PBR materials for USD pipelines."""

__version__ = "0.1.0"

import sys as _sys  # noqa: E402

if _sys.argv and (_sys.argv[0].endswith("matfuse-usd") or "matfuse_usd.cli" in _sys.orig_argv[:3]):
    # The command line: a Ctrl-C while USD and torch load is a clean exit, not a traceback;
    # `cli.main` puts Python's own handler back before it runs a command.
    import os as _os
    import signal as _signal

    def _interrupted_while_loading(*_):
        _sys.stderr.write("matfuse-usd: interrupted\n")
        _os._exit(130)
    _signal.signal(_signal.SIGINT, _interrupted_while_loading)

try:
    from .usd import schema as _schema
except ImportError:  # no usd-core: the model and training code still work without USD
    _schema = None
else:
    _schema.register()  # before any stage is opened: USD ignores schema plug-ins registered later

from .maps import MAP_NAMES, MaterialMaps  # noqa: E402
from .request import MaterialRequest  # noqa: E402

__all__ = ["MAP_NAMES", "MaterialMaps", "MaterialRequest", "__version__"]
