"""`reindex`: a bag left by a killed recorder rewritten into a complete one."""

from __future__ import annotations

import os
import shutil
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

from msg_tools.bag.definitions import (
    BagError,
)
from msg_tools.bag.reader import (
    BagReader,
    _has_footer,
    _iter_mcap_records,
    _parse_qos,
    _Scan,
)
from msg_tools.bag.writer import BagWriter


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
