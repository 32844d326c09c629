"""Registers the codeless `MatFuseRequestAPI` schema with USD's plug-in registry.

USD reads schema plug-ins only until its schema registry is first used; a plug-in
registered after that is silently ignored. `import matfuse_usd` therefore registers it.
"""

from __future__ import annotations

from pathlib import Path

from pxr import Plug

SCHEMA_NAME = "MatFuseRequestAPI"
NAMESPACE = "matfuse"

_PACKAGE = Path(__file__).resolve().parents[1]
# Installed: matfuse_usd/schemas (setup.cfg maps the repo's schemas/ there); source checkout: ../schemas.
_CANDIDATES = (_PACKAGE / "schemas", _PACKAGE.parent / "schemas")


def plugin_dir() -> Path:
    for folder in _CANDIDATES:
        if (folder / "plugInfo.json").is_file():
            return folder
    raise FileNotFoundError(f"matfuse_usd: schema plug-in not found in {', '.join(map(str, _CANDIDATES))}")


def register() -> None:
    """Idempotent; safe to call from hooks that cannot be sure the package was imported first."""
    Plug.Registry().RegisterPlugins(str(plugin_dir()))


def is_registered() -> bool:
    from pxr import Usd  # the schema registry: read when asked, not at the package's import
    return bool(Usd.SchemaRegistry().FindAppliedAPIPrimDefinition(SCHEMA_NAME))
