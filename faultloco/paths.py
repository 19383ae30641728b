"""Where the repository's data folders live.

``REPO_ROOT`` is the checkout that holds ``robots/`` and ``configs/``. It defaults to the folder above this
package and can be overridden with the environment variable ``FAULTLOCO_ROOT`` (read at import time), e.g.
for an installed package that runs outside the checkout.

The constants are plain paths and are not checked at import; use :func:`robot_file` / :func:`config_file`
(or :func:`require`) to get a path that is guaranteed to exist, with a clear ``FileNotFoundError`` otherwise.
"""

from __future__ import annotations

import os
from pathlib import Path

__all__ = [
    "REPO_ROOT",
    "ROBOTS_DIR",
    "CONFIGS_DIR",
    "GO2_XML",
    "require",
    "robot_file",
    "config_file",
]

_ENV_VAR = "FAULTLOCO_ROOT"


def _default_root() -> Path:
    env = os.environ.get(_ENV_VAR)
    if env:
        return Path(env).expanduser().resolve()
    return Path(__file__).resolve().parent.parent


REPO_ROOT: Path = _default_root()
ROBOTS_DIR: Path = REPO_ROOT / "robots"
CONFIGS_DIR: Path = REPO_ROOT / "configs"
GO2_XML: Path = ROBOTS_DIR / "go2" / "go2.xml"


def require(path: str | os.PathLike, what: str = "file") -> Path:
    """Return ``path`` as a Path if it exists, else raise a FileNotFoundError that says where we looked."""
    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(
            f"faultloco: {what} not found: {p} (REPO_ROOT={REPO_ROOT}; set {_ENV_VAR} to the checkout that "
            f"holds robots/ and configs/ if the package runs from elsewhere)"
        )
    return p


def robot_file(*parts: str) -> Path:
    """A file under ``robots/``, e.g. ``robot_file("go2", "go2.xml")``; must exist."""
    return require(ROBOTS_DIR.joinpath(*parts), "robot file")


def config_file(*parts: str) -> Path:
    """A file under ``configs/``, e.g. ``config_file("tasks", "go2_flat.yaml")``; must exist."""
    return require(CONFIGS_DIR.joinpath(*parts), "config file")
