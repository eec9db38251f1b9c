"""Named-field twins of the per-tick ``Float64MultiArray`` streams, for plots and data frames.

``/ehs/controller/state``, ``/ehs/driver/state`` and ``/ehs/sim/truth`` are
``std_msgs/Float64MultiArray`` on DDS and in the logs (one label naming every column), so a
plotting tool shows ``data[5]``. Each has a twin, a ROS 2 message type whose fields are the
columns (all ``float64``, in the same order and units): ``/ehs/named/controller_state`` of
``ehs_msgs/msg/ControllerState`` holds ``t``, ``yd``, ..., ``y_meas``, ``u``, ``x2h``, ...

No interface package is built: the types exist only as their definition text
(:data:`DEFINITIONS`), which the logs carry in their schema records (``ros2msg``), as every
MCAP reader needs (Foxglove, rosbags, mcap-ros2-support), and which the live view advertises.
Their CDR form is the encapsulation header and the row's doubles, little endian (a struct of
``float64`` is 8-aligned from the first byte after the header), so a twin is the tail of its
``Float64MultiArray`` under another header (:meth:`NamedStream.from_array`), or a whole batch
of rows at once (:meth:`NamedStream.encode_rows`). A value that is not finite stays NaN.

The same module defines ``tf2_msgs/msg/TFMessage`` (no ``tf2_msgs`` wheel is on PyPI; its
``geometry_msgs`` dependencies are installed), for the joints' transforms in the logs.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ehs_control.ros.contract import (
    CONTROLLER_STATE_FIELDS,
    DRIVER_STATE_FIELDS,
    ROBOT_TOPICS,
    TOPIC_CONTROLLER_STATE,
    TOPIC_DRIVER_STATE,
    TOPIC_TF,
    TOPIC_TRUTH,
    TOPICS,
    TRUTH_FIELDS,
)
from ehs_control.ros.wire import ENCAPSULATION, Float64ArrayEncoder

__all__ = [
    "DEFINITIONS",
    "DERIVED_TOPICS",
    "LOG_TOPICS",
    "NAMED_STREAMS",
    "NAMED_TOPICS",
    "TF_MESSAGE",
    "NamedStream",
]

TF_MESSAGE = "tf2_msgs/msg/TFMessage"


class NamedStream:
    """The twin of one ``Float64MultiArray`` stream: ``source`` (contract topic), ``topic`` (the
    twin's), ``type_name`` (``pkg/msg/Type``) and ``fields`` (the columns)."""

    def __init__(self, source: str, topic: str, type_name: str, fields: Sequence[str]) -> None:
        self.source, self.topic, self.type_name = source, topic, type_name
        self.fields = tuple(fields)
        self._head = Float64ArrayEncoder(self.fields).head
        self._len = len(self._head) + 8 * len(self.fields)

    def definition(self) -> str:
        """The ``.msg`` text: one ``float64`` per column."""
        what = self.type_name.rsplit("/", 1)[-1]
        lines = [
            f"# {what}: one field per column of {self.source} (std_msgs/Float64MultiArray),",
            "# same order and units (t [s] the tick's time). NaN: not available.",
        ]
        return "\n".join(lines + [f"float64 {f}" for f in self.fields]) + "\n"

    def from_array(self, data: bytes) -> bytes | None:
        """The twin of a serialized ``Float64MultiArray`` of this layout (None: another)."""
        if len(data) != self._len or data[: len(self._head)] != self._head:
            return None
        return ENCAPSULATION + data[len(self._head) :]

    def encode_rows(self, rows: np.ndarray) -> np.ndarray:
        """The twins of a (k, fields) array of rows at once: a (k, 4 + 8 fields) ``uint8``
        array."""
        data = np.ascontiguousarray(rows, dtype="<f8")
        if data.ndim != 2 or data.shape[1] != len(self.fields):
            raise ValueError(f"expected rows of {len(self.fields)} values, got {data.shape}")
        head = np.frombuffer(ENCAPSULATION, np.uint8)
        return np.hstack((np.tile(head, (data.shape[0], 1)), data.view(np.uint8)))

    def decode(self, data: bytes) -> np.ndarray:
        """The row of a serialized twin."""
        if len(data) != 4 + 8 * len(self.fields):
            raise ValueError(f"{self.type_name}: {len(data)} bytes, not {4 + 8 * len(self.fields)}")
        return np.frombuffer(data, "<f8", offset=4).astype(np.float64)


#: contract topic of a Float64MultiArray stream -> its named twin
NAMED_STREAMS: dict[str, NamedStream] = {
    TOPIC_CONTROLLER_STATE: NamedStream(
        TOPIC_CONTROLLER_STATE,
        "/ehs/named/controller_state",
        "ehs_msgs/msg/ControllerState",
        CONTROLLER_STATE_FIELDS,
    ),
    TOPIC_DRIVER_STATE: NamedStream(
        TOPIC_DRIVER_STATE,
        "/ehs/named/driver_state",
        "ehs_msgs/msg/DriverState",
        DRIVER_STATE_FIELDS,
    ),  # fmt: skip
    TOPIC_TRUTH: NamedStream(
        TOPIC_TRUTH, "/ehs/named/truth", "ehs_msgs/msg/SimTruth", TRUTH_FIELDS
    ),
}
#: the twins' topics -> their (source) stream
NAMED_TOPICS: dict[str, NamedStream] = {s.topic: s for s in NAMED_STREAMS.values()}

_TF_TEXT = "geometry_msgs/TransformStamped[] transforms\n"

#: definitions of the types no installed package provides (``pkg/msg/Type`` -> .msg text)
DEFINITIONS: dict[str, str] = {
    **{s.type_name: s.definition() for s in NAMED_STREAMS.values()},
    TF_MESSAGE: _TF_TEXT,
}

#: What a log holds beyond the DDS topics, derived from them: the twins (QoS kind of their
#: source) and ``/tf`` (from ``/joint_states`` and the URDF). (type, QoS kind) as in ``TOPICS``.
DERIVED_TOPICS: dict[str, tuple[str, str]] = {
    **{s.topic: (s.type_name, TOPICS[s.source][1]) for s in NAMED_STREAMS.values()},
    TOPIC_TF: (TF_MESSAGE, "reliable"),
}
#: Every topic of a log: the contract's, the robot's and the derived ones.
LOG_TOPICS: dict[str, tuple[str, str]] = {**TOPICS, **ROBOT_TOPICS, **DERIVED_TOPICS}
