"""rosbag2-compatible MCAP bags: writer, reader, info, reindex and playback.

A bag is a directory ``<dir>/`` holding ``<dir name>_0.mcap`` and ``metadata.yaml`` (rosbag2
metadata version 9, ``ros_distro: jazzy``), so ``ros2 bag info/play``, Foxglove and the
``rosbags`` library open it. The file format is written by the ``mcap`` library (profile
``ros2``, schema encoding ``ros2msg`` with the full definition text of
:func:`flex_msgs_util.msgs.message_definition`, message encoding ``cdr``); the CDR payloads
are whatever ``rclpy.serialization`` (or a raw subscription) produced. Neither is written by
hand here; the only hand-written byte access is :func:`header_stamp_ns` (8 bytes of a CDR
header stamp, see there).

Chunks and crash safety
    Messages are grouped in zstd-compressed chunks. :class:`BagWriter` closes a chunk and
    hands it to the OS (``mcap.writer.Writer.flush``: finish the chunk in progress, write it
    with its message indexes, flush the stream) as soon as the first of these happens:
    the chunk holds ``chunk_size`` bytes (uncompressed), its messages span
    ``max_unflushed_s`` of log time, or it has been open ``max_unflushed_s`` of wall time
    (a background thread watches the last condition while no message arrives). Nothing
    else is flushed per message. ``metadata.yaml`` is written when the bag is created and
    rewritten (atomically, at most every :data:`METADATA_PERIOD_S`) after chunks were
    flushed, describing the data on disk at that moment. So a writer killed hard (SIGKILL,
    ``os._exit``) loses at most the last ``max_unflushed_s`` of data (plus the delivery
    time) and leaves a bag folder with a ``metadata.yaml``; its file has no summary and no
    footer: :class:`BagReader` reads it (stream fallback) and :func:`reindex` turns it into
    a complete file that ``mcap``'s footer-based reader and ``rosbags`` accept. zstd is
    chosen over lz4 for the better ratio on numeric CDR data at a cost (about 1 ms per
    256 KiB chunk) that is negligible at the stack's data rates; every reader of the stack
    (rosbag2, Foxglove, ``mcap``, ``rosbags``) decodes it.

Log time
    The writer takes the log time it is given; it need not increase: MCAP allows any order,
    the chunk and message indexes carry the times, and every reader used here yields log-time
    order (``mcap``'s indexed reader and ``rosbags`` merge the time-sorted content of the
    chunks; :class:`BagReader`'s stream fallback sorts). The recorder node writes sim time.

QoS
    ``offered_qos_profiles`` is the rosbag2 Jazzy YAML of a list of profiles (policy names
    such as ``keep_last``/``reliable``, durations as ``{sec, nsec}``). It is a YAML *string*
    in the MCAP channel metadata and, as Jazzy's version-9 ``metadata.yaml`` does, a YAML
    *list* in ``metadata.yaml``.

Errors
    Bad input (a path that is no bag, a file that is no MCAP, an unreadable
    ``metadata.yaml``) raises :class:`BagError` (a ValueError) or FileNotFoundError with a
    one-line text naming the path or field and what was expected.

Undecodable messages
    A bag records what the wire carried, which may include bytes that are no valid CDR of
    the topic's type (a foreign publisher's malformed message). They are kept as recorded
    (:meth:`BagReader.messages`, :func:`play`); :meth:`BagReader.decoded_messages`, which
    every reader of the stack builds on, skips and counts them
    (:attr:`BagReader.undecodable`) and logs one warning line per pass that found new
    ones; :func:`bag_info` counts them per topic (``undecodable``) and in total.

Nothing here imports ``rclpy`` at module level: :class:`BagWriter`, :class:`BagReader`,
:func:`bag_info` and :func:`reindex` work without ROS; :meth:`BagReader.deserialize` and
:func:`play` import it when called.

Modules
    :mod:`~flex_msgs_util.bag.qos` (``offered_qos_profiles`` YAML, :func:`adapt_qos`),
    :mod:`~flex_msgs_util.bag.cdr` (:func:`serialize`, :func:`header_stamp_ns`),
    :mod:`~flex_msgs_util.bag.metadata` (``metadata.yaml``),
    :mod:`~flex_msgs_util.bag.writer` (:class:`BagWriter`),
    :mod:`~flex_msgs_util.bag.reader` (:class:`BagReader`, :func:`bag_info`,
    :func:`format_bag_info`), :mod:`~flex_msgs_util.bag.reindexing`,
    :mod:`~flex_msgs_util.bag.playback` and :mod:`~flex_msgs_util.bag.errors`
    (:class:`BagError`). Every public name is re-exported here: import from
    ``flex_msgs_util.bag``.
"""

from __future__ import annotations

from .cdr import header_stamp_ns, serialize
from .errors import BagError
from .metadata import METADATA_FILE as METADATA_FILE
from .metadata import METADATA_VERSION as METADATA_VERSION
from .metadata import ROS_DISTRO as ROS_DISTRO
from .playback import PROGRESS_PERIOD_S as PROGRESS_PERIOD_S
from .playback import play
from .qos import adapt_qos, qos_profile_to_yaml, qos_profiles_from_yaml
from .reader import BagMessage, BagReader, TopicInfo, bag_info, format_bag_info
from .reindexing import reindex
from .writer import DEFAULT_CHUNK_SIZE, DEFAULT_MAX_UNFLUSHED_S, BagWriter
from .writer import LIBRARY as LIBRARY
from .writer import METADATA_PERIOD_S as METADATA_PERIOD_S

__all__ = [
    "DEFAULT_CHUNK_SIZE",
    "DEFAULT_MAX_UNFLUSHED_S",
    "BagError",
    "BagMessage",
    "BagReader",
    "BagWriter",
    "TopicInfo",
    "adapt_qos",
    "bag_info",
    "format_bag_info",
    "header_stamp_ns",
    "play",
    "qos_profile_to_yaml",
    "qos_profiles_from_yaml",
    "reindex",
    "serialize",
]
