"""Opening source scenes for reading: composed, payloads loaded, never saved.

USD prints its composition warnings (a missing sublayer, a cycle) as several raw lines on stderr,
once per stage opened. Here they are kept off the terminal and turned into one warning per file
(`composition_warnings`), and a syntax error keeps its file:line:column.
"""

from __future__ import annotations

import contextlib
import os
import re
from collections import defaultdict
from pathlib import Path

from pxr import Tf, Usd, UsdUtils

from ..errors import ArgumentError, SceneError, printable

__all__ = ["SceneError", "open_scene", "open_stage_quietly", "composition_warnings", "quiet_usd", "require_stage"]


def open_scene(path: str | os.PathLike) -> Usd.Stage:
    if not isinstance(path, (str, os.PathLike)):
        raise ArgumentError(f"open_scene: `path` must be a file path, not {type(path).__name__}")
    path = Path(path)
    if not path.is_file():
        kind = "no such file" if not (path.exists() or path.is_symlink()) else \
            "is a folder" if path.is_dir() else "not a regular file (a device or FIFO)"
        raise SceneError(f"{printable(path)}: {kind}")
    if not os.access(path, os.R_OK):
        raise SceneError(f"{printable(path)}: not readable")
    try:
        stage = open_stage_quietly(str(path.resolve()))
    except Tf.ErrorException as err:
        raise SceneError(_tf_reason(err, path)) from None
    if stage is None:
        raise SceneError(f"{printable(path)}: not a USD scene")
    return stage


def open_stage_quietly(identifier, load=Usd.Stage.LoadAll) -> Usd.Stage:
    """Usd.Stage.Open without USD's own stderr lines (read them from `composition_warnings`)."""
    with quiet_usd():
        return Usd.Stage.Open(identifier, load)


def composition_warnings(stage: Usd.Stage) -> list[str]:
    """One line per layer file with composition errors (missing sublayers, references or payloads,
    cycles), each naming the file and what failed."""
    by_file: dict[str, list[str]] = defaultdict(list)
    for error in stage.GetCompositionErrors():
        text = " ".join(str(error).split())
        introduced = re.search(r"(?:introduced by|of layer|root layer) @([^@]+)@", text)
        file = introduced.group(1) if introduced else stage.GetRootLayer().realPath
        by_file[file].append(text.removesuffix("; skipping."))
    return [printable(f"{file}: {len(msgs)} composition error(s): {'; '.join(msgs)}") for file, msgs in by_file.items()]


@contextlib.contextmanager
def quiet_usd():
    """Keep USD's diagnostics (warnings, status lines) off stderr while the block runs: a diagnostic
    delegate takes them instead of USD's printer. The process's stderr itself is never touched, so
    a host application's other threads still print."""
    delegate = UsdUtils.CoalescingDiagnosticDelegate()
    try:
        yield
    finally:
        delegate.TakeUncoalescedDiagnostics()
        del delegate  # unregisters: USD prints its own diagnostics again


def _tf_reason(err: Exception, path: Path) -> str:
    """USD's error as one line: the parser's `file:line:column: message` when there is one."""
    text = " ".join(str(err).split())
    located = re.search(r"'(/[^':]+:\d+:\d+: .*?)'\s*(?:Error in|$)", text)
    if located:
        return printable(f"not a USD scene: {_readable_parse_error(located.group(1).strip())}")
    quoted = text.rsplit(" : '", 1)
    reason = quoted[-1].rstrip("'") if len(quoted) == 2 else text
    return printable(f"{path}: not a USD scene ({reason})")


def _readable_parse_error(message: str) -> str:
    """The parser's message with its grammar's C++ type names (`...pegtl::until<...>`) put in words."""
    if "pegtl::" not in message:
        return message
    place = message.split(": parse error", 1)[0]
    quote = re.search(r"::(one|three)<'\\?(.)'>", message)  # the rule that reads up to a closing quote
    if quote:
        closing = quote.group(2) * (3 if quote.group(1) == "three" else 1)
        return f"{place}: a string is never closed (no closing {closing} after its opening one)"
    return f"{place}: the text here does not parse as USD"


def require_stage(stage, function: str) -> None:
    """USD aborts the whole process on a null stage: refuse anything but an open Usd.Stage first."""
    if not isinstance(stage, Usd.Stage):
        raise ArgumentError(f"{function}: `stage` must be an open Usd.Stage, not {type(stage).__name__}")
