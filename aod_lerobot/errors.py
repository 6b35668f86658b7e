"""The project's input errors: what a user can fix (a file, a record, a field, a name).

The CLI prints these as one line and exits 2; anything else is a bug and keeps its traceback.
"""

from __future__ import annotations


class AODInputError(ValueError):
    """Bad input: the message names the file, the record and the field where they apply."""


class UnknownNameError(AODInputError, KeyError):
    """A name (scan, image, target, split part) that does not exist; the message lists valid ones."""

    def __str__(self) -> str:  # KeyError would quote the whole message
        return str(self.args[0]) if self.args else ""


class ConfigFieldError(Exception):
    """A config field refused while the config is built (its `__post_init__`). Deliberately not a
    ValueError: draccus turns those into "Couldn't instantiate class ...", dropping the message that
    names the field; any other exception's message reaches lerobot-train's and lerobot-eval's error."""
