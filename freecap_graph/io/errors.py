"""The one exception type for bad user input (files, fields, values a user supplied)."""

from __future__ import annotations

import os


class InputError(ValueError):
    """Bad user input: a file that is missing, truncated or corrupt, or a field out of range.

    The message is one line, ``"{path}: {field}: {reason}"``, so that the CLI can print it
    as is. ``field`` names the offending field or location (``"people[2].pose_keypoints_2d"``,
    ``"line 57"``).

    Attributes:
        path: the file or folder the input came from, as a string.
        field: the field, key or line inside it.
        reason: what is wrong, in words.
    """

    def __init__(self, path: str | os.PathLike, field: str, reason: str) -> None:
        self.path = os.fspath(path)
        self.field = str(field)
        self.reason = str(reason)
        super().__init__(f"{self.path}: {self.field}: {self.reason}")

    def __reduce__(self):
        # Exceptions pickle as cls(*args); args holds only the message, so spell out the
        # three fields (needed to send the error across processes, e.g. from a Dask worker).
        return (type(self), (self.path, self.field, self.reason))
