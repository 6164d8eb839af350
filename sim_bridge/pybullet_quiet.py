"""``pybullet``, imported without the build-time banner it writes to stderr.

The banner ("pybullet build time: ...") is the first line on stderr of every process importing
pybullet; a node that refuses its parameters must say why in one line. Nothing else of pybullet's
output is hidden: only the import itself runs with file descriptor 2 on /dev/null.
"""

from __future__ import annotations

import os
import sys
from types import ModuleType


def _import_quietly() -> ModuleType:
    if "pybullet" in sys.modules:
        return sys.modules["pybullet"]
    sys.stderr.flush()
    saved = os.dup(2)
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 2)
        import pybullet
    finally:
        os.dup2(saved, 2)
        os.close(saved)
        os.close(devnull)
    return pybullet


p = _import_quietly()
