"""rosbag2 bags (``metadata.yaml`` + MCAP) without rclpy: write CDR bytes, read them back, repair.

What `BagWriter` writes is what Jazzy's ``ros2 bag record -s mcap`` writes, so ``ros2 bag
info/play``, Foxglove and PlotJuggler open it::

    DIR/metadata.yaml     rosbag2_bagfile_information, version 9 (written by close())
    DIR/DIR_0.mcap        profile ``ros2``; per type one ``ros2msg`` schema (the root .msg text,
                          then per dependency a line of 80 ``=``, ``MSG: pkg/Type`` and its text);
                          per topic one ``cdr`` channel with ``offered_qos_profiles`` and
                          ``topic_type_hash`` metadata; zstd-compressed chunks; a ``rosbag2``
                          metadata record, the summary and the footer at close

Crash safety: the open chunk is closed and handed to the OS every ``flush_interval_s`` (and
whenever it passes ``chunk_size``), so after a SIGKILL the file holds every message up to the last
flush, schemas and channels included, only the summary, footer and ``metadata.yaml`` are missing.
`BagReader` reads such a bag by scanning the records (a truncated last chunk is dropped and said
so in ``notes``); `reindex` rewrites it into a complete bag.

Times are integer nanoseconds. Log times are what the recorder saw (receive time, system clock),
as in rosbag2; the analysis uses the header stamps inside the messages.
"""

from __future__ import annotations

import io
import json
import os
import re
import shutil
import struct
import sys
import time
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import yaml

from msg_tools.errors import ApcError

MCAP_MAGIC = b"\x89MCAP0\r\n"
SEPARATOR = "=" * 80
ROSBAG2_VERSION = 9
# rosbag2 writes an infinite duration (deadline, lifespan, lease) as this pair.
INFINITE_DURATION = {"sec": 9223372036, "nsec": 854775807}

_BUILTIN_TYPES = {
    "bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16",
    "int32", "uint32", "int64", "uint64", "string", "wstring", "time", "duration",
}  # fmt: skip


class BagError(ApcError):
    """A bag cannot be written or read; the message says which file and why."""


# --------------------------------------------------------------------------- message definitions


def _share_dirs() -> list[Path]:
    """Share directories to look for ``<pkg>/msg/<Type>.msg`` (ament prefixes, then this venv)."""
    prefixes = [p for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    prefixes.append(sys.prefix)
    seen: list[Path] = []
    for prefix in prefixes:
        share = Path(prefix) / "share"
        if share.is_dir() and share not in seen:
            seen.append(share)
    return seen


def _split_type(msgtype: str) -> tuple[str, str]:
    """``pkg/msg/Type`` or ``pkg/Type`` -> (pkg, Type)."""
    parts = msgtype.split("/")
    if len(parts) == 3 and parts[1] == "msg":
        return parts[0], parts[2]
    if len(parts) == 2:
        return parts[0], parts[1]
    raise BagError(f"'{msgtype}' is not a message type name (pkg/msg/Type)")


def _find_share_file(pkg: str, name: str, suffix: str) -> Path | None:
    for share in _share_dirs():
        path = share / pkg / "msg" / f"{name}{suffix}"
        if path.is_file():
            return path
    return None


def _msg_dependencies(text: str, pkg: str) -> list[str]:
    """The non-builtin field types of a .msg text, as ``pkg/Type``, in order of appearance."""
    deps: list[str] = []
    for raw_line in text.splitlines():
        line = raw_line.split("#", 1)[0].strip()
        if not line:
            continue
        type_token = line.split()[0]  # constants ("uint8 OK=0") have builtin types only
        base = re.sub(r"\[.*\]$", "", type_token)
        base = re.sub(r"<=\d+$", "", base)
        if base in _BUILTIN_TYPES:
            continue
        if base == "Header":
            dep = "std_msgs/Header"
        elif "/" in base:
            dep_pkg, dep_name = _split_type(base)
            dep = f"{dep_pkg}/{dep_name}"
        else:
            dep = f"{pkg}/{base}"
        if dep not in deps:
            deps.append(dep)
    return deps


def message_definition(msgtype: str) -> str:
    """The ``ros2msg`` schema text rosbag2 stores for ``msgtype`` (``pkg/msg/Type``).

    Built from the installed ``.msg`` files (comments kept, as rosbag2 does): the root text, then
    for each dependency, depth first and once each, a line of 80 ``=``, ``MSG: pkg/Type`` and the
    dependency's text. Types whose files are not installed come from the rosbags Jazzy typestore.

    Raises:
        BagError: the type is known neither to the share directories nor to rosbags.
    """
    pkg, name = _split_type(msgtype)
    root = _find_share_file(pkg, name, ".msg")
    if root is None:
        return _typestore_definition(msgtype)
    root_text = root.read_text()
    parts = [root_text.rstrip("\n")]
    done = {f"{pkg}/{name}"}
    stack = list(reversed(_msg_dependencies(root_text, pkg)))
    while stack:
        dep = stack.pop()
        if dep in done:
            continue
        done.add(dep)
        dep_pkg, dep_name = _split_type(dep)
        path = _find_share_file(dep_pkg, dep_name, ".msg")
        if path is None:
            return _typestore_definition(msgtype)
        text = path.read_text()
        parts.append(f"{SEPARATOR}\nMSG: {dep}\n{text.rstrip(chr(10))}")
        stack.extend(reversed([d for d in _msg_dependencies(text, dep_pkg) if d not in done]))
    return "\n".join(parts) + "\n"


def _typestore_definition(msgtype: str) -> str:
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    try:
        text, _ = store.generate_msgdef(_normalize(msgtype), ros_version=2)
    except Exception as exc:  # rosbags raises its own errors for unknown types
        raise BagError(f"no message definition for '{msgtype}': {exc}") from exc
    return text


def type_hash(msgtype: str) -> str:
    """The type's RIHS01 hash (``RIHS01_<hex>``): from the installed ``.json``, else rosbags."""
    pkg, name = _split_type(msgtype)
    path = _find_share_file(pkg, name, ".json")
    full = f"{pkg}/msg/{name}"
    if path is not None:
        try:
            hashes = json.loads(path.read_text()).get("type_hashes", [])
            for entry in hashes:
                if entry.get("type_name") == full:
                    return str(entry["hash_string"])
        except (ValueError, KeyError):
            pass
    try:
        from rosbags.typesys import Stores, get_typestore

        return get_typestore(Stores.ROS2_JAZZY).hash_rihs01(full)
    except Exception:  # unknown to rosbags too: rosbag2 leaves the hash empty then
        return ""


def _normalize(msgtype: str) -> str:
    pkg, name = _split_type(msgtype)
    return f"{pkg}/msg/{name}"


# --------------------------------------------------------------------------- QoS descriptions


def qos_profile_dict(
    *,
    reliability: str = "reliable",
    durability: str = "volatile",
    history: str = "keep_last",
    depth: int = 10,
    deadline: Mapping[str, int] = INFINITE_DURATION,
    lifespan: Mapping[str, int] = INFINITE_DURATION,
    liveliness: str = "automatic",
    liveliness_lease_duration: Mapping[str, int] = INFINITE_DURATION,
    avoid_ros_namespace_conventions: bool = False,
) -> dict[str, Any]:
    """One offered QoS profile as rosbag2 (metadata version 9) writes it."""
    return {
        "history": history,
        "depth": int(depth),
        "reliability": reliability,
        "durability": durability,
        "deadline": dict(deadline),
        "lifespan": dict(lifespan),
        "liveliness": liveliness,
        "liveliness_lease_duration": dict(liveliness_lease_duration),
        "avoid_ros_namespace_conventions": bool(avoid_ros_namespace_conventions),
    }


def _yaml_dump(data: object) -> str:
    return yaml.safe_dump(data, default_flow_style=False, sort_keys=False)


# --------------------------------------------------------------------------- writing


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


# --------------------------------------------------------------------------- reading


@dataclass(frozen=True)
class TopicInfo:
    """One topic of a bag."""

    name: str
    msgtype: str
    message_count: int
    offered_qos_profiles: tuple[Mapping[str, Any], ...] = ()


@dataclass(frozen=True)
class RawMessage:
    """One serialized message: topic, type, log (receive) time [ns] and CDR bytes."""

    topic: str
    msgtype: str
    log_time_ns: int
    data: bytes


@dataclass
class _Scan:
    """What a record-by-record scan of one MCAP file found."""

    schemas: dict[int, tuple[str, str, str]] = field(default_factory=dict)  # id -> name, enc, text
    channels: dict[int, tuple[str, int, dict[str, str]]] = field(default_factory=dict)
    counts: dict[int, int] = field(default_factory=dict)
    complete: bool = False  # footer found
    stop_reason: str = ""
    good_bytes: int = 0
    size: int = 0


def _has_footer(path: Path) -> bool:
    size = path.stat().st_size
    if size < 8 + 37:
        return False
    with open(path, "rb") as f:
        f.seek(-37, 2)
        tail = f.read(37)
    return tail[-8:] == MCAP_MAGIC and tail[0] == 0x02


class _Message(NamedTuple):
    """A Message record: what the readers use of it."""

    channel_id: int
    log_time: int
    publish_time: int
    data: bytes


_MESSAGE_HEAD = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time


def _chunk_records(body: bytes, scan: _Scan, decode_messages: bool) -> Iterator[_Message]:
    """The records inside one Chunk record (CRC checked): schemas and channels go to ``scan``,
    messages are counted and yielded. Parsed with struct: the mcap record classes cost ~30 us
    per message, this ~1 us."""
    from mcap.data_stream import ReadDataStream
    from mcap.records import Chunk
    from mcap.stream_reader import get_chunk_data_stream

    chunk = Chunk.read(ReadDataStream(io.BytesIO(body)))
    stream, size = get_chunk_data_stream(chunk, validate_crc=True)
    data = stream.read(size)
    pos, end = 0, len(data)
    counts: dict[int, int] = {}  # merged only once the whole chunk has been read
    unpack_head = _MESSAGE_HEAD.unpack_from
    while pos + 9 <= end:
        opcode = data[pos]
        (length,) = struct.unpack_from("<Q", data, pos + 1)
        start, stop = pos + 9, pos + 9 + length
        if stop > end:
            raise BagError("record runs past the end of its chunk")
        if opcode == 0x05:
            channel_id, _, log_time, publish_time = unpack_head(data, start)
            counts[channel_id] = counts.get(channel_id, 0) + 1
            if decode_messages:
                yield _Message(channel_id, log_time, publish_time, data[start + 22 : stop])
        elif opcode in (0x03, 0x04):
            _record_into(scan, opcode, data[start:stop])
        pos = stop
    for channel_id, n in counts.items():
        scan.counts[channel_id] = scan.counts.get(channel_id, 0) + n


def _record_into(scan: _Scan, opcode: int, body: bytes) -> None:
    """A Schema (0x03) or Channel (0x04) record into ``scan``."""
    from mcap.data_stream import ReadDataStream
    from mcap.records import Channel, Schema

    if opcode == 0x03:
        rec = Schema.read(ReadDataStream(io.BytesIO(body)))
        scan.schemas[rec.id] = (rec.name, rec.encoding, rec.data.decode())
    else:
        rec = Channel.read(ReadDataStream(io.BytesIO(body)))
        scan.channels[rec.id] = (rec.topic, rec.schema_id, dict(rec.metadata))


def _iter_mcap_records(path: Path, scan: _Scan, *, decode_messages: bool) -> Iterator[_Message]:
    """The messages of an MCAP file in file order (chunks opened), schemas and channels into
    ``scan``; stops at the first bad or truncated record and says why in ``scan``."""
    scan.size = path.stat().st_size
    with open(path, "rb") as f:
        if f.read(8) != MCAP_MAGIC:
            raise BagError(f"{path} is not an MCAP file (bad magic)")
        offset = 8
        scan.good_bytes = offset
        while True:
            head = f.read(9)
            if len(head) == 0:
                scan.stop_reason = "file ends without a footer (recorder stopped before closing)"
                return
            if len(head) < 9:
                scan.stop_reason = f"truncated record header at byte {offset}"
                return
            opcode, length = head[0], struct.unpack("<Q", head[1:])[0]
            body = f.read(length) if length <= scan.size - offset else b""
            if len(body) < length:
                scan.stop_reason = f"record at byte {offset} is cut off (last chunk not flushed)"
                return
            if opcode == 0x02:  # footer
                scan.complete = True
                scan.good_bytes = offset + 9 + length
                scan.stop_reason = ""
                return
            try:
                if opcode == 0x06:  # chunk: all or nothing, a half-read one yields nothing
                    messages = list(_chunk_records(body, scan, decode_messages))
                    yield from messages
                elif opcode in (0x03, 0x04):
                    _record_into(scan, opcode, body)
                elif opcode == 0x05:  # a message outside chunks (unchunked files)
                    channel_id, _, log_time, publish_time = _MESSAGE_HEAD.unpack_from(body, 0)
                    scan.counts[channel_id] = scan.counts.get(channel_id, 0) + 1
                    if decode_messages:
                        yield _Message(channel_id, log_time, publish_time, body[22:])
                # other records: data end, indexes, summary (repeats), metadata
            except Exception as exc:  # corrupt record: keep what came before it
                scan.stop_reason = f"record at byte {offset} unreadable ({type(exc).__name__})"
                return
            offset += 9 + length
            scan.good_bytes = offset


def _parse_qos(text: str) -> tuple[Mapping[str, Any], ...]:
    if not text:
        return ()
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError:
        return ()
    return tuple(data) if isinstance(data, list) else ()


class BagReader:
    """Reads a rosbag2 directory (ours or ``ros2 bag record``'s, MCAP or sqlite3) or one MCAP file.

    MCAP files are read record by record with the mcap library, whether or not they were closed:
    a bag left by a killed recorder (no ``metadata.yaml``, no summary) reads up to its last
    complete chunk, and ``notes`` says what was missing. Other storage (sqlite3) goes through
    rosbags' AnyReader. Messages decode with the schemas stored in the bag (Jazzy's definitions
    for types the bag does not describe).

    Raises:
        BagError: the path does not exist, is not a bag, or cannot be opened.
    """

    def __init__(self, path: Path | str) -> None:
        from rosbags.typesys import Stores, get_typestore

        self.path = Path(path)
        self.notes: list[str] = []
        self.complete = True
        self.topics: dict[str, TopicInfo] = {}
        self._any: Any = None
        self._files: list[Path] = []
        self._typestore = get_typestore(Stores.ROS2_JAZZY)
        if not self.path.exists():
            raise BagError(f"{self.path} does not exist")
        meta_path = self.path / "metadata.yaml"
        if self.path.is_dir() and meta_path.is_file():
            info = _read_metadata(meta_path)
            if info.get("storage_identifier", "mcap") != "mcap":
                self._open_any()
                return
            files = info.get("relative_file_paths") or [p.name for p in self.path.glob("*.mcap")]
            self._files = [self.path / f for f in files]
            missing = [f.name for f in self._files if not f.is_file()]
            if missing:
                raise BagError(f"{self.path}: metadata.yaml lists missing files {missing}")
        elif self.path.is_dir():
            self._files = sorted(self.path.glob("*.mcap"))
            if not self._files:
                raise BagError(f"{self.path} is not a bag: no metadata.yaml and no .mcap file")
            self.complete = False
            self.notes.append(
                f"no metadata.yaml (recorder not closed?): read by scanning the MCAP; "
                f"`apc_record --reindex {self.path}` repairs the bag"
            )
        elif _looks_like_mcap(self.path):
            self._files = [self.path]
        else:
            raise BagError(f"{self.path} is not a bag (neither a rosbag2 directory nor MCAP)")
        self._open_mcap()

    # opening ---------------------------------------------------------------------------------

    def _open_any(self) -> None:
        from rosbags.highlevel import AnyReader

        try:
            reader = AnyReader([self.path], default_typestore=self._typestore)
            reader.open()
        except Exception as exc:  # rosbags raises ReaderError, yaml errors, KeyError ...
            raise BagError(f"cannot read {self.path}: {exc}") from exc
        self._any = reader
        counts: dict[str, int] = {}
        types: dict[str, str] = {}
        qos: dict[str, tuple[Mapping[str, Any], ...]] = {}
        for conn in reader.connections:
            counts[conn.topic] = counts.get(conn.topic, 0) + conn.msgcount
            types[conn.topic] = conn.msgtype
            profiles = getattr(conn.ext, "offered_qos_profiles", ())
            qos[conn.topic] = tuple(_qos_to_dict(q) for q in profiles)
        self.topics = {t: TopicInfo(t, types[t], counts[t], qos.get(t, ())) for t in sorted(types)}

    def _open_mcap(self) -> None:
        counts: dict[str, int] = {}
        types: dict[str, str] = {}
        qos: dict[str, tuple[Mapping[str, Any], ...]] = {}
        for path in self._files:
            scan = _summary_or_scan(path)
            if not scan.complete:
                self.complete = False
                dropped = scan.size - scan.good_bytes
                self.notes.append(
                    f"{path.name}: {scan.stop_reason}; read up to byte {scan.good_bytes}"
                    + (f", the {dropped} bytes after it are lost" if dropped else "")
                )
            for cid, (topic, schema_id, meta) in scan.channels.items():
                name, encoding, text = scan.schemas.get(schema_id, ("", "", ""))
                types[topic] = name
                counts[topic] = counts.get(topic, 0) + scan.counts.get(cid, 0)
                qos[topic] = _parse_qos(meta.get("offered_qos_profiles", ""))
                if encoding == "ros2msg" and text:
                    self._register(name, text)
        self.topics = {t: TopicInfo(t, types[t], counts[t], qos.get(t, ())) for t in sorted(types)}

    def _register(self, msgtype: str, text: str) -> None:
        from rosbags.typesys.msg import get_types_from_msg

        try:
            if text == message_definition(msgtype):
                return  # what this installation defines: the Jazzy store has it (parsing: ~40 ms)
        except BagError:
            pass
        try:
            self._typestore.register(get_types_from_msg(text, _normalize(msgtype)))
        except Exception:  # conflicting or unparsable definition: keep Jazzy's
            self.notes.append(f"schema of {msgtype} not usable; decoding with Jazzy's definition")

    # reading ---------------------------------------------------------------------------------

    def messages(self, topics: Iterable[str] | None = None) -> Iterator[RawMessage]:
        """Serialized messages of ``topics`` (all if None) in file order, which for a recorder
        is receive order (log-time order for sqlite3 bags)."""
        wanted = None if topics is None else set(topics)
        if self._any is not None:
            conns = [c for c in self._any.connections if wanted is None or c.topic in wanted]
            if not conns:
                return
            for conn, ts, data in self._any.messages(connections=conns):
                yield RawMessage(conn.topic, conn.msgtype, int(ts), bytes(data))
            return
        for path in self._files:
            scan = _Scan()
            channel_of: dict[int, tuple[str, str] | None] = {}
            for rec in _iter_mcap_records(path, scan, decode_messages=True):
                target = channel_of.get(rec.channel_id, False)
                if target is False:
                    topic, schema_id, _ = scan.channels.get(rec.channel_id, ("", 0, {}))
                    name = scan.schemas.get(schema_id, ("",))[0]
                    target = (topic, name) if wanted is None or topic in wanted else None
                    channel_of[rec.channel_id] = target
                if target is not None:
                    yield RawMessage(target[0], target[1], rec.log_time, rec.data)

    def deserialize(self, message: RawMessage) -> Any:
        """CDR bytes -> a rosbags message object (fields as in the .msg; arrays as numpy)."""
        try:
            return self._typestore.deserialize_cdr(message.data, _normalize(message.msgtype))
        except Exception as exc:
            raise BagError(
                f"cannot decode a {message.msgtype} message on {message.topic}: {exc}"
            ) from exc

    def read(self, topics: Iterable[str]) -> dict[str, list[tuple[int, Any]]]:
        """Decoded messages per topic: ``{topic: [(log_time_ns, msg), ...]}`` for the topics
        present in the bag (absent ones are left out)."""
        wanted = [t for t in topics if t in self.topics]
        out: dict[str, list[tuple[int, Any]]] = {t: [] for t in wanted}
        for raw in self.messages(wanted):
            out[raw.topic].append((raw.log_time_ns, self.deserialize(raw)))
        return out

    def close(self) -> None:
        if self._any is not None:
            self._any.close()
            self._any = None

    def __enter__(self) -> BagReader:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _read_metadata(path: Path) -> dict[str, Any]:
    try:
        data = yaml.safe_load(path.read_text())
        info = data["rosbag2_bagfile_information"]
        if not isinstance(info, dict):
            raise TypeError("not a mapping")
        return info
    except (OSError, yaml.YAMLError, KeyError, TypeError) as exc:
        raise BagError(f"{path} is not a rosbag2 metadata file: {exc}") from exc


def _summary_or_scan(path: Path) -> _Scan:
    """Schemas, channels and counts of one MCAP file: from its summary when it has one (fast),
    else from a scan of every record."""
    scan = _Scan(size=path.stat().st_size)
    if _has_footer(path):
        from mcap.reader import make_reader

        try:
            with open(path, "rb") as f:
                summary = make_reader(f).get_summary()
            if summary is not None and summary.statistics is not None:
                for sid, sch in summary.schemas.items():
                    scan.schemas[sid] = (sch.name, sch.encoding, sch.data.decode())
                for cid, ch in summary.channels.items():
                    scan.channels[cid] = (ch.topic, ch.schema_id, dict(ch.metadata))
                scan.counts = dict(summary.statistics.channel_message_counts)
                scan.complete = True
                scan.good_bytes = scan.size
                return scan
        except Exception:  # a broken summary: fall back to the scan
            pass
    scan = _Scan()
    for _ in _iter_mcap_records(path, scan, decode_messages=False):
        pass
    return scan


def _looks_like_mcap(path: Path) -> bool:
    try:
        with open(path, "rb") as f:
            return f.read(8) == MCAP_MAGIC
    except OSError:
        return False


def _qos_to_dict(qos: Any) -> dict[str, Any]:
    """rosbags ``Qos`` -> `qos_profile_dict` form."""

    def duration(d: Any) -> dict[str, int]:
        return {"sec": int(d.sec), "nsec": int(d.nsec)}

    return qos_profile_dict(
        reliability=qos.reliability.name.lower(),
        durability=qos.durability.name.lower(),
        history=qos.history.name.lower(),
        depth=qos.depth,
        deadline=duration(qos.deadline),
        lifespan=duration(qos.lifespan),
        liveliness=qos.liveliness.name.lower(),
        liveliness_lease_duration=duration(qos.liveliness_lease_duration),
        avoid_ros_namespace_conventions=qos.avoid_ros_namespace_conventions,
    )


# --------------------------------------------------------------------------- repair


@dataclass(frozen=True)
class ReindexResult:
    """What `reindex` did: the message counts per topic and what could not be kept."""

    path: Path
    counts: Mapping[str, int]
    rewritten: bool
    dropped_bytes: int
    notes: tuple[str, ...]


def reindex(path: Path | str) -> ReindexResult:
    """Make a bag left by a killed recorder complete: every message up to the last flushed chunk
    goes into a new MCAP file with summary and footer, and ``metadata.yaml`` is written.

    A bag that is already complete is left alone. The old file is replaced only once the new one
    is closed.

    Raises:
        BagError: not a bag directory, or no MCAP file in it.
    """
    path = Path(path)
    if not path.is_dir():
        raise BagError(f"{path} is not a bag directory")
    mcaps = sorted(path.glob("*.mcap"))
    if not mcaps:
        raise BagError(f"{path} holds no .mcap file")
    if len(mcaps) > 1:
        raise BagError(f"{path} holds {len(mcaps)} .mcap files; reindex handles one")
    source = mcaps[0]
    has_meta = (path / "metadata.yaml").is_file()
    if has_meta and _has_footer(source):
        with BagReader(path) as bag:
            counts = {t.name: t.message_count for t in bag.topics.values()}
        return ReindexResult(path, counts, False, 0, ("bag is complete already",))

    tmp_dir = path / ".reindex.tmp"
    if tmp_dir.exists():
        shutil.rmtree(tmp_dir)
    scan = _Scan()
    writer = BagWriter(tmp_dir, file_name=source.name)
    try:
        channel_map: dict[int, int] = {}
        for rec in _iter_mcap_records(source, scan, decode_messages=True):
            if rec.channel_id not in channel_map:
                topic, schema_id, meta = scan.channels[rec.channel_id]
                name, _, text = scan.schemas.get(schema_id, ("", "", ""))
                channel_map[rec.channel_id] = writer.add_topic(
                    topic,
                    name,
                    msgdef=text or None,
                    offered_qos_profiles=_parse_qos(meta.get("offered_qos_profiles", "")),
                    type_description_hash=meta.get("topic_type_hash") or None,
                )
            writer.write(channel_map[rec.channel_id], rec.log_time, rec.data, rec.publish_time)
        # topics declared but never written keep their channel
        for cid, (topic, schema_id, meta) in scan.channels.items():
            if cid not in channel_map and schema_id in scan.schemas:
                name, _, text = scan.schemas[schema_id]
                writer.add_topic(
                    topic,
                    name,
                    msgdef=text or None,
                    offered_qos_profiles=_parse_qos(meta.get("offered_qos_profiles", "")),
                    type_description_hash=meta.get("topic_type_hash") or None,
                )
        counts = writer.close()
    except BaseException:
        writer.close()
        shutil.rmtree(tmp_dir, ignore_errors=True)
        raise
    os.replace(tmp_dir / source.name, source)
    os.replace(tmp_dir / "metadata.yaml", path / "metadata.yaml")
    shutil.rmtree(tmp_dir, ignore_errors=True)
    dropped = scan.size - scan.good_bytes if not scan.complete else 0
    notes = (scan.stop_reason,) if scan.stop_reason else ()
    return ReindexResult(path, counts, True, dropped, notes)
