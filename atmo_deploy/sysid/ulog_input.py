"""PX4 ULog input (pyulog), presented with the reading interface of a flight log.

ULog topics map to the rosbag2 topic names (``actuator_motors`` -> ``/fmu/out/actuator_motors``
and so on); pyulog's flattened fields (``control[3]``, ``esc[2].esc_rpm``) are gathered back
into arrays (``control`` -> n x 12, ``esc.esc_rpm`` -> n x N). A ULog has no receive times:
``log_time`` is the ``timestamp`` field, so the observation latency it gives is the estimator
part only (``timestamp - timestamp_sample``); a warning says so.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from atmo_deploy.errors import AtmoError
from atmo_deploy.flightlog import TOPICS, topic_pattern

ULOG_MAGIC = b"ULog\x01\x12\x35"

#: ULog topic name -> flight-log topic
ULOG_TOPICS: dict[str, str] = {
    "actuator_motors": TOPICS.actuator_motors_out,
    "esc_status": TOPICS.esc_status,
    "sensor_combined": TOPICS.sensor_combined,
    "vehicle_odometry": TOPICS.vehicle_odometry,
    "vehicle_angular_velocity": TOPICS.vehicle_angular_velocity,
}


class ULogFlightLog:
    """The topics of a ULog that ``atmo-sysid`` uses (first instance of each).

    Attributes:
        path: the file read.
        warnings: notes on what a ULog cannot provide (without the file name).
    """

    def __init__(self, path: Path, data: dict[str, dict[str, np.ndarray]], warnings: list[str]):
        self.path = path
        self.warnings = warnings
        self._data = data

    @property
    def topics(self) -> list[str]:
        """Flight-log names of the topics present."""
        return sorted(self._data)

    def has(self, topic_regex: str) -> bool:
        """True when a topic matches ``topic_regex``."""
        return self._topic(topic_regex) is not None

    def arrays(self, topic_regex: str, field_path: str) -> np.ndarray:
        """One field as an array (first axis = sample); see the module docstring."""
        topic = self._topic(topic_regex)
        if topic is None:
            raise AtmoError(f"{self.path}: no topic matches {topic_regex!r}; topics are "
                            f"{', '.join(self.topics) or 'none'}")
        fields = self._data[topic]
        if field_path in ("log_time", "publish_time"):
            return fields["timestamp"].astype(np.int64) * 1000
        if field_path in fields:
            return fields[field_path]
        head, _, tail = field_path.partition(".")
        pattern = re.compile(rf"^{re.escape(head)}\[(\d+)\]" + (rf"\.{re.escape(tail)}$"
                                                                  if tail else "$"))
        columns = sorted((int(m.group(1)), key) for key in fields
                         if (m := pattern.match(key)))
        if not columns:
            raise AtmoError(f"{self.path}: ULog topic {topic} has no field {field_path!r}")
        return np.column_stack([fields[key] for _, key in columns])

    def _topic(self, topic_regex: str) -> str | None:
        pattern = topic_pattern(topic_regex)
        return next((t for t in self._data if pattern.match(t)), None)


def read_ulog(path: str | Path) -> ULogFlightLog:
    """Read the sysid topics of a PX4 ULog.

    Raises:
        AtmoError: not a ULog, corrupt, or none of the topics present.
    """
    from pyulog import ULog

    path = Path(path)
    try:
        ulog = ULog(str(path), message_name_filter_list=list(ULOG_TOPICS))
    except (OSError, ValueError, IndexError, KeyError, TypeError) as error:
        raise AtmoError(f"{path}: cannot read PX4 ULog ({type(error).__name__}: "
                        f"{' '.join(str(error).split())[:120]})") from None
    data: dict[str, dict[str, np.ndarray]] = {}
    for entry in sorted(ulog.data_list, key=lambda d: d.multi_id):
        topic = ULOG_TOPICS.get(entry.name)
        if topic is not None and topic not in data and len(entry.data.get("timestamp", [])):
            data[topic] = dict(entry.data)
    if not data:
        raise AtmoError(f"{path}: the ULog has none of the topics sysid uses "
                        f"({', '.join(ULOG_TOPICS)})")
    warnings = ["PX4 ULog has no receive times; observation latency is the estimator part "
                "(timestamp - timestamp_sample) only"]
    if ulog.file_corruption:
        warnings.append("pyulog reports corruption; read what was readable")
    return ULogFlightLog(path, data, warnings)
