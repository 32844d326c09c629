"""The package's layers point down (import-linter's contracts in setup.cfg), with nothing done at import."""

import configparser
import os
import subprocess
import sys
from pathlib import Path

import pytest

from .conftest import REPO

pytestmark = pytest.mark.end_to_end  # not in `make test-quick`


def test_import_contracts_are_kept():
    """Layers (cli -> front doors -> job -> usd writer -> delivery -> preview -> usd readers -> model
    -> core), the runtime apart from the lab, the prompt reader apart from torch and USD, and the model apart
    from USD."""
    lint = Path(sys.executable).with_name("lint-imports")
    run = subprocess.run([str(lint), "--config", "setup.cfg", "--no-cache"], capture_output=True, text=True,
                         cwd=REPO, timeout=300)
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr
    assert run.stdout.count("KEPT") == 4 and "BROKEN" not in run.stdout


def test_importing_the_package_changes_nothing_in_the_process():
    """No signal handler, no environment variable, no stderr redirect at import, for the
    package and the modules a host uses (the renderer sets OpenGL's platform when it loads)."""
    code = ("import os, signal, sys; import OpenImageIO, cv2, pxr.Usd; "  # libraries that set variables of their own
            "before = (signal.getsignal(signal.SIGINT), dict(os.environ), os.fstat(2).st_ino); "
            "sys.argv = ['matfuse-usd']; "
            "import matfuse_usd, matfuse_usd.hooks, matfuse_usd.job, matfuse_usd.batch, matfuse_usd.cli; "
            "after = (signal.getsignal(signal.SIGINT), dict(os.environ), os.fstat(2).st_ino); "
            "print('same' if before == after else f'changed: {set(after[1].items()) ^ set(before[1].items())}')")
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, timeout=120)
    assert run.stdout.strip() == "same", run.stdout + run.stderr



def test_the_preview_sets_up_opengl_when_it_first_renders_not_at_import():
    """A host with its own display imports the preview modules and keeps its OpenGL: OSMesa is
    chosen when the first renderer is made (PyOpenGL fixes its platform at its first import)."""
    code = ("import os, sys, torch, trimesh, PIL.Image, OpenImageIO, cv2, pxr.Usd; "  # they set variables of their own
            "before = dict(os.environ); "
            "import matfuse_usd.preview.thumbnail as t, matfuse_usd.preview.sheet; "
            "print(dict(os.environ) == before, 'OpenGL' in sys.modules, 'pyrender' in sys.modules); "
            "t._renderer(16); print(os.environ.get('PYOPENGL_PLATFORM'), 'OpenGL' in sys.modules)")
    env = {k: v for k, v in os.environ.items() if k != "PYOPENGL_PLATFORM"}
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, timeout=120, env=env)
    assert run.stdout.split() == ["True", "False", "False", "osmesa", "True"], run.stdout + run.stderr

def test_the_version_is_the_one_setup_cfg_installs():
    from matfuse_usd import __version__
    config = configparser.ConfigParser()
    config.read(REPO / "setup.cfg")
    assert __version__ == config["metadata"]["version"]
