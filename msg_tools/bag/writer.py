"""`BagWriter`: a rosbag2 MCAP bag written from CDR bytes, readable after a SIGKILL (see the
package's docstring)."""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from msg_tools.bag.definitions import (
    ROSBAG2_VERSION,
    BagError,
    _normalize,
    _yaml_dump,
    message_definition,
    type_hash,
)


@dataclass
class _Topic:
    name: str
    msgtype: str
    channel_id: int
    qos: list[dict[str, Any]]
    type_hash: str
    count: int = 0


class BagWriter:
    """A rosbag2 MCAP bag that takes serialized (CDR) messages and survives a SIGKILL.

    Args:
        path: bag directory to create [must not exist].
        flush_interval_s: longest time [s] a written message stays in memory before it reaches
            the file (a closed chunk, handed to the OS: it survives the process, not the machine).
        chunk_size: a chunk is also closed when it passes this size [bytes].
        compression: ``"zstd"`` (rosbag2's default), ``"lz4"`` or ``"none"``.
        file_name: MCAP file name inside ``path`` (default ``<dirname>_0.mcap`` as rosbag2).

    Raises:
        BagError: ``path`` exists, cannot be created, or the compression is unknown.
    """

    def __init__(
        self,
        path: Path | str,
        *,
        flush_interval_s: float = 0.5,
        chunk_size: int = 1024 * 1024,
        compression: str = "zstd",
        file_name: str | None = None,
    ) -> None:
        from mcap.writer import CompressionType, Writer

        self.path = Path(path)
        if self.path.exists():
            raise BagError(f"{self.path} exists already; not overwriting it")
        if flush_interval_s <= 0:
            raise BagError(f"flush_interval_s={flush_interval_s} must be > 0")
        kinds = {
            "zstd": CompressionType.ZSTD,
            "lz4": CompressionType.LZ4,
            "none": CompressionType.NONE,
        }
        if compression not in kinds:
            raise BagError(f"compression '{compression}' unknown; use one of {sorted(kinds)}")
        try:
            self.path.mkdir(parents=True)
        except OSError as exc:
            raise BagError(f"cannot create {self.path}: {exc.strerror}") from exc
        self.flush_interval_s = float(flush_interval_s)
        self.file_path = self.path / (file_name or f"{self.path.name}_0.mcap")
        self._file = open(self.file_path, "xb")  # noqa: SIM115 - closed in close()
        self._mcap = Writer(self._file, chunk_size=chunk_size, compression=kinds[compression])
        self._mcap.start(profile="ros2", library="apc_controller msg_tools.bag (mcap python)")
        self._topics: dict[str, _Topic] = {}
        self._by_channel: dict[int, _Topic] = {}
        self._schemas: dict[str, int] = {}
        self._start_ns: int | None = None
        self._end_ns = 0
        self._last_flush = time.monotonic()
        self._writes_since_check = 0
        self.flushes = 0
        self.bytes_written = 0
        self.closed = False

    # topics ----------------------------------------------------------------------------------

    def add_topic(
        self,
        topic: str,
        msgtype: str,
        *,
        msgdef: str | None = None,
        offered_qos_profiles: Sequence[Mapping[str, Any]] = (),
        type_description_hash: str | None = None,
    ) -> int:
        """Declare a topic; returns the channel id to pass to `write`.

        Args:
            topic: absolute topic name.
            msgtype: ``pkg/msg/Type``.
            msgdef: ros2msg schema text (default: `message_definition`).
            offered_qos_profiles: the publishers' QoS (`qos_profile_dict` form), stored as
                rosbag2 does so that ``ros2 bag play`` offers the same QoS.
            type_description_hash: RIHS01 hash (default: `type_hash`).

        Raises:
            BagError: topic declared twice, or no definition for the type.
        """
        if topic in self._topics:
            raise BagError(f"topic {topic} already added")
        msgtype = _normalize(msgtype)
        if msgtype not in self._schemas:
            text = msgdef if msgdef is not None else message_definition(msgtype)
            self._schemas[msgtype] = self._mcap.register_schema(
                name=msgtype, encoding="ros2msg", data=text.encode()
            )
        qos = [dict(q) for q in offered_qos_profiles]
        digest = type_hash(msgtype) if type_description_hash is None else type_description_hash
        metadata = {
            "offered_qos_profiles": _yaml_dump(qos).strip() if qos else "",
            "topic_type_hash": digest,
        }
        channel_id = self._mcap.register_channel(
            topic=topic, message_encoding="cdr", schema_id=self._schemas[msgtype], metadata=metadata
        )
        entry = _Topic(topic, msgtype, channel_id, qos, digest)
        self._topics[topic] = entry
        self._by_channel[channel_id] = entry
        return channel_id

    @property
    def counts(self) -> dict[str, int]:
        """Messages written per topic."""
        return {name: t.count for name, t in self._topics.items()}

    # messages --------------------------------------------------------------------------------

    def write(
        self, channel_id: int, log_time_ns: int, data: bytes, publish_time_ns: int | None = None
    ) -> None:
        """Append one serialized message (kept in memory until the next flush).

        Args:
            channel_id: from `add_topic`.
            log_time_ns: receive time [ns since epoch].
            data: the CDR bytes as received.
            publish_time_ns: send time [ns] if known (default: the log time).
        """
        topic = self._by_channel[channel_id]
        self._mcap.add_message(
            channel_id=channel_id,
            log_time=log_time_ns,
            data=data,
            publish_time=log_time_ns if publish_time_ns is None else publish_time_ns,
            sequence=topic.count,
        )
        topic.count += 1
        self.bytes_written += len(data)
        if self._start_ns is None or log_time_ns < self._start_ns:
            self._start_ns = log_time_ns
        if log_time_ns > self._end_ns:
            self._end_ns = log_time_ns
        # A long burst must not hold data back either: look at the clock every 128 messages.
        self._writes_since_check += 1
        if self._writes_since_check >= 128:
            self._writes_since_check = 0
            self.maybe_flush()

    def maybe_flush(self) -> bool:
        """Flush if the last flush is older than ``flush_interval_s``; True if it flushed."""
        if time.monotonic() - self._last_flush >= self.flush_interval_s:
            self.flush()
            return True
        return False

    def flush(self) -> None:
        """Close the open chunk and hand everything to the OS (no fsync)."""
        self._mcap.flush()
        self._last_flush = time.monotonic()
        self.flushes += 1

    # closing ---------------------------------------------------------------------------------

    def metadata(self) -> dict[str, Any]:
        """The ``rosbag2_bagfile_information`` of what was written so far."""
        start = self._start_ns or 0
        duration = max(0, self._end_ns - start) if self._start_ns is not None else 0
        total = sum(t.count for t in self._topics.values())
        return {
            "version": ROSBAG2_VERSION,
            "storage_identifier": "mcap",
            "duration": {"nanoseconds": duration},
            "starting_time": {"nanoseconds_since_epoch": start},
            "message_count": total,
            "topics_with_message_count": [
                {
                    "topic_metadata": {
                        "name": t.name,
                        "type": t.msgtype,
                        "serialization_format": "cdr",
                        "offered_qos_profiles": t.qos,
                        "type_description_hash": t.type_hash,
                    },
                    "message_count": t.count,
                }
                for t in self._topics.values()
            ],
            "compression_format": "",
            "compression_mode": "",
            "relative_file_paths": [self.file_path.name],
            "files": [
                {
                    "path": self.file_path.name,
                    "starting_time": {"nanoseconds_since_epoch": start},
                    "duration": {"nanoseconds": duration},
                    "message_count": total,
                }
            ],
            "custom_data": {},
            "ros_distro": "jazzy",
        }

    def close(self) -> dict[str, int]:
        """Finish the MCAP file (summary, footer) and write ``metadata.yaml``; returns the counts.

        Safe to call twice.
        """
        if self.closed:
            return self.counts
        self.closed = True
        info = self.metadata()
        self._mcap.add_metadata("rosbag2", {"serialized_metadata": _yaml_dump(info)})
        self._mcap.finish()
        self._file.close()
        tmp = self.path / "metadata.yaml.tmp"
        tmp.write_text(_yaml_dump({"rosbag2_bagfile_information": info}))
        tmp.replace(self.path / "metadata.yaml")
        return self.counts

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


