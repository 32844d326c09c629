"""Checks of option values given as text, shared by the options' fields and the command line.

Each `whole_number(...)`, `real_number(...)`, ... returns a function from text to the value that
raises ValueError with a one-line reason (the command line shows it after the flag's name)."""

from __future__ import annotations

import argparse
import math
import re
import unicodedata
from pathlib import Path


def whole_number(lo: int, hi: int | None = None, multiple: int = 1):
    """A whole number in lo..hi (and a multiple of `multiple`)."""
    def parse(text) -> int:
        try:
            value = int(text)
        except ValueError:
            raise ValueError(f"expected a whole number, got {text!r}") from None
        if value < lo or (hi is not None and value > hi):
            raise ValueError(f"{value} is not in {lo}..{hi}" if hi is not None else f"{value} is below {lo}")
        if value % multiple:
            below, above = value - value % multiple, value - value % multiple + multiple
            raise ValueError(f"{value} is not a multiple of {multiple} (try {below} or {above})")
        return value
    return parse


def real_number(lo: float, hi: float, open_low: bool = False):
    """A finite number in lo..hi (above lo when `open_low`)."""
    def parse(text) -> float:
        try:
            value = float(text)
        except ValueError:
            raise ValueError(f"expected a number, got {text!r}") from None
        if not math.isfinite(value) or not lo <= value <= hi or (open_low and value == lo):
            span = f"above {lo:g} and at most {hi:g}" if open_low else f"in {lo:g}..{hi:g}"
            raise ValueError(f"{text} is not a finite number {span}")
        return value
    return parse


def device(text: str) -> str:
    if re.fullmatch(r"auto|cpu|mps|cuda(:\d+)?", text):
        return text
    raise ValueError(f"{text!r} is not a device: auto, cpu, cuda, cuda:N or mps")


def model_folder(text: str) -> str:
    """'default' or a model folder (checked now, before any work); presets are random weights."""
    if text == "default":
        return text
    folder = Path(text).expanduser()
    if not (folder / "config.json").is_file():
        raise ValueError(f"{text}: not a model folder ('default', or a folder with config.json and "
                         "model.safetensors)")
    return str(folder)


def clip_folder(text: str) -> str:
    folder = Path(text).expanduser()
    if not (folder / "config.json").is_file():
        raise ValueError(f"{text}: not a saved CLIP folder (no config.json)")
    return str(folder)


def argparse_type(parse):
    """An argparse `type` from a check: its ValueError's reason becomes the flag's error (argparse
    would otherwise say only "invalid value")."""
    def run(text: str):
        try:
            return parse(text)
        except ValueError as err:
            raise argparse.ArgumentTypeError(str(err)) from None
    return run


# Never an output folder: the filesystem's own roots, and anything inside the system's folders.
SYSTEM_ROOTS = {"/", "/tmp", "/home", "/root", "/var", "/opt", "/mnt", "/media", "/srv", "/Users", "/Volumes"}
SYSTEM_TREES = ("/bin", "/boot", "/dev", "/etc", "/lib", "/lib32", "/lib64", "/proc", "/run", "/sbin", "/sys",
                "/usr", "/System", "/Library")


def is_system_folder(folder: str | Path) -> bool:
    """Whether `folder` (resolved) is a filesystem root, the home folder or inside a system folder."""
    text = Path(folder).expanduser().resolve().as_posix()
    home = Path.home().resolve().as_posix()
    return text in SYSTEM_ROOTS or text == home or any(text == t or text.startswith(t + "/") for t in SYSTEM_TREES)


def has_control_character(text: str) -> bool:
    """Whether `text` holds a control character (C0, DEL or C1: a newline, a tab, U+0080..U+009F),
    which USD refuses in an asset path."""
    return any(unicodedata.category(c) == "Cc" for c in text)
