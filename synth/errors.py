"""Errors of the recording generator (`sparc.synth`): one base under `sparc.errors.SparcError`."""

from __future__ import annotations

from sparc.errors import SparcError


class SynthError(SparcError):
    """Base of the generator's errors; the message names the argument or file and says what to do."""


class RecordingArgumentError(SynthError, ValueError):
    """`make_recording` was asked for an impossible size (no scenes, or fewer than one frame)."""


class ImageEncodeError(SynthError):
    """OpenCV could not encode a rendered camera image as JPEG."""
