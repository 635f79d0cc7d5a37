"""Typed errors of the engine.

Every failure a user can cause (a bad file, a clip whose joints cannot be mapped, an
unreadable index) is one of these, with a message that names the file, the line where
that applies, and what is wrong. The command line and the window show ``str(error)``.
"""

from __future__ import annotations

import os

__all__ = [
    "MocapSearchError",
    "MotionFileError",
    "RoleMappingError",
    "IndexFileError",
    "IndexVersionError",
]


class MocapSearchError(Exception):
    """Base of every error the engine raises on purpose."""


class MotionFileError(MocapSearchError):
    """A motion file cannot be read or used.

    Parameters
    ----------
    path : str or os.PathLike
        The file.
    reason : str
        What is wrong, in words a user understands.
    line : int, optional
        1-based line number where the problem is, if it is on one line.
    """

    def __init__(self, path, reason: str, line: int | None = None):
        self.path = os.fspath(path) if path is not None else "<memory>"
        self.reason = reason
        self.line = line
        super().__init__(str(self))

    def __str__(self) -> str:
        where = self.path if self.line is None else f"{self.path}:{self.line}"
        return f"{where}: {self.reason}"

    def __reduce__(self):  # survive pickling across the process pool
        return (type(self), (self.path, self.reason, self.line))


class RoleMappingError(MotionFileError):
    """The eleven joint roles of the method cannot all be found in a clip's skeleton."""


class IndexFileError(MocapSearchError):
    """A library index file is missing, truncated, garbled or of another format."""

    def __init__(self, path, reason: str):
        self.path = os.fspath(path)
        self.reason = reason
        super().__init__(f"{self.path}: {reason}")

    def __reduce__(self):
        return (type(self), (self.path, self.reason))


class IndexVersionError(IndexFileError):
    """An index written in another layout (by another version of MocapSearch): rebuilt, not read."""

    def __init__(self, path, version, supported: int):
        self.version = version
        self.supported = supported
        super().__init__(path, f"index format version {version} is not the supported {supported}")

    def __reduce__(self):
        return (type(self), (self.path, self.version, self.supported))
