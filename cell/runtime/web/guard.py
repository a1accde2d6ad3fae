"""Only files inside a served run directory are served.

A request names a file by its path relative to the run directory. Refused: an absolute path, a
path with a ``..`` part (or a backslash or NUL), and any path that, once its symlinks are
resolved, lies outside the run directory; only regular files are served.
"""

from __future__ import annotations

from pathlib import Path, PurePosixPath


def inside(run_dir: Path, relative: str) -> Path | None:
    """The file ``relative`` names inside ``run_dir``, resolved; None where it is refused or is no file."""
    if not relative or "\\" in relative or "\x00" in relative:
        return None
    pure = PurePosixPath(relative)
    if pure.is_absolute() or any(part in ("..", "") for part in relative.split("/")):
        return None
    try:
        root = run_dir.resolve(strict=True)
        target = (root / pure).resolve(strict=True)
    except (OSError, RuntimeError):  # missing, or a symlink loop
        return None
    if not target.is_relative_to(root) or not target.is_file():
        return None
    return target
