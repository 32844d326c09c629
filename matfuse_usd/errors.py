"""The package's error types. Each `str()` is one printable line naming the file, the prim and the
attribute it concerns; the CLI prints them as they are.

    MatfuseError          anything the package reports to its user
      RequestError        one invalid or failed material request (the other requests go on)
      SceneError          a source scene that cannot be opened
      OutputError         an output folder that cannot take this run (refused before any work, or
                          a write that failed: the previous output is left as it was)
      UsageError          a bad option value or combination, refused before any work (exit 2)
      ArgumentError       an API call given a wrong value (None for a stage, glTF for a layer, ...)
    Terminated            SIGTERM in the command line (a BaseException, as KeyboardInterrupt is)
"""

from __future__ import annotations

import signal


def printable(text: object) -> str:
    """`text` on one line: control characters (newlines, terminal escapes) shown as escapes."""
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in str(text))


class MatfuseError(Exception):
    """Base of every error the package reports; `str()` is one printable line."""

    def __str__(self) -> str:
        return printable(super().__str__())


class RequestError(MatfuseError, ValueError):
    """An invalid request; `str()` is one line naming the file, the prim and the attribute."""

    def __init__(self, message: str, *, file: str = "", prim: str = "", attribute: str = ""):
        self.file, self.prim, self.attribute, self.reason = file, prim, attribute, message
        where = ": ".join(part for part in (file, prim, attribute) if part)
        super().__init__(f"{where}: {message}" if where else message)

    def at(self, **where) -> "RequestError":
        """The same error with the parts that were not known where it was raised filled in."""
        parts = {"file": self.file, "prim": self.prim, "attribute": self.attribute}
        parts.update({k: v for k, v in where.items() if v and not parts[k]})
        return RequestError(self.reason, **parts)


class SceneError(MatfuseError):
    """A scene that cannot be opened; the message names the file (and line:column for syntax errors)."""


class OutputError(MatfuseError):
    """An output folder or file that cannot take this run; the message names it. `refused`: found
    before any work was done (a usage error, exit 2), else a write that failed (exit 1)."""

    def __init__(self, message: str, refused: bool = False):
        super().__init__(message)
        self.refused = refused


class UsageError(MatfuseError, ValueError):
    """A bad option value or combination (a flag, a training config), refused before any work (exit 2)."""


class ArgumentError(MatfuseError, TypeError, ValueError):
    """An API function given a wrong value (of the wrong kind, or one it cannot take); the message
    names the function and argument."""


class Terminated(BaseException):
    """SIGTERM (a scheduler cancelling a task, `kill`), raised where the command is, as Ctrl-C is:
    every write under way removes its temporaries and this run's files on the way out."""


def raise_on_sigterm() -> None:
    """SIGTERM as Terminated, for the command line and its batch workers only: imported by a host,
    the package leaves SIGTERM to it."""
    def terminate(signum, frame):
        raise Terminated()
    signal.signal(signal.SIGTERM, terminate)
