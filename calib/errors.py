"""calib/'s errors: its base, and the one it raises, a calibration that cannot be made a valid transform."""

from __future__ import annotations

from sparc.errors import SparcError


class CalibError(SparcError):
    """Base of sparc.calib's errors."""


class CalibrationError(CalibError, ValueError):
    """A malformed calibration (non-unit quaternion, NaN, wrong shape, missing intrinsics).

    Keyword fields say where it came from; `sensor` is always set by calib/, `file` and `frame` are
    filled in by the reader that knows them (see `with_context`).
    """

    action = "fix the calibrated_sensor / ego_pose record of this sensor (or drop the sensor) and rerun"

    def __init__(
        self, reason: str, *, sensor: str | None = None, file: str | None = None, frame: str | None = None
    ) -> None:
        self.reason, self.sensor, self.file, self.frame = reason, sensor, file, frame
        ValueError.__init__(self, self._message())

    def _message(self) -> str:
        where = f"sensor {self.sensor or '?'}, file {self.file or '-'}, frame {self.frame or '-'}"
        return f"calibration error: {self.reason} [{where}]; {self.action}"

    def with_context(
        self, *, sensor: str | None = None, file: str | None = None, frame: str | None = None
    ) -> CalibrationError:
        """A copy of this error with the missing location fields filled in."""
        return type(self)(
            self.reason, sensor=self.sensor or sensor, file=self.file or file, frame=self.frame or frame
        )
