"""Opening source scenes for reading: composed, payloads loaded, never saved."""

from __future__ import annotations

import os
from pathlib import Path

from pxr import Tf, Usd


class SceneError(Exception):
    """A scene that cannot be opened; the message names the file."""


def open_scene(path: str | os.PathLike) -> Usd.Stage:
    path = Path(path)
    if not path.is_file():
        raise SceneError(f"{path}: no such file")
    if not os.access(path, os.R_OK):
        raise SceneError(f"{path}: not readable")
    try:
        stage = Usd.Stage.Open(str(path.resolve()), Usd.Stage.LoadAll)
    except Tf.ErrorException as err:
        raise SceneError(f"{path}: not a USD scene ({_tf_reason(err)})") from None
    if stage is None:
        raise SceneError(f"{path}: not a USD scene")
    return stage


def _tf_reason(err: Exception) -> str:
    """The quoted message of USD's last error, without its C++ location."""
    text = " ".join(str(err).split())
    quoted = text.rsplit(" : '", 1)
    return quoted[-1].rstrip("'") if len(quoted) == 2 else text
