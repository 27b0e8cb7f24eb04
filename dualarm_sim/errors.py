"""The one exception base class of every refusal the package makes.

A refusal is bad input (a scenario key out of range, an ``--out`` that is a file, an empty
MCAP): the CLI turns any `DualArmError` into one line and exit status 2. Anything else that
escapes is an internal error (exit 1).
"""

from __future__ import annotations


class DualArmError(Exception):
    """Base of every refusal. `field` names what was refused (a dotted scenario key path
    "model.ks", a CLI option "--out", or "" when it is not one field); `str(err)` is one line."""

    def __init__(self, field: str, message: str) -> None:
        super().__init__(message)
        self.field = field
