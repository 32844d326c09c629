"""A thumbnail renderer in a process of its own, started before the model loads.

A cold `generate` spends its first seconds importing torch and loading the model, on one core;
the thumbnail's renderer (pyrender, trimesh, SciPy, PyOpenGL: about a second of imports) would
then load after the maps are written. Started first, it loads on the other core meanwhile and
renders the output as soon as it is written (the command line's own interpreter runs it):

    with renderer_started():          # the command line's generate
        ...                           # torch, the model, the maps, the layers
        thumbnail_for_output(output)  # rendered by the started process, registered here

The process only renders and writes the picture (atomically, as every file is written); if it
is stopped mid-write, this process removes its temporary. A scene with nothing to picture comes
back as the ThumbnailError it is; anything else the process cannot do (it failed to start or to
import) is left to this process, which renders as it would have without it and reports what
fails as it always has.
"""

from __future__ import annotations

import contextlib
import json
import signal
import subprocess
import sys
from pathlib import Path

from ..textures import temp_path
from .registration import ThumbnailError

_started: subprocess.Popen | None = None
# The same package as this process's, wherever it was imported from (an install or a checkout)
_SERVE = (f"import sys; sys.path.insert(0, {str(Path(__file__).resolve().parents[2])!r}); "
          "from matfuse_usd.preview.renderer_process import _serve; raise SystemExit(_serve())")


@contextlib.contextmanager
def renderer_started(enabled: bool = True):
    """A renderer process for the block's thumbnail, stopped when the block ends."""
    global _started
    if not enabled or _started is not None:
        yield
        return
    try:
        _started = subprocess.Popen([sys.executable, "-P", "-c", _SERVE], stdin=subprocess.PIPE,
                                    stdout=subprocess.PIPE, text=True)
    except OSError:  # no process: the thumbnail is rendered here
        yield
        return
    try:
        yield
    finally:
        process, _started = _started, None
        if process.poll() is None:
            process.kill()
        process.wait()
        for stream in (process.stdin, process.stdout):
            with contextlib.suppress(OSError):
                stream.close()


def render_started(scene: Path, image: Path, size: int) -> bool:
    """Render `scene` into `image` in the started process -> True once written; False where no
    process runs or it cannot (the caller renders). Raises ThumbnailError as the scene's render would."""
    process = _started
    if process is None or process.poll() is not None:
        return False
    reply = None
    try:
        process.stdin.write(json.dumps({"scene": str(scene), "out": str(image), "size": size}) + "\n")
        process.stdin.flush()
        reply = json.loads(process.stdout.readline() or "null")
    except (OSError, ValueError):
        pass
    finally:
        if not isinstance(reply, dict):  # no answer (stopped, or this process interrupted): nothing of its stays
            process.kill()
            process.wait()
            temp_path(image, pid=process.pid).unlink(missing_ok=True)
    if not isinstance(reply, dict):
        return False
    if "thumbnail_error" in reply:
        raise ThumbnailError(reply["thumbnail_error"])
    return reply.get("written") is True


def _serve() -> int:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C reaches the whole group: the parent stops this one
    # Here, not at the top: the parent imports this module for `renderer_started` and must not load the renderer
    from .gl import load_pyrender
    from .thumbnail import write_thumbnail
    try:
        load_pyrender()  # what this process is for: loaded before the first request comes
    except Exception:  # noqa: BLE001 (the parent renders, and reports it)
        pass
    for line in sys.stdin:
        job = json.loads(line)
        try:
            write_thumbnail(job["scene"], job["out"], job["size"])  # the file written whole or not at all
            reply = {"written": True}
        except ThumbnailError as err:
            reply = {"thumbnail_error": str(err)}
        except Exception:  # noqa: BLE001 (rendered again by the parent, which reports it)
            reply = {"written": False}
        print(json.dumps(reply), flush=True)
    return 0
