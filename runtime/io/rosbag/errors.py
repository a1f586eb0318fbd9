"""The typed errors of reading a ROS 2 bag that several of this folder's modules raise."""

from __future__ import annotations

from sparc.runtime.io.errors import InputError, SelectionError


class TopicMappingError(SelectionError):
    """A topic mapping that does not fit the bag (unknown topic or key, wrong message type)."""


class MissingFieldError(InputError):
    kind = "missing_field"
    action = "record the field, or map the model's field to the cloud's name in the topic mapping (fields:)"


class MissingTransformError(InputError):
    kind = "missing_transform"
    action = "record the transform on /tf_static (sensor) or /tf (ego pose), or fix the frame ids"


class UnsupportedEncodingError(InputError):
    kind = "image_encoding"
    action = "record the camera as bgr8, rgb8, mono8 or a bayer_*8 Image, or as a CompressedImage"


class NotFoxgloveMcapError(InputError):
    kind = "not_foxglove_mcap"
    action = (
        "give a Foxglove protobuf MCAP file (one .mcap file of foxglove.* schemas), or read a ROS 2 bag "
        "with --format rosbag2"
    )
