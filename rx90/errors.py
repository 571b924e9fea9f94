"""The project's own error type: one line naming the file, the field and what was expected.

The CLI turns every :class:`Rx90Error` into that line on stderr and exit status 2; any other
exception is a bug.
"""

from __future__ import annotations

from pathlib import Path


class Rx90Error(Exception):
    """Bad input or an impossible request, with enough context for a one-line message.

    Parameters
    ----------
    message:
        What is wrong and what was expected.
    file:
        The offending file, if any.
    field:
        The offending field (config key path, column name, attribute), if any.
    """

    def __init__(self, message: str, *, file: str | Path | None = None, field: str | None = None):
        self.message = message
        self.file = None if file is None else str(file)
        self.field = field
        super().__init__(self.one_line())

    def one_line(self) -> str:
        parts = []
        if self.file:
            parts.append(self.file)
        if self.field:
            parts.append(self.field)
        prefix = ": ".join(parts)
        text = f"{prefix}: {self.message}" if prefix else self.message
        return " ".join(text.split())  # never more than one line


class ConfigError(Rx90Error):
    """A config file (robot, seam, experiment) that does not validate."""


class ArtefactError(Rx90Error):
    """An artefact that is missing, corrupt, of another schema or lacking columns."""
