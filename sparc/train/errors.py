"""The training package's typed error (one base under sparc.errors.ModelError)."""

from __future__ import annotations

from sparc.errors import ModelError


class TrainError(ModelError):
    """Training cannot start or must stop: bad data, a split or checkpoint that does not fit, a NaN/inf
    loss. The message names the file, split, step or loss term and says what to do."""
