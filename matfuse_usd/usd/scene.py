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
        reason = str(err).strip().splitlines()[-1].strip()
        raise SceneError(f"{path}: not a USD scene ({reason})") from None
    if stage is None:
        raise SceneError(f"{path}: not a USD scene")
    return stage
