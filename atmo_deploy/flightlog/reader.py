"""Reader of rosbag2-layout MCAP flight logs: bare ``.mcap`` files or rosbag2 directories.

Records are read sequentially, so a file without summary or footer (a killed writer) reads up
to its last complete chunk. Messages are decoded with the schema embedded in the file (the
packaged px4_msgs/atmo_msgs definitions are the fallback for channels without one); messages
of fixed layout are decoded in bulk with numpy.
"""

from __future__ import annotations

import io
import os
import re
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml
import zstandard
from mcap.exceptions import EndOfFile, McapError, RecordLengthLimitExceeded
from mcap.records import Channel, Message, Schema
from mcap.stream_reader import StreamReader

from atmo_deploy.errors import AtmoError
from atmo_deploy.flightlog.cdr import CdrCodec
from atmo_deploy.flightlog.msgdef import packaged_schema_text, packaged_types, parse_schema
from atmo_deploy.flightlog.topics import TOPIC_TYPES, topic_pattern, unversioned

MCAP_MAGIC = b"\x89MCAP0\r\n"
#: What the mcap stream reader raises on corrupt or undecompressable records.
_CORRUPT_ERRORS = (McapError, ValueError, struct.error, IndexError, RuntimeError, MemoryError,
                   UnicodeDecodeError, zstandard.ZstdError)


@dataclass
class _ChannelData:
    topic: str
    msgtype: str
    codec: CdrCodec
    log_times: list[int] = field(default_factory=list)
    publish_times: list[int] = field(default_factory=list)
    payloads: list[bytes] = field(default_factory=list)


class FlightLog:
    """Messages of a flight log grouped by topic.

    Attributes:
        path: the file or directory read.
        warnings: problems found while reading (missing footer, skipped channels).
    """

    def __init__(self, path: Path, channels: list[_ChannelData], warnings: list[str]):
        self.path = path
        self.warnings = warnings
        self._channels = [c for c in channels if c.payloads]

    @property
    def topics(self) -> list[str]:
        """Sorted names of the topics that hold at least one message."""
        return sorted({c.topic for c in self._channels})

    def msgtype(self, topic_regex: str) -> str | None:
        """Message type (``pkg/msg/Type``) of the first topic matching, or None."""
        matched = self._matching(topic_regex)
        return matched[0].msgtype if matched else None

    def has(self, topic_regex: str) -> bool:
        """True when a topic matches ``topic_regex`` (with optional ``_vN`` suffix)."""
        return bool(self._matching(topic_regex))

    def messages(self, topic_regex: str) -> list[tuple[int, dict[str, Any]]]:
        """Decoded messages ``(log_time_ns, fields)`` of every matching topic, by log time."""
        out: list[tuple[int, dict[str, Any]]] = []
        for channel in self._matching(topic_regex):
            out.extend((t, channel.codec.decode(p))
                       for t, p in zip(channel.log_times, channel.payloads, strict=True))
        out.sort(key=lambda item: item[0])
        return out

    def arrays(self, topic_regex: str, field_path: str) -> np.ndarray:
        """One field of every matching message as an array (first axis = message, by log time).

        ``field_path`` is a field name (``control``), a nested path (``esc.esc_rpm`` gives
        n x 12) or ``log_time`` / ``publish_time`` (int64 ns). Units and frames are the message
        definition's (PX4: µs timestamps, NED/FRD).
        """
        matched = self._matching(topic_regex)
        if not matched:
            raise AtmoError(f"{self.path}: no topic matches {topic_regex!r}; "
                            f"topics are {', '.join(self.topics) or 'none'}")
        parts, times = [], []
        for channel in matched:
            parts.append(_channel_field(channel, field_path))
            times.append(np.asarray(channel.log_times, dtype=np.int64))
        order = np.argsort(np.concatenate(times), kind="stable")
        return np.concatenate(parts)[order]

    def _matching(self, topic_regex: str) -> list[_ChannelData]:
        pattern = topic_pattern(topic_regex)
        return [c for c in self._channels if pattern.match(c.topic)]


def _channel_field(channel: _ChannelData, field_path: str) -> np.ndarray:
    if field_path == "log_time":
        return np.asarray(channel.log_times, dtype=np.int64)
    if field_path == "publish_time":
        return np.asarray(channel.publish_times, dtype=np.int64)
    layout = channel.codec.layout
    lengths = {len(p) for p in channel.payloads}
    if layout is not None and min(lengths) >= 4 + layout.size:
        width = 4 + layout.size
        if len(lengths) == 1 and width == next(iter(lengths)):
            raw = np.frombuffer(b"".join(channel.payloads), dtype=np.uint8)
        else:
            raw = np.frombuffer(b"".join(p[:width] for p in channel.payloads), dtype=np.uint8)
        return layout.extract(raw.reshape(len(channel.payloads), width), field_path)
    values = []
    for payload in channel.payloads:
        value: Any = channel.codec.decode(payload)
        for key in field_path.split("."):
            if isinstance(value, list):
                value = [item[key] for item in value]
            elif key in value:
                value = value[key]
            else:
                raise AtmoError(f"{channel.topic} ({channel.msgtype}) has no field {field_path!r}")
        values.append(value)
    return np.asarray(values)


def read_flight_log(path: str | os.PathLike[str]) -> FlightLog:
    """Read a rosbag2 MCAP flight log (a ``.mcap`` file or a rosbag2 directory).

    Raises:
        AtmoError: missing file, not an MCAP file, or corrupt/truncated before any message.
    """
    root = Path(path)
    if root.is_dir():
        files = sorted(root.glob("*.mcap"))
        if not files:
            raise AtmoError(f"{root} is a directory without .mcap files (not a rosbag2 bag)")
        bag_types = _bag_metadata_types(root)
    elif root.is_file():
        files, bag_types = [root], {}
    else:
        raise AtmoError(f"flight log {root} does not exist")
    warnings: list[str] = []
    channels: dict[tuple[str, str], _ChannelData] = {}
    for file in files:
        _read_file(file, bag_types, channels, warnings)
    if not any(c.payloads for c in channels.values()):
        raise AtmoError(f"{root}: the log holds no readable messages")
    return FlightLog(root, list(channels.values()), warnings)


def _bag_metadata_types(bag: Path) -> dict[str, str]:
    meta = bag / "metadata.yaml"
    if not meta.is_file():
        return {}
    try:
        info = yaml.safe_load(meta.read_text(encoding="utf-8"))["rosbag2_bagfile_information"]
        return {t["topic_metadata"]["name"]: t["topic_metadata"]["type"]
                for t in info.get("topics_with_message_count", [])}
    except (yaml.YAMLError, KeyError, TypeError):
        return {}


def _read_file(file: Path, bag_types: dict[str, str],
               channels: dict[tuple[str, str], _ChannelData], warnings: list[str]) -> None:
    data = file.read_bytes()
    if len(data) < len(MCAP_MAGIC) or not data.startswith(MCAP_MAGIC):
        what = "empty" if not data else "not an MCAP file (bad magic bytes)"
        raise AtmoError(f"{file} is {what}")
    schemas: dict[int, Schema] = {}
    by_id: dict[int, _ChannelData | None] = {}
    count = 0
    reader = StreamReader(io.BytesIO(data), validate_crcs=True, record_size_limit=len(data))
    try:
        for record in reader.records:
            if isinstance(record, Schema):
                schemas[record.id] = record
            elif isinstance(record, Channel) and record.id not in by_id:
                by_id[record.id] = _open_channel(file, record, schemas, bag_types, channels,
                                                 warnings)
            elif isinstance(record, Message):
                target = by_id.get(record.channel_id)
                if target is not None:
                    target.log_times.append(record.log_time)
                    target.publish_times.append(record.publish_time)
                    target.payloads.append(record.data)
                    count += 1
    except (EndOfFile, RecordLengthLimitExceeded):
        if count == 0:
            raise AtmoError(f"{file} is truncated or corrupt before any complete message") from None
        warnings.append(f"{file.name}: file ends without a footer; read {count} messages up "
                        f"to the last complete chunk (writer killed or file truncated)")
    except _CORRUPT_ERRORS as error:
        raise AtmoError(f"{file} is corrupt ({type(error).__name__}: "
                        f"{' '.join(str(error).split())[:120]})") from None


def _open_channel(file: Path, channel: Channel, schemas: dict[int, Schema],
                  bag_types: dict[str, str], channels: dict[tuple[str, str], _ChannelData],
                  warnings: list[str]) -> _ChannelData | None:
    if channel.message_encoding != "cdr":
        warnings.append(f"{file.name}: skipped topic {channel.topic} "
                        f"(message encoding {channel.message_encoding!r}, not cdr)")
        return None
    schema = schemas.get(channel.schema_id)
    try:
        if schema is not None and schema.encoding == "ros2msg":
            msgtype = schema.name
            codec = CdrCodec(parse_schema(msgtype, schema.data.decode("utf-8")), msgtype)
        else:
            msgtype = _fallback_type(channel, schema, bag_types)
            if msgtype is None or msgtype not in packaged_types():
                warnings.append(f"{file.name}: skipped topic {channel.topic} (no ros2msg schema "
                                f"and no packaged definition)")
                return None
            codec = CdrCodec(parse_schema(msgtype, packaged_schema_text(msgtype)), msgtype)
            warnings.append(f"{file.name}: topic {channel.topic} has no ros2msg schema; "
                            f"decoded with the packaged {msgtype}")
    except (AtmoError, UnicodeDecodeError) as error:
        warnings.append(f"{file.name}: skipped topic {channel.topic} ({error})")
        return None
    key = (channel.topic, msgtype)
    if key not in channels:
        channels[key] = _ChannelData(channel.topic, msgtype, codec)
    return channels[key]


def _fallback_type(channel: Channel, schema: Schema | None,
                   bag_types: dict[str, str]) -> str | None:
    if schema is not None and re.fullmatch(r"\w+/msg/\w+", schema.name):
        return schema.name
    return bag_types.get(channel.topic) or TOPIC_TYPES.get(unversioned(channel.topic))
