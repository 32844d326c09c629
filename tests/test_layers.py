"""The package's layers point down (import-linter's contracts in setup.cfg), with nothing done at import."""

import ast
import configparser
import os
import re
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


RUNTIME = sorted([*(REPO / "matfuse_usd").rglob("*.py"), *(REPO / "pipeline_hooks").rglob("*.py")])
WHY_INSIDE = re.compile(r"[Ii]mport(ed|s)?\s+(lazily|inside\s+functions)")  # a module's one reason for all of its


def local_import_groups(tree: ast.Module):
    """Each run of imports inside a function (imports at most a blank line apart) -> its nodes."""
    for fn in ast.walk(tree):
        if isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
            nodes = sorted((n for n in ast.walk(fn) if isinstance(n, (ast.Import, ast.ImportFrom))),
                           key=lambda n: n.lineno)
            group = []
            for node in nodes:
                if group and node.lineno > group[-1].end_lineno + 2:
                    yield group
                    group = []
                group.append(node)
            if group:
                yield group


def test_each_import_inside_a_function_says_why():
    """An import inside a function (to keep a host's or a command's start light, or an optional
    library optional) says why: a comment on its line or the line above, or its module's docstring
    for all of them. Stdlib and the package's own light modules go at the top."""
    unexplained = set()
    for path in RUNTIME:
        text = path.read_text()
        tree, lines = ast.parse(text), text.splitlines()
        if WHY_INSIDE.search(ast.get_docstring(tree) or ""):
            continue
        for group in local_import_groups(tree):
            span = lines[max(group[0].lineno - 2, 0):group[-1].end_lineno]
            if not any("#" in line for line in span):
                unexplained.add(f"{path.relative_to(REPO)}:{group[0].lineno}: {lines[group[0].lineno - 1].strip()}")
    assert not unexplained, "\n".join(sorted(unexplained))


def test_no_private_names_cross_modules():
    """A name with a leading underscore is its module's own: no other module of the package imports it."""
    crossing = []
    for path in RUNTIME:
        for node in ast.walk(ast.parse(path.read_text())):
            ours = isinstance(node, ast.ImportFrom) and (node.level or (node.module or "").startswith("matfuse_usd"))
            if ours:
                crossing += [f"{path.relative_to(REPO)}:{node.lineno}: {alias.name}" for alias in node.names
                             if alias.name.startswith("_") and not alias.name.startswith("__")]
    assert not crossing, "\n".join(crossing)


SNAPSHOT = """
import logging, os, signal
def snapshot():
    handlers = {s: signal.getsignal(s) for s in signal.valid_signals() if s not in (signal.SIGKILL, signal.SIGSTOP)}
    loggers = {name: list(getattr(logger, "handlers", [])) for name, logger in logging.Logger.manager.loggerDict.items()}
    return {"environment": dict(os.environ), "signal handlers": handlers, "open files": sorted(os.listdir("/proc/self/fd")),
            "root logger": (list(logging.root.handlers), logging.root.level),
            "loggers with handlers": {name: h for name, h in loggers.items() if h}}
"""


def test_importing_the_package_and_its_hooks_changes_nothing_a_host_sees():
    """A DCC imports the hooks and the Pyblish plug-ins into its own process: its environment (which
    every process it launches inherits), signal handlers, open files and logging stay as they were.
    The snapshot is taken before anything third-party is imported, so a library's own changes count."""
    plugins = sorted((REPO / "pipeline_hooks" / "pyblish").glob("*.py"))
    code = SNAPSHOT + (
        "import runpy, sys; before = snapshot(); sys.argv = ['matfuse-usd']\n"
        "import matfuse_usd, matfuse_usd.hooks, matfuse_usd.job, matfuse_usd.batch, matfuse_usd.cli\n"
        f"for plugin in {[str(p) for p in plugins]!r}: runpy.run_path(plugin)\n"
        "import pipeline_hooks.pre_publish\n"
        "after = snapshot()\n"
        "changed = {k: (before[k], after[k]) for k in before if before[k] != after[k]}\n"
        "print('same' if not changed else f'changed: {changed}')")
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, timeout=120)
    assert run.stdout.strip() == "same", run.stdout[-3000:] + run.stderr[-3000:]
    assert len(plugins) == 4


def test_the_preview_sets_up_opengl_when_it_first_renders_not_at_import():
    """A host with its own display imports the preview modules and keeps its OpenGL: OSMesa is
    chosen when the first renderer is made (PyOpenGL fixes its platform at its first import)."""
    code = ("import os, sys, torch, trimesh, PIL.Image, OpenImageIO, cv2, pxr.Usd; "  # they set variables of their own
            "before = dict(os.environ); "
            "import matfuse_usd.preview.thumbnail as t, matfuse_usd.preview.sheet; "
            "print(dict(os.environ) == before, 'OpenGL' in sys.modules, 'pyrender' in sys.modules); "
            "t.offscreen_renderer(16); print(os.environ.get('PYOPENGL_PLATFORM'), 'OpenGL' in sys.modules)")
    env = {k: v for k, v in os.environ.items() if k != "PYOPENGL_PLATFORM"}
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, timeout=120, env=env)
    assert run.stdout.split() == ["True", "False", "False", "osmesa", "True"], run.stdout + run.stderr

def test_the_version_is_the_one_setup_cfg_installs():
    from matfuse_usd import __version__
    config = configparser.ConfigParser()
    config.read(REPO / "setup.cfg")
    assert __version__ == config["metadata"]["version"]
