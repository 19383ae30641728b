"""Files written whole or not at all: to a temporary name beside the target, then renamed over it.

Checkpoints, configs, results and exports all go through :func:`replacing`, so an interrupted write leaves the old
file and no half-written one. ``tempfile.mkstemp`` creates its file with mode 0600, and the rename would keep that:
on a shared lab machine every run would be unreadable to everyone but its owner. So the file gets the mode a plain
``open(path, "w")`` would have given it (0666 less the umask) before the rename.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager


def new_mode(directory: bool = False) -> int:
    """The mode a new file (or directory) gets under the process umask."""
    mask = os.umask(0o022)  # the only way to read it is to set it
    os.umask(mask)
    return (0o777 if directory else 0o666) & ~mask


@contextmanager
def replacing(path: str | os.PathLike, suffix: str = "") -> Iterator[str]:
    """A temporary path beside ``path`` to write; on a clean exit it replaces ``path``, otherwise it is removed."""
    path = os.fspath(path)
    directory = os.path.dirname(os.path.abspath(path))
    os.makedirs(directory, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".tmp_{os.path.basename(path)}.", suffix=suffix, dir=directory)
    os.close(fd)
    try:
        yield tmp
        os.chmod(tmp, new_mode())
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)
