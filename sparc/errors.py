"""The root of every error SpaRC deploy raises on purpose.

Each package has one base under `SparcError` (model/checkpoint errors here, `sparc.calib.errors`,
`sparc.runtime.errors`, `sparc.export.errors`, `sparc.synth.errors`, `sparc.benchmarks.errors`), and its
typed errors derive from that base, so a program embedding SpaRC can catch `SparcError` alone. Messages
say what to do. Torch-free (the runtime imports it).
"""

from __future__ import annotations


class SparcError(Exception):
    """Base of all SpaRC deploy errors; the message names the file, sensor or frame and says what to do."""


class ModelError(SparcError):
    """Base of the model package's errors (configs, checkpoints, reference inference)."""
