"""Output paths checked before any work: a run or a reproduction never fails at its end on `--out`.

Each check raises :class:`~fltve_lab.errors.ConfigurationError` with one line naming the path,
the problem and what would be accepted.
"""

from __future__ import annotations

import os
from pathlib import Path

from fltve_lab.errors import ConfigurationError

__all__ = ["TRACE_SUFFIXES", "check_output_file", "check_output_folder"]

TRACE_SUFFIXES = (".csv", ".npz")
"""File types `fltve-lab run --out` writes."""


def _nearest_existing(path: Path) -> Path:
    for candidate in (path, *path.parents):
        if candidate.exists():
            return candidate
    return Path(".")


def check_output_file(path: Path, *, flag: str = "--out", suffixes: tuple[str, ...] = TRACE_SUFFIXES) -> None:
    """A file that can be written: known suffix, existing writable folder, not a folder itself.

    Raises:
        ConfigurationError: Otherwise, naming the problem and the valid choices.
    """
    if path.suffix not in suffixes:
        raise ConfigurationError(f"{flag} must end in {' or '.join(suffixes)}, got {path.name!r}")
    if path.is_dir():
        raise ConfigurationError(f"{flag} {path} is a folder; give a file name ending in {' or '.join(suffixes)}")
    folder = path.parent
    if not folder.is_dir():
        raise ConfigurationError(f"{flag} {path}: folder {folder} does not exist; create it or choose an existing folder")
    if not os.access(folder, os.W_OK | os.X_OK) or (path.exists() and not os.access(path, os.W_OK)):
        raise ConfigurationError(f"{flag} {path} is not writable; choose a file in a folder you can write to")


def check_output_folder(path: Path, *, flag: str = "--out") -> None:
    """A folder that exists and is writable, or can be created (its nearest existing parent is writable).

    Raises:
        ConfigurationError: ``path`` is a file, or not writable / not creatable.
    """
    if path.exists() and not path.is_dir():
        raise ConfigurationError(f"{flag} {path} exists and is not a folder; give a new or existing folder")
    existing = _nearest_existing(path)
    if not existing.is_dir():
        raise ConfigurationError(f"{flag} {path}: {existing} is a file, so the folder cannot be created; give another folder")
    if not os.access(existing, os.W_OK | os.X_OK):
        raise ConfigurationError(f"{flag} {path}: {existing} is not writable; give a folder you can write to")
