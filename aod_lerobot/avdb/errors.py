"""The one error type of the scene layer."""

from __future__ import annotations

from pathlib import Path

from aod_lerobot.errors import AODInputError


class AVDBFormatError(AODInputError):
    """A scan folder does not follow the AVDB layout.

    The message always names the file, and where it applies the image (record) and the field, so
    that a user can open the file and find the bad entry without a debugger.
    """

    def __init__(
        self,
        file: str | Path,
        message: str,
        *,
        image: str | None = None,
        field: str | None = None,
    ) -> None:
        self.file = str(file)
        self.image = image
        self.field = field
        self.reason = message
        where = [f"file {self.file}"]
        if image is not None:
            where.append(f"image {image}")
        if field is not None:
            where.append(f"field {field!r}")
        super().__init__(f"{', '.join(where)}: {message}")
