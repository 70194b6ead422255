"""User-facing errors: each names the file and the line or key that is wrong."""
from __future__ import annotations

from pathlib import Path


class CbevError(Exception):
    """Base of every error the command line reports without a traceback."""

    def __init__(self, message: str, path: str | Path | None = None,
                 line: int | None = None, key: str | None = None) -> None:
        self.message = message
        self.path = None if path is None else str(path)
        self.line = line
        self.key = key
        super().__init__(self.__str__())

    def __str__(self) -> str:
        where = self.path or ""
        if self.line is not None:
            where += f":{self.line}"
        if self.key is not None:
            where += f" [{self.key}]" if where else f"[{self.key}]"
        return f"{where}: {self.message}" if where else self.message


class DataError(CbevError):
    """A dataset file is missing, unreadable or malformed."""


class ConfigError(CbevError):
    """The configuration has an unknown key, a wrong type or inconsistent values."""
