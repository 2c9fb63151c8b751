"""The one exception type a user can cause. The CLI prints it without a traceback (exit 2)."""

from __future__ import annotations

from pathlib import Path


class GraphlocError(Exception):
    """A problem with the user's input: a file, a configuration key, a topic.

    ``path`` names the file and ``key`` the offending entry inside it, when known.
    """

    def __init__(self, message: str, path: str | Path | None = None, key: str | None = None):
        self.message = message
        self.path = None if path is None else str(path)
        self.key = key
        super().__init__(str(self))

    def __str__(self) -> str:
        where = ""
        if self.path:
            where = self.path
        if self.key:
            where = f"{where}: {self.key}" if where else self.key
        return f"{where}: {self.message}" if where else self.message


class ConfigError(GraphlocError):
    """A configuration file is missing, malformed, or has a bad key or value."""


class LogError(GraphlocError):
    """A log is missing, unreadable, truncated, or lacks what the configuration asks for."""
