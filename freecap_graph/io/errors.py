"""The one exception type for bad user input: it names the file and the field."""

from __future__ import annotations

import os


class InputError(ValueError):
    """Malformed user input (file, manifest field, config key).

    The CLI turns it into a one-line message and exit code 2, never a traceback.
    """

    def __init__(self, path: str | os.PathLike, field: str, reason: str):
        self.path = str(path)
        self.field = field
        self.reason = reason
        super().__init__(f"{self.path}: {field}: {reason}")
