"""Output paths of the command-line tools, checked before any work is done.

A run that only fails when it writes its results loses them (``tpsm stress`` runs for
minutes), so each command prepares its output folder first and turns an unusable path
into a :class:`~tpsm_envs.errors.ConfigurationError` naming the option.
"""

from __future__ import annotations

import os
from pathlib import Path

from tpsm_envs.errors import ConfigurationError

__all__ = ["prepare_output_dir", "prepare_output_file"]


def prepare_output_dir(path: str | os.PathLike[str], option: str = "--out") -> Path:
    """Create the folder ``path`` (and its parents) now, and check that it is writable.

    Args:
        path: The output folder.
        option: How the user gave it, for the error message.

    Returns:
        ``path`` as a :class:`~pathlib.Path`.

    Raises:
        ConfigurationError: ``path`` is a file, cannot be created, or is not writable.
    """
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise ConfigurationError(option, f"{str(p)!r} is a file, not a folder")
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ConfigurationError(option, f"cannot create the folder {str(p)!r}: {exc.strerror or exc}") from None
    if not os.access(p, os.W_OK | os.X_OK):
        raise ConfigurationError(option, f"the folder {str(p)!r} is not writable")
    return p


def prepare_output_file(path: str | os.PathLike[str], option: str = "--out") -> Path:
    """Check that the file ``path`` can be written, creating its folder now.

    Args:
        path: The output file (an existing file is overwritten later).
        option: How the user gave it, for the error message.

    Returns:
        ``path`` as a :class:`~pathlib.Path`.

    Raises:
        ConfigurationError: ``path`` is a folder, or its folder cannot be created or
            written, or the file exists and is read-only.
    """
    p = Path(path)
    if p.is_dir():
        raise ConfigurationError(option, f"{str(p)!r} is a folder; give a file name, e.g. {str(p / 'stress.json')!r}")
    prepare_output_dir(p.parent, option)
    if p.exists() and not os.access(p, os.W_OK):
        raise ConfigurationError(option, f"the file {str(p)!r} is not writable")
    return p
