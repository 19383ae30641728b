"""Publishing a file written whole under a temporary name.

Checkpoints, configs, results and exports are written to a temp file beside their target and renamed over it, so
an interrupted write never leaves half a file. ``tempfile.mkstemp`` creates that file with mode 0600, and the
rename keeps it: on a shared lab machine the run would be unreadable to everyone but its owner. :func:`publish`
gives the file the mode a plain ``open(path, "w")`` would have given it (0666 less the umask) before the rename.
"""

from __future__ import annotations

import os


def _current_umask() -> int:
    mask = os.umask(0o022)  # the only way to read it is to set it
    os.umask(mask)
    return mask


def publish(tmp: str | os.PathLike, path: str | os.PathLike) -> None:
    """Give ``tmp`` the mode of a newly created file, then rename it to ``path`` (atomic on one filesystem)."""
    os.chmod(tmp, 0o666 & ~_current_umask())
    os.replace(tmp, path)
