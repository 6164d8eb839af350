"""`BagReader`: a bag read back, closed or not (ours, ``ros2 bag record``'s; MCAP, or sqlite3
through rosbags)."""

from __future__ import annotations

import io
import struct
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import yaml

from msg_tools.bag.definitions import (
    MCAP_MAGIC,
    BagError,
    _normalize,
    message_definition,
    qos_profile_dict,
)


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


