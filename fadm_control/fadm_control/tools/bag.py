"""rosbag2 MCAP folders, written and read as `ros2 bag record -s mcap` / `ros2 bag play` do.

A bag is a folder holding `metadata.yaml` (rosbag2 metadata, version 9, as Jazzy writes it) and
`<folder>_0.mcap`: profile `ros2`, one `ros2msg` schema per message type (the .msg definition
with its dependencies, as rosbag2 stores it), one `cdr` channel per topic (metadata
`offered_qos_profiles`, `topic_type_hash`), messages as the serialized CDR the topic carried,
stamped with their receipt time.

A recording must survive being killed: `flush()` closes the chunk in progress, writes it and
rewrites metadata.yaml, and the recorder calls it every FLUSH_PERIOD s, so a killed recording
loses at most that much. Such a file has no summary and no footer: `read_bag` (mcap's streaming
reader, record by record, stopping at the torn end) reads it as it is, and `recover` rewrites it
into a complete bag that every reader, indexed ones included, takes.
"""

from __future__ import annotations

import importlib
import os
import re
import sys
import threading
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml
from ament_index_python.packages import get_search_paths
from mcap.exceptions import EndOfFile
from mcap.records import Channel, Message, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer
from rclpy.qos import QoSProfile
from rclpy.serialization import deserialize_message

from fadm_control.tools import ToolError
from fadm_core import yaml_files

FLUSH_PERIOD = 0.5  # s: at most this much of a killed recording is lost
CHUNK_SIZE = 4 * 1024 * 1024  # bytes; chunks are closed at every flush anyway
METADATA_VERSION = 9
LIBRARY = "fadm record (mcap python writer)"
DELIMITER = "=" * 80
_TYPE_NAME = re.compile(r"([A-Za-z][A-Za-z0-9_]*)/([A-Za-z][A-Za-z0-9_]*)")


def message_class(type_name: str) -> Any:
    """The Python class of `pkg/msg/Name`."""
    package, _, name = type_name.partition("/msg/")
    try:
        return getattr(importlib.import_module(f"{package}.msg"), name)
    except (ImportError, AttributeError) as exc:
        raise ToolError(f"unknown message type {type_name!r}: {exc}") from exc


def _msg_file(type_name: str) -> Path | None:
    package, _, name = type_name.partition("/msg/")
    # The installed share folders (a full install), then this interpreter's (ROS 2 from wheels).
    for prefix in [*get_search_paths(), sys.prefix]:
        path = Path(prefix) / "share" / package / "msg" / f"{name}.msg"
        if path.is_file():
            return path
    return None


def message_definition(type_name: str) -> str | None:
    """The complete `ros2msg` definition of a type (rosbag2's message definition encoding), None
    when a .msg file is missing."""
    texts: list[str] = []
    pending, seen = [type_name], {type_name}
    while pending:
        current = pending.pop(0)
        path = _msg_file(current)
        if path is None:
            return None
        text = path.read_text().rstrip("\n")
        texts.append(text if current == type_name else f"{DELIMITER}\nMSG: {current}\n{text}")
        for field_type in message_class(current).get_fields_and_field_types().values():
            for package, name in _TYPE_NAME.findall(field_type):
                dependency = f"{package}/msg/{name}"
                if dependency not in seen:
                    seen.add(dependency)
                    pending.append(dependency)
    return "\n".join(texts) + "\n"


def _duration(nanoseconds: int) -> dict[str, int]:
    sec, nsec = divmod(int(nanoseconds), 1_000_000_000)
    return {"sec": sec, "nsec": nsec}


def qos_dict(profile: QoSProfile) -> dict[str, Any]:
    """A QoS profile as rosbag2 (metadata version 9) lists an offered profile."""
    return {
        "history": profile.history.name.lower(),
        "depth": int(profile.depth),
        "reliability": profile.reliability.name.lower(),
        "durability": profile.durability.name.lower(),
        "deadline": _duration(profile.deadline.nanoseconds),
        "lifespan": _duration(profile.lifespan.nanoseconds),
        "liveliness": profile.liveliness.name.lower(),
        "liveliness_lease_duration": _duration(profile.liveliness_lease_duration.nanoseconds),
        "avoid_ros_namespace_conventions": bool(profile.avoid_ros_namespace_conventions),
    }


@dataclass
class Topic:
    name: str  # fully qualified, /object_pose
    type_name: str  # geometry_msgs/msg/PoseStamped
    offered_qos: list[dict[str, Any]]
    type_hash: str
    channel: int = 0
    count: int = 0


class BagWriter:
    """A new bag folder being written; thread-safe (messages come from the executor's thread)."""

    def __init__(self, directory: Path) -> None:
        if directory.exists():
            raise ToolError(f"{directory} exists already; not overwriting it")
        directory.mkdir(parents=True)
        self.directory = directory
        self.topics: list[Topic] = []
        self.file = directory / f"{directory.name}_0.mcap"
        self._stream = self.file.open("xb")
        self._mcap = Writer(self._stream, chunk_size=CHUNK_SIZE, compression=CompressionType.ZSTD)
        self._mcap.start(profile="ros2", library=LIBRARY)
        self._schemas: dict[str, int] = {}
        self._first: int | None = None
        self._last = 0
        self._lock = threading.Lock()
        self._closed = False
        self._write_metadata()

    def add_topic(self, topic: Topic) -> Topic:
        with self._lock:
            if topic.type_name not in self._schemas:
                definition = message_definition(topic.type_name)
                # As rosbag2 does for a type it has no definition of: an empty schema.
                encoding, data = ("ros2msg", definition.encode()) if definition is not None else ("", b"")
                self._schemas[topic.type_name] = self._mcap.register_schema(topic.type_name, encoding, data)
            metadata = {
                "offered_qos_profiles": yaml.safe_dump(topic.offered_qos, sort_keys=False),
                "topic_type_hash": topic.type_hash,
            }
            topic.channel = self._mcap.register_channel(
                topic.name, "cdr", self._schemas[topic.type_name], metadata
            )
            self.topics.append(topic)
        return topic

    def write(self, topic: Topic, data: bytes, log_time: int) -> None:
        """One serialized message, received at `log_time` (ns since the epoch)."""
        with self._lock:
            if self._closed:
                return
            self._mcap.add_message(topic.channel, log_time, data, log_time, topic.count)
            topic.count += 1
            self._first = log_time if self._first is None else min(self._first, log_time)
            self._last = max(self._last, log_time)

    def flush(self) -> None:
        """Write out everything so far (the chunk in progress too) and the metadata to match."""
        with self._lock:
            self._mcap.flush()
            self._write_metadata()

    def close(self) -> None:
        """Write the summary and footer, and the final metadata."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self._mcap.finish()
            self._stream.close()
            self._write_metadata()

    @property
    def message_count(self) -> int:
        return sum(topic.count for topic in self.topics)

    def _write_metadata(self) -> None:
        start = self._first or 0
        duration = max(0, self._last - start)
        count = self.message_count
        info = {
            "version": METADATA_VERSION,
            "storage_identifier": "mcap",
            "duration": {"nanoseconds": duration},
            "starting_time": {"nanoseconds_since_epoch": start},
            "message_count": count,
            "topics_with_message_count": [
                {
                    "topic_metadata": {
                        "name": topic.name,
                        "type": topic.type_name,
                        "serialization_format": "cdr",
                        "offered_qos_profiles": topic.offered_qos,
                        "type_description_hash": topic.type_hash,
                    },
                    "message_count": topic.count,
                }
                for topic in self.topics
            ],
            "compression_format": "",
            "compression_mode": "",
            "relative_file_paths": [self.file.name],
            "files": [
                {
                    "path": self.file.name,
                    "starting_time": {"nanoseconds_since_epoch": start},
                    "duration": {"nanoseconds": duration},
                    "message_count": count,
                }
            ],
            "custom_data": {},
            "ros_distro": "jazzy",
        }
        path = self.directory / "metadata.yaml"
        temporary = path.with_suffix(".yaml.tmp")
        temporary.write_text(yaml.safe_dump({"rosbag2_bagfile_information": info}, sort_keys=False))
        os.replace(temporary, path)


@dataclass(frozen=True)
class BagMessage:
    topic: str
    type_name: str
    data: bytes  # CDR
    log_time: int  # ns since the epoch
    channel: Channel


def mcap_files(path: Path) -> list[Path]:
    """The MCAP files of a bag folder (in metadata.yaml's order), or the one file given."""
    if path.is_file():
        return [path]
    metadata = path / "metadata.yaml"
    if metadata.is_file():
        info = yaml_files.load(metadata.read_text()).get("rosbag2_bagfile_information", {})
        files = [path / name for name in info.get("relative_file_paths", [])]
        if files and all(f.is_file() for f in files):
            return files
    files = sorted(path.glob("*.mcap"))
    if not files:
        raise ToolError(f"no rosbag2 MCAP bag at {path} (no .mcap file)")
    return files


def read_bag(path: Path) -> Iterator[BagMessage]:
    """Every message of a bag in file order, a killed recording's torn end left out."""
    for file in mcap_files(path):
        schemas: dict[int, Schema] = {}
        channels: dict[int, Channel] = {}
        with file.open("rb") as stream:
            records = StreamReader(stream, skip_magic=False).records
            try:
                for record in records:
                    if isinstance(record, Schema):
                        schemas[record.id] = record
                    elif isinstance(record, Channel):
                        channels[record.id] = record
                    elif isinstance(record, Message):
                        channel = channels[record.channel_id]
                        yield BagMessage(
                            channel.topic,
                            schemas[channel.schema_id].name,
                            record.data,
                            record.log_time,
                            channel,
                        )
            except EndOfFile:
                pass  # a recording that was killed: everything up to its last flush is here


def decode(message: BagMessage) -> Any:
    return deserialize_message(message.data, message_class(message.type_name))


def recover(source: Path, target: Path) -> BagWriter:
    """Rewrite what a killed recording holds into a complete new bag at `target`."""
    bag = BagWriter(target)
    topics: dict[int, Topic] = {}
    try:
        for message in read_bag(source):
            topic = topics.get(message.channel.id)
            if topic is None:
                metadata = message.channel.metadata
                topic = bag.add_topic(
                    Topic(
                        message.topic,
                        message.type_name,
                        yaml_files.load(metadata.get("offered_qos_profiles", "")) or [],
                        metadata.get("topic_type_hash", ""),
                    )
                )
                topics[message.channel.id] = topic
            bag.write(topic, message.data, message.log_time)
    finally:
        bag.close()
    return bag
