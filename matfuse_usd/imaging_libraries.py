"""OpenCV and OpenImageIO, imported without leaving their loaders' variables in the host's environment.

Importing `cv2` prepends its wheel's library folder to LD_LIBRARY_PATH (which, its loader notes,
only reaches child processes) and importing `OpenImageIO` sets OpenImageIO_ROOT (read to find fonts
for text rendering, which the package does not use). A DCC that imports the pipeline hooks would
pass both to every process it launches after, so the variables are put back as they were once the
libraries have loaded. Modules of the package take the two from here: `from .imaging_libraries import cv2`.
"""

import os

_before = dict(os.environ)
import cv2  # noqa: E402
import OpenImageIO as oiio  # noqa: E402

for _name in set(os.environ) - set(_before):
    del os.environ[_name]
for _name, _value in _before.items():
    if os.environ.get(_name) != _value:
        os.environ[_name] = _value
del _before

__all__ = ["cv2", "oiio"]
