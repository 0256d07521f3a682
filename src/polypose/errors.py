"""Errors a user can act on. The CLI prints ``str(error)`` as one line and exits with code 2.

Programmer errors (wrong shapes passed to a library function) raise ``ValueError`` instead.
"""

from __future__ import annotations

from pathlib import Path


class PolyposeError(Exception):
    """Base of every error caused by the user's input or environment.

    Parameters
    ----------
    message : str
        What is wrong.
    path : str or Path, optional
        The file at fault; named first in the message.
    fix : str, optional
        What the user should do about it.
    """

    def __init__(self, message: str, path: str | Path | None = None, fix: str | None = None):
        self.message = message
        self.path = None if path is None else Path(path)
        self.fix = fix
        text = message if self.path is None else f"{self.path}: {message}"
        if fix:
            text = f"{text} — {fix}"
        super().__init__(text)


class FileFormatError(PolyposeError):
    """A file exists but its content is not what its format requires."""


class MissingInputError(PolyposeError):
    """A file or folder the job needs does not exist."""


class CalibrationError(FileFormatError):
    """A calibration file is readable but describes impossible cameras (zero focal length, non-rotation)."""


class NobodyKeptError(PolyposeError):
    """People were detected and triangulated, but the pipeline's rules kept none of them (the message says which)."""
