"""What a nuScenes-format sample_data record refers to, checked: its calibration, pose and time.

`SampleDataRecords` looks up a record's calibrated_sensor and ego_pose, turns them into float64 4x4
transforms once per record (cached by token) and checks its timestamp against its frame's; every
missing or broken record is a typed error (CalibrationInputError, SensorTimeError) naming the table
file, the sensor and the frame.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from sparc.calib import CalibrationError, check_intrinsic, make_transform
from sparc.runtime.io.errors import CalibrationInputError, SensorTimeError, TimestampOrderError
from sparc.runtime.io.frame import Frame


class SampleDataRecords:
    """calib / pose: calibrated_sensor and ego_pose records by token; table_path(name): a table's file
    (for the errors)."""

    def __init__(self, calib: dict[str, dict], pose: dict[str, dict], table_path: Callable[[str], str]):
        self.calib, self.pose, self.table_path = calib, pose, table_path
        self._cache: dict[tuple[str, str], np.ndarray] = {}

    def calib_record(self, sd: dict, channel: str, frame: Frame) -> dict:
        """The calibrated_sensor record of sample_data `sd`."""
        cs = self.calib.get(sd.get("calibrated_sensor_token", ""))
        if cs is None:
            raise CalibrationInputError(
                f"calibrated_sensor {sd.get('calibrated_sensor_token')!r} of sample_data "
                f"{sd['token']} is missing",
                sensor=channel,
                file=self.table_path("calibrated_sensor"),
                frame=frame.label,
            )
        return cs

    def intrinsic(self, cs: dict, channel: str, frame: Frame) -> np.ndarray:
        """The checked 3x3 camera intrinsic of calibrated_sensor record `cs`."""
        try:
            return check_intrinsic(cs.get("camera_intrinsic"), sensor=channel)
        except CalibrationError as err:
            raise CalibrationInputError.from_calib(
                err, file=self.table_path("calibrated_sensor"), frame=frame.label
            ) from err

    def sensor2ego(self, sd: dict, channel: str, frame: Frame) -> np.ndarray:
        """4x4 sensor -> ego of sample_data `sd`."""
        return self._transform("calibrated_sensor", self.calib_record(sd, channel, frame), channel, frame)

    def ego2global(self, sd: dict, channel: str, frame: Frame) -> np.ndarray:
        """4x4 ego -> global at sample_data `sd`'s time."""
        pose = self.pose.get(sd.get("ego_pose_token", ""))
        if pose is None:
            raise CalibrationInputError(
                f"ego_pose {sd.get('ego_pose_token')!r} of sample_data {sd['token']} is missing",
                sensor=channel,
                file=self.table_path("ego_pose"),
                frame=frame.label,
            )
        return self._transform("ego_pose", pose, channel, frame)

    def _transform(self, table: str, rec: dict, channel: str, frame: Frame) -> np.ndarray:
        key = (table, rec["token"])
        if key not in self._cache:
            try:
                self._cache[key] = make_transform(rec.get("rotation"), rec.get("translation"), sensor=channel)
            except CalibrationError as err:
                where = f"{self.table_path(table)} (token {rec['token']})"
                raise CalibrationInputError.from_calib(err, file=where, frame=frame.label) from err
        return self._cache[key]

    def check_time(self, sd: dict, channel: str, frame: Frame, bound_us: int) -> None:
        """SensorTimeError when the record's timestamp is more than bound_us from the frame's time
        (a keyframe either way; an older sweep only older, and not after the frame)."""
        try:
            ts = int(sd["timestamp"])
        except (KeyError, TypeError, ValueError):
            ts = None
        if ts is None:
            raise SensorTimeError(
                f"sample_data {sd.get('token')} has no integer timestamp ({sd.get('timestamp')!r})",
                sensor=channel,
                file=self.table_path("sample_data"),
                frame=frame.label,
            )
        if any(i.kind == TimestampOrderError.kind for i in frame.issues):
            return  # the frame's own time is already reported as wrong: no bound to check against
        dt = ts - frame.timestamp_us
        if abs(dt) > bound_us:
            raise SensorTimeError(
                f"{sd.get('filename')} at {ts} us is {dt / 1e6:+.3f} s from its frame's time "
                f"{frame.timestamp_us} us (bound {bound_us / 1e6:.3f} s)",
                sensor=channel,
                file=self.table_path("sample_data"),
                frame=frame.label,
            )
