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

from msg_tools.bag.definitions import (
    INFINITE_DURATION,
    MCAP_MAGIC,
    ROSBAG2_VERSION,
    SEPARATOR,
    BagError,
    message_definition,
    qos_profile_dict,
    type_hash,
)
from msg_tools.bag.reader import BagReader, RawMessage, TopicInfo
from msg_tools.bag.repair import ReindexResult, reindex
from msg_tools.bag.writer import BagWriter

__all__ = [
    "INFINITE_DURATION",
    "MCAP_MAGIC",
    "ROSBAG2_VERSION",
    "SEPARATOR",
    "BagError",
    "BagReader",
    "BagWriter",
    "RawMessage",
    "ReindexResult",
    "TopicInfo",
    "message_definition",
    "qos_profile_dict",
    "reindex",
    "type_hash",
]
