"""Output paths of the command-line tools, checked before any work is done.

A run that only fails when it writes its results loses them (``tpsm stress`` runs for
minutes), so each command checks its output path first and turns an unusable one into a
:class:`~tpsm_envs.errors.ConfigurationError` naming the option. The checks leave
nothing behind: a command that then fails on another argument leaves no empty folder.
Whether a folder can be written is tried (a temporary folder is made in it and removed):
``os.access`` alone says yes where root may write by permission but nothing can be made
(``/proc``, some mounts), and the run then failed at its end.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

from tpsm_envs.errors import ConfigurationError

__all__ = ["check_output_dir", "check_output_file", "prepare_output_dir"]


def _writable(p: Path) -> bool:
    """Whether something can be made in the existing folder ``p`` (tried, then removed)."""
    if not os.access(p, os.W_OK | os.X_OK):
        return False
    try:
        probe = tempfile.mkdtemp(prefix=".tpsm-write-check-", dir=p)
    except OSError:
        return False
    os.rmdir(probe)
    return True


def check_output_dir(path: str | os.PathLike[str], option: str = "--out") -> Path:
    """Check that the folder ``path`` exists and is writable, or can be created.

    Nothing is left behind: the nearest existing ancestor must be a folder in which a
    temporary folder can be made (and is then removed).

    Args:
        path: The output folder.
        option: How the user gave it, for the error message.

    Returns:
        ``path`` as a :class:`~pathlib.Path`.

    Raises:
        ConfigurationError: ``path`` is empty, a file or not writable, or an
            ancestor that would hold it is a file or not writable.
    """
    if not str(path).strip():
        raise ConfigurationError(option, "is empty: give a folder (e.g. results)")
    p = Path(path)
    if p.exists():
        if not p.is_dir():
            raise ConfigurationError(option, f"{str(p)!r} is a file, not a folder")
        if not _writable(p):
            raise ConfigurationError(option, f"the folder {str(p)!r} is not writable")
        return p
    base = p.absolute().parent
    while not base.exists() and base.parent != base:
        base = base.parent
    if not base.is_dir():
        raise ConfigurationError(option, f"cannot create the folder {str(p)!r}: {str(base)!r} is a file")
    if not _writable(base):
        raise ConfigurationError(option, f"cannot create the folder {str(p)!r}: {str(base)!r} is not writable")
    return p


def check_output_file(path: str | os.PathLike[str], option: str = "--out") -> Path:
    """Check that the file ``path`` can be written (its folder may not exist yet).

    Args:
        path: The output file (an existing file is overwritten later).
        option: How the user gave it, for the error message.

    Returns:
        ``path`` as a :class:`~pathlib.Path`.

    Raises:
        ConfigurationError: ``path`` is empty, a folder or a read-only file, or its
            folder cannot be created or written (:func:`check_output_dir`).
    """
    if not str(path).strip():
        raise ConfigurationError(option, "is empty: give a file name (e.g. stress.json)")
    p = Path(path)
    if p.is_dir():
        raise ConfigurationError(option, f"{str(p)!r} is a folder; give a file name, e.g. {str(p / 'stress.json')!r}")
    check_output_dir(p.parent, option)
    if p.exists() and not os.access(p, os.W_OK):
        raise ConfigurationError(option, f"the file {str(p)!r} is not writable")
    return p


def prepare_output_dir(path: str | os.PathLike[str], option: str = "--out") -> Path:
    """:func:`check_output_dir`, then create the folder (and its parents).

    Raises:
        ConfigurationError: As :func:`check_output_dir`, or the creation failed.
    """
    p = check_output_dir(path, option)
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigurationError(option, f"cannot create the folder {str(p)!r}: {exc.strerror or exc}") from None
    return p
