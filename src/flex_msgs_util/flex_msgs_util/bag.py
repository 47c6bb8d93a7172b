"""rosbag2-compatible MCAP bags: writer, reader, info and playback.

A bag is a directory ``<dir>/`` holding ``<dir name>_0.mcap`` and ``metadata.yaml`` (rosbag2
metadata version 9, ``ros_distro: jazzy``), so ``ros2 bag info/play``, Foxglove and the
``rosbags`` library open it. The file format is written by the ``mcap`` library (profile
``ros2``, schema encoding ``ros2msg`` with the full definition text of
:func:`flex_msgs_util.msgs.message_definition`, message encoding ``cdr``); the CDR payloads
are whatever ``rclpy.serialization`` (or a raw subscription) produced. Neither is written by
hand here.

Chunks and crash safety
    Messages are grouped in zstd-compressed chunks of :data:`DEFAULT_CHUNK_SIZE` bytes
    (uncompressed). A chunk reaches the OS as soon as it is complete (the file is flushed
    after every write), so a writer killed hard (SIGKILL, ``os._exit``) leaves a file whose
    complete chunks are readable with :class:`BagReader` (stream fallback); only the summary
    and footer, the last partial chunk and ``metadata.yaml`` are missing. ``mcap``'s
    footer-based reader refuses such a file. zstd is chosen over lz4 for the better ratio
    on numeric CDR data at a cost (about 1 ms per 256 KiB chunk) that is negligible at
    the stack's data rates; every reader of the stack (rosbag2, Foxglove, ``mcap``,
    ``rosbags``) decodes it. A smaller chunk loses less on a crash and compresses worse.

QoS
    ``offered_qos_profiles`` is the rosbag2 Jazzy YAML of a list of profiles (policy names
    such as ``keep_last``/``reliable``, durations as ``{sec, nsec}``). It is a YAML *string*
    in the MCAP channel metadata and, as Jazzy's version-9 ``metadata.yaml`` does, a YAML
    *list* in ``metadata.yaml``.

Nothing here imports ``rclpy`` at module level: :class:`BagWriter`, :class:`BagReader` and
:func:`bag_info` work without ROS; :meth:`BagReader.deserialize` and :func:`play` import it
when called.
"""

from __future__ import annotations

import heapq
import math
import os
import struct
import threading
import time
from collections.abc import Mapping
from pathlib import Path
from typing import NamedTuple

import yaml
from mcap import __version__ as _MCAP_VERSION
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Channel, Message, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from .msgs import get_message_class, message_definition, type_description_hash

__all__ = [
    "DEFAULT_CHUNK_SIZE",
    "BagError",
    "BagMessage",
    "BagReader",
    "BagWriter",
    "TopicInfo",
    "adapt_qos",
    "bag_info",
    "format_bag_info",
    "play",
    "qos_profile_to_yaml",
    "qos_profiles_from_yaml",
    "serialize",
]

#: Uncompressed chunk size in bytes (rosbag2's MCAP default is 768 KiB; smaller loses less
#: data when the recorder is killed hard: about 0.2 s of the stack's traffic).
DEFAULT_CHUNK_SIZE = 256 * 1024
METADATA_FILE = "metadata.yaml"
METADATA_VERSION = 9
ROS_DISTRO = "jazzy"
LIBRARY = f"flex_msgs_util.bag (mcap-python {_MCAP_VERSION})"
_MAGIC = b"\x89MCAP0\r\n"
_U64 = 2**64
_INFINITE_NS = 2**63 - 1
_COMPRESSIONS = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4,
                 "none": CompressionType.NONE, "": CompressionType.NONE}
# What a truncated or corrupt MCAP file raises inside the mcap library.
_READ_ERRORS = (McapError, EOFError, OSError, ValueError, struct.error, KeyError)


class BagError(ValueError):
    """A bag cannot be written or read as asked; the text names the path, topic or field."""


class TopicInfo(NamedTuple):
    """One topic of a bag."""

    name: str
    type: str
    count: int


class BagMessage(NamedTuple):
    """One recorded message: serialized CDR bytes and its log time."""

    topic: str
    type_name: str
    log_time_ns: int
    data: bytes


# --------------------------------------------------------------------------- QoS


def _policy_name(value):
    name = getattr(value, "name", None)
    if name is None:
        raise BagError(f"QoS policy value {value!r} is not an rclpy policy enum")
    return name.lower()


def _duration_dict(duration):
    ns = int(getattr(duration, "nanoseconds", duration))
    sec, nsec = divmod(ns, 1_000_000_000)
    return {"sec": sec, "nsec": nsec}


def _qos_dict(qos):
    try:
        return {
            "history": _policy_name(qos.history),
            "depth": int(qos.depth),
            "reliability": _policy_name(qos.reliability),
            "durability": _policy_name(qos.durability),
            "deadline": _duration_dict(qos.deadline),
            "lifespan": _duration_dict(qos.lifespan),
            "liveliness": _policy_name(qos.liveliness),
            "liveliness_lease_duration": _duration_dict(qos.liveliness_lease_duration),
            "avoid_ros_namespace_conventions": bool(qos.avoid_ros_namespace_conventions),
        }
    except AttributeError as exc:
        raise BagError(f"not a QoS profile: {qos!r} ({exc})") from None


def qos_profile_to_yaml(qos):
    """Serialize QoS profile(s) as rosbag2 (Jazzy) writes ``offered_qos_profiles``.

    Parameters
    ----------
    qos : rclpy.qos.QoSProfile or iterable of QoSProfile
        One profile or the offered profiles of all publishers of a topic.

    Returns
    -------
    str
        YAML list of mappings with keys history, depth, reliability, durability, deadline,
        lifespan, liveliness, liveliness_lease_duration, avoid_ros_namespace_conventions;
        ``''`` for an empty iterable.
    """
    profiles = [qos] if hasattr(qos, "reliability") else list(qos)
    if not profiles:
        return ""
    return yaml.safe_dump([_qos_dict(q) for q in profiles], sort_keys=False,
                          default_flow_style=False).strip()


def _parse_qos_list(text, where="offered_qos_profiles"):
    """Parse an offered_qos_profiles value (YAML string or list) into a list of dicts."""
    if text is None or text == "":
        return []
    items = yaml.safe_load(text) if isinstance(text, str) else text
    if items is None:
        return []
    if not isinstance(items, list) or not all(isinstance(i, Mapping) for i in items):
        raise BagError(f"{where} must be a YAML list of QoS mappings, got {text!r}")
    return [dict(i) for i in items]


def _enum_value(enum_cls, value, key):
    if isinstance(value, int) and not isinstance(value, bool):
        try:
            return enum_cls(value)
        except ValueError:
            pass
    elif isinstance(value, str):
        try:
            return enum_cls[value.upper()]
        except KeyError:
            pass
    raise BagError(f"QoS {key}: unknown value {value!r}")


def qos_profiles_from_yaml(text):
    """Parse ``offered_qos_profiles`` YAML back into ``rclpy.qos.QoSProfile`` objects.

    Accepts Jazzy policy names and the integer values of older rosbag2 versions.

    Raises
    ------
    BagError
        Malformed YAML or an unknown policy value (the message names the key).
    """
    from rclpy.duration import Duration
    from rclpy.qos import (
        DurabilityPolicy,
        HistoryPolicy,
        LivelinessPolicy,
        QoSProfile,
        ReliabilityPolicy,
    )

    def duration(item, key):
        value = item.get(key, {"sec": 0, "nsec": 0})
        try:
            ns = int(value["sec"]) * 1_000_000_000 + int(value["nsec"])
        except (TypeError, KeyError, ValueError):
            raise BagError(f"QoS {key} must be {{sec, nsec}}, got {value!r}") from None
        return Duration(nanoseconds=min(ns, _INFINITE_NS))

    out = []
    for item in _parse_qos_list(text):
        history = _enum_value(HistoryPolicy, item.get("history", "keep_last"), "history")
        depth = int(item.get("depth", 0))
        if history in (HistoryPolicy.UNKNOWN, HistoryPolicy.SYSTEM_DEFAULT):
            history = HistoryPolicy.KEEP_LAST
        profile = QoSProfile(
            history=history,
            depth=depth if depth > 0 else 10,
            reliability=_enum_value(ReliabilityPolicy, item.get("reliability", "reliable"),
                                    "reliability"),
            durability=_enum_value(DurabilityPolicy, item.get("durability", "volatile"),
                                   "durability"),
            deadline=duration(item, "deadline"),
            lifespan=duration(item, "lifespan"),
            liveliness=_enum_value(LivelinessPolicy, item.get("liveliness", "automatic"),
                                   "liveliness"),
            liveliness_lease_duration=duration(item, "liveliness_lease_duration"),
            avoid_ros_namespace_conventions=bool(
                item.get("avoid_ros_namespace_conventions", False)),
        )
        out.append(profile)
    return out


def adapt_qos(offered, depth=100):
    """A QoS profile compatible with every offered profile (rosbag2's adaptation rule).

    Reliable only if every offer is reliable, else best effort; transient-local only if
    every offer is transient-local (a transient-local request is incompatible with a
    volatile offer), else volatile. History keep-last ``depth``; deadline, lifespan and
    liveliness stay at their defaults (they would only add incompatibilities). With no
    offer at all the result is reliable/volatile.

    Parameters
    ----------
    offered : iterable of rclpy.qos.QoSProfile
        E.g. ``[i.qos_profile for i in node.get_publishers_info_by_topic(topic)]``.
    depth : int, optional
        Queue depth of the result.

    Returns
    -------
    rclpy.qos.QoSProfile
    """
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    offered = list(offered)
    reliable = all(q.reliability == ReliabilityPolicy.RELIABLE for q in offered)
    transient = bool(offered) and all(
        q.durability == DurabilityPolicy.TRANSIENT_LOCAL for q in offered)
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=int(depth),
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=(DurabilityPolicy.TRANSIENT_LOCAL if transient
                    else DurabilityPolicy.VOLATILE),
    )


# --------------------------------------------------------------------------- CDR


def serialize(msg):
    """CDR-serialize a message with ``rclpy.serialization``, trimmed to its exact length.

    ``rclpy.serialization.serialize_message`` (rmw_fastrtps, Jazzy) returns a buffer of the
    *estimated* size, which for some types (e.g. ``trajectory_msgs/JointTrajectory``) is up
    to 7 bytes longer than the CDR data, with uninitialised trailing bytes. ROS readers
    ignore them but ``rosbags`` rejects the message ("CDR message size mismatch"), and what
    a subscription receives is the exact length. The true end is the shortest prefix that
    still deserializes (found by bisection over the last 8 lengths).

    Returns
    -------
    bytes
    """
    from rclpy.serialization import deserialize_message, serialize_message

    raw = serialize_message(msg)
    cls = type(msg)

    def ok(k):
        try:
            deserialize_message(raw[:k], cls)
        except Exception:  # noqa: BLE001 - rclpy raises RMWError (not exported) when short
            return False
        return True

    lo, hi = max(4, len(raw) - 7), len(raw)  # raw[:hi] deserializes
    if not ok(lo):
        while hi - lo > 1:  # invariant: raw[:lo] fails, raw[:hi] works
            mid = (lo + hi) // 2
            if ok(mid):
                hi = mid
            else:
                lo = mid
        return raw[:hi]
    return raw[:lo]


# --------------------------------------------------------------------------- writer


def _check_time(value, name):
    if isinstance(value, bool):
        raise BagError(f"{name} must be an integer number of nanoseconds, got {value!r}")
    try:
        value = int(value.__index__())
    except (AttributeError, TypeError):
        raise BagError(f"{name} must be an integer number of nanoseconds, got {value!r}")\
            from None
    if not 0 <= value < _U64:
        raise BagError(f"{name} must be in [0, 2**64) ns, got {value}")
    return value


class _Topic:
    __slots__ = ("name", "type_name", "qos_yaml", "type_hash", "channel_id", "count",
                 "sequence")

    def __init__(self, name, type_name, qos_yaml, type_hash, channel_id):
        self.name, self.type_name, self.qos_yaml = name, type_name, qos_yaml
        self.type_hash, self.channel_id = type_hash, channel_id
        self.count = 0
        self.sequence = 0


class BagWriter:
    """Write a rosbag2-style MCAP bag directory.

    Parameters
    ----------
    directory : str or os.PathLike
        Bag directory to create (may exist if empty). The MCAP file is
        ``<directory>/<directory name>_0.mcap``.
    qos_by_topic : mapping, optional
        Default ``offered_qos_profiles`` per topic name for :meth:`add_topic` (values: YAML
        string, QoSProfile or list of QoSProfile).
    chunk_size : int, optional
        Uncompressed chunk size in bytes.
    compression : {'zstd', 'lz4', 'none'}, optional
        Chunk compression.
    custom_data : mapping of str to str, optional
        ``custom_data`` of metadata.yaml.

    Notes
    -----
    Use as a context manager or call :meth:`close` (idempotent) to write the MCAP summary
    and footer and ``metadata.yaml``. :meth:`write` is thread-safe.
    """

    def __init__(self, directory, qos_by_topic=None, *, chunk_size=DEFAULT_CHUNK_SIZE,
                 compression="zstd", custom_data=None):
        self.directory = Path(directory)
        if compression not in _COMPRESSIONS:
            raise BagError(f"compression must be one of zstd, lz4, none; got {compression!r}")
        if isinstance(chunk_size, bool) or not isinstance(chunk_size, int) or chunk_size < 1:
            raise BagError(f"chunk_size must be a positive integer, got {chunk_size!r}")
        self._custom_data = {str(k): str(v) for k, v in dict(custom_data or {}).items()}
        self._qos_by_topic = {}
        for topic, qos in dict(qos_by_topic or {}).items():
            self._qos_by_topic[topic] = qos if isinstance(qos, str) else qos_profile_to_yaml(qos)
        if self.directory.exists():
            if not self.directory.is_dir():
                raise BagError(f"bag directory {self.directory} exists and is not a directory")
            if any(self.directory.iterdir()):
                raise BagError(f"bag directory {self.directory} exists and is not empty")
        self.directory.mkdir(parents=True, exist_ok=True)
        self.path = self.directory / f"{self.directory.resolve().name}_0.mcap"
        self._fh = open(self.path, "xb")  # noqa: SIM115 - closed in close()
        self._writer = Writer(self._fh, chunk_size=chunk_size,
                              compression=_COMPRESSIONS[compression])
        self._writer.start(profile="ros2", library=LIBRARY)
        self._fh.flush()
        self._lock = threading.Lock()
        self._topics: dict[str, _Topic] = {}
        self._schemas: dict[str, int] = {}
        self._start = None
        self._end = None
        self._closed = False

    # -- properties
    @property
    def closed(self):
        """True once :meth:`close` ran."""
        return self._closed

    @property
    def counts(self):
        """Messages written per topic (a new dict)."""
        with self._lock:
            return {name: t.count for name, t in self._topics.items()}

    @property
    def message_count(self):
        """Total messages written."""
        with self._lock:
            return sum(t.count for t in self._topics.values())

    def has_topic(self, name):
        """Whether ``name`` was added."""
        return name in self._topics

    # -- writing
    def add_topic(self, name, type_name, qos_yaml=None, *, type_hash=None):
        """Register a topic (MCAP schema and channel). Adding it again is a no-op.

        Parameters
        ----------
        name : str
            Topic name as it will be replayed (fully qualified, e.g. ``/joint_states``).
        type_name : str
            ``'pkg/msg/Type'``.
        qos_yaml : str, optional
            ``offered_qos_profiles`` (see :func:`qos_profile_to_yaml`); default from
            ``qos_by_topic`` or ``''``.
        type_hash : str, optional
            ``RIHS01_...`` hash; default from the installed type description.

        Returns
        -------
        int
            The MCAP channel id.

        Raises
        ------
        BagError
            Closed bag, empty name, the topic already added with another type, or a
            malformed ``qos_yaml``. ``MessageError`` for an unknown type.
        """
        if not isinstance(name, str) or not name:
            raise BagError(f"topic name must be a non-empty string, got {name!r}")
        with self._lock:
            if self._closed:
                raise BagError(f"bag {self.directory} is closed; cannot add topic {name!r}")
            existing = self._topics.get(name)
            if existing is not None:
                if existing.type_name != type_name:
                    raise BagError(f"topic {name!r} already added with type "
                                   f"{existing.type_name!r}, not {type_name!r}")
                return existing.channel_id
            if qos_yaml is None:
                qos_yaml = self._qos_by_topic.get(name, "")
            elif not isinstance(qos_yaml, str):
                qos_yaml = qos_profile_to_yaml(qos_yaml)
            _parse_qos_list(qos_yaml, f"offered_qos_profiles of topic {name!r}")
            definition = message_definition(type_name)
            if type_hash is None:
                type_hash = type_description_hash(type_name)
            schema_id = self._schemas.get(type_name)
            if schema_id is None:
                schema_id = self._writer.register_schema(
                    name=type_name, encoding="ros2msg", data=definition.encode("utf-8"))
                self._schemas[type_name] = schema_id
            metadata = {"offered_qos_profiles": qos_yaml}
            if type_hash:
                metadata["topic_type_hash"] = type_hash
            channel_id = self._writer.register_channel(
                topic=name, message_encoding="cdr", schema_id=schema_id, metadata=metadata)
            self._topics[name] = _Topic(name, type_name, qos_yaml, type_hash or "", channel_id)
            return channel_id

    def write(self, topic, data, log_time_ns, publish_time_ns=None):
        """Append one serialized message.

        Parameters
        ----------
        topic : str
            A topic added with :meth:`add_topic`.
        data : bytes-like
            CDR-serialized message.
        log_time_ns : int
            Log (receive) time, integer ns.
        publish_time_ns : int, optional
            Publish time, integer ns; defaults to ``log_time_ns``.

        Raises
        ------
        BagError
            Closed bag, unknown topic, non-bytes data or a bad time.
        """
        log_time_ns = _check_time(log_time_ns, "log_time_ns")
        publish_time_ns = (log_time_ns if publish_time_ns is None
                           else _check_time(publish_time_ns, "publish_time_ns"))
        if not isinstance(data, bytes | bytearray | memoryview):
            raise BagError(f"data for topic {topic!r} must be bytes, got {type(data).__name__}")
        with self._lock:
            if self._closed:
                raise BagError(f"bag {self.directory} is closed; cannot write to {topic!r}")
            entry = self._topics.get(topic)
            if entry is None:
                raise BagError(f"topic {topic!r} was not added to bag {self.directory}")
            entry.sequence += 1
            self._writer.add_message(channel_id=entry.channel_id, log_time=log_time_ns,
                                     data=bytes(data), publish_time=publish_time_ns,
                                     sequence=entry.sequence % 2**32)
            # A completed chunk goes to the OS now, so a hard kill keeps it.
            self._fh.flush()
            entry.count += 1
            self._start = log_time_ns if self._start is None else min(self._start, log_time_ns)
            self._end = log_time_ns if self._end is None else max(self._end, log_time_ns)

    def write_message(self, topic, msg, log_time_ns, publish_time_ns=None):
        """Serialize ``msg`` with :func:`serialize` and :meth:`write` it."""
        self.write(topic, serialize(msg), log_time_ns, publish_time_ns)

    # -- closing
    def metadata(self):
        """The ``metadata.yaml`` content (a dict) for what was written so far."""
        with self._lock:
            return self._metadata_locked()

    def _metadata_locked(self):
        start = self._start or 0
        duration = 0 if self._start is None else self._end - self._start
        total = sum(t.count for t in self._topics.values())
        topics = [
            {
                "topic_metadata": {
                    "name": t.name,
                    "type": t.type_name,
                    "serialization_format": "cdr",
                    "offered_qos_profiles": _parse_qos_list(t.qos_yaml),
                    "type_description_hash": t.type_hash,
                },
                "message_count": t.count,
            }
            for t in self._topics.values()
        ]
        return {
            "rosbag2_bagfile_information": {
                "version": METADATA_VERSION,
                "storage_identifier": "mcap",
                "duration": {"nanoseconds": duration},
                "starting_time": {"nanoseconds_since_epoch": start},
                "message_count": total,
                "topics_with_message_count": topics,
                "compression_format": "",
                "compression_mode": "",
                "relative_file_paths": [self.path.name],
                "files": [{
                    "path": self.path.name,
                    "starting_time": {"nanoseconds_since_epoch": start},
                    "duration": {"nanoseconds": duration},
                    "message_count": total,
                }],
                "custom_data": dict(self._custom_data) or None,
                "ros_distro": ROS_DISTRO,
            }
        }

    def close(self):
        """Finish the MCAP (summary, footer) and write ``metadata.yaml``. Idempotent."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            meta = self._metadata_locked()
            try:
                # rosbag2's MCAP plugin stores the bag metadata in the file as well.
                self._writer.add_metadata("rosbag2", {"serialized_metadata": yaml.safe_dump(
                    meta["rosbag2_bagfile_information"], sort_keys=False)})
                self._writer.finish()
                self._fh.flush()
                os.fsync(self._fh.fileno())
            finally:
                self._fh.close()
            tmp = self.directory / (METADATA_FILE + ".tmp")
            tmp.write_text(yaml.safe_dump(meta, sort_keys=False, default_flow_style=False),
                           encoding="utf-8")
            tmp.replace(self.directory / METADATA_FILE)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False


# --------------------------------------------------------------------------- reader


def _has_footer(path):
    """Cheap check: the file ends with the MCAP magic (a finished writer wrote it)."""
    size = path.stat().st_size
    if size < 2 * len(_MAGIC):
        return False
    with open(path, "rb") as fh:
        fh.seek(-len(_MAGIC), os.SEEK_END)
        return fh.read(len(_MAGIC)) == _MAGIC


class _McapFile:
    """One MCAP file: summary-indexed when finished, else scanned with the stream reader."""

    def __init__(self, path):
        self.path = path
        self.complete = False
        self.truncated = False
        self.channels: dict[int, Channel] = {}
        self.schemas: dict[int, Schema] = {}
        self.counts: dict[int, int] = {}
        self._scanned: list[tuple[int, int, int, bytes]] | None = None
        summary = None
        if _has_footer(path):
            try:
                with open(path, "rb") as fh:
                    summary = make_reader(fh).get_summary()
            except _READ_ERRORS:
                summary = None
        if summary is not None and summary.statistics is not None:
            self.complete = True
            self.channels = dict(summary.channels)
            self.schemas = dict(summary.schemas)
            self.counts = {cid: int(summary.statistics.channel_message_counts.get(cid, 0))
                           for cid in self.channels}
        else:
            self._scan()

    def _scan(self):
        """Read every complete record up to the first truncated or corrupt one."""
        messages = []
        with open(self.path, "rb") as fh:
            try:
                for record in StreamReader(fh, validate_crcs=True).records:
                    if isinstance(record, Schema):
                        self.schemas[record.id] = record
                    elif isinstance(record, Channel):
                        self.channels[record.id] = record
                    elif isinstance(record, Message):
                        if record.channel_id not in self.channels:
                            continue
                        messages.append((record.log_time, len(messages), record.channel_id,
                                         record.data))
            except _READ_ERRORS:
                self.truncated = True
        messages.sort()
        self._scanned = messages
        self.counts = {cid: 0 for cid in self.channels}
        for _, _, cid, _ in messages:
            self.counts[cid] += 1

    def iter_messages(self, topics):
        """Yield ``(log_time, topic, type_name, data)`` in log-time order."""
        if self._scanned is not None:
            for log_time, _, cid, data in self._scanned:
                channel = self.channels[cid]
                if topics is None or channel.topic in topics:
                    yield log_time, channel.topic, self._type(channel), data
            return
        with open(self.path, "rb") as fh:
            reader = make_reader(fh)
            for schema, channel, message in reader.iter_messages(
                    topics=None if topics is None else list(topics), log_time_order=True):
                type_name = schema.name if schema is not None else ""
                yield message.log_time, channel.topic, type_name, message.data

    def _type(self, channel):
        schema = self.schemas.get(channel.schema_id)
        return schema.name if schema is not None else ""


class BagReader:
    """Read a bag directory (with or without ``metadata.yaml``) or a bare ``.mcap`` file.

    Finished files are read through their summary (chunk indexes); a file without footer
    (writer killed) is scanned with ``mcap.stream_reader.StreamReader`` up to its last
    complete chunk, and :attr:`complete` is False.

    Parameters
    ----------
    path : str or os.PathLike

    Raises
    ------
    FileNotFoundError
        No such path.
    BagError
        A directory without MCAP files, or a ``metadata.yaml`` naming missing files.
    """

    def __init__(self, path):
        self.path = Path(path)
        self.metadata = None
        if self.path.is_file():
            files = [self.path]
        elif self.path.is_dir():
            meta_path = self.path / METADATA_FILE
            if meta_path.is_file():
                with open(meta_path, encoding="utf-8") as fh:
                    self.metadata = yaml.safe_load(fh)
                try:
                    info = self.metadata["rosbag2_bagfile_information"]
                    rel = list(info["relative_file_paths"])
                except (TypeError, KeyError):
                    raise BagError(f"{meta_path} has no rosbag2_bagfile_information."
                                   "relative_file_paths") from None
                files = [self.path / r for r in rel]
                missing = [str(f) for f in files if not f.is_file()]
                if missing:
                    raise BagError(f"{meta_path} names missing files: {missing}")
            else:
                files = sorted(self.path.glob("*.mcap"))
            if not files:
                raise BagError(f"bag directory {self.path} contains no .mcap file")
        else:
            raise FileNotFoundError(f"no bag at {self.path}")
        self.files = files
        self._files = [_McapFile(f) for f in files]
        self._topics = self._collect_topics()

    def _collect_topics(self):
        topics: dict[str, dict] = {}
        for f in self._files:
            for cid, channel in f.channels.items():
                entry = topics.setdefault(channel.topic, {
                    "type": f._type(channel), "count": 0,
                    "offered_qos_profiles": channel.metadata.get("offered_qos_profiles", ""),
                    "type_description_hash": channel.metadata.get("topic_type_hash", ""),
                    "encoding": channel.message_encoding})
                entry["count"] += f.counts.get(cid, 0)
        return topics

    @property
    def complete(self):
        """True if every file has its summary and footer (the writer was closed)."""
        return all(f.complete for f in self._files)

    def topics(self):
        """Topics in the bag.

        Returns
        -------
        list of TopicInfo
            ``(name, type, count)``, sorted by name.
        """
        return [TopicInfo(name, e["type"], e["count"]) for name, e in sorted(self._topics.items())]

    def offered_qos_profiles(self, topic):
        """The recorded ``offered_qos_profiles`` YAML string of a topic."""
        return self._entry(topic)["offered_qos_profiles"]

    def type_name(self, topic):
        """The message type ``pkg/msg/Type`` of a topic."""
        return self._entry(topic)["type"]

    def _entry(self, topic):
        try:
            return self._topics[topic]
        except KeyError:
            raise BagError(f"topic {topic!r} not in bag {self.path} "
                           f"(has {sorted(self._topics)})") from None

    def _select(self, topics):
        if topics is None:
            return None
        topics = [topics] if isinstance(topics, str) else list(topics)
        for t in topics:
            self._entry(t)
        return set(topics)

    def messages(self, topics=None):
        """Yield recorded messages in log-time order.

        Parameters
        ----------
        topics : str or iterable of str, optional
            Only these topics (each must be in the bag).

        Yields
        ------
        BagMessage
            ``(topic, type_name, log_time_ns, data)``.
        """
        selected = self._select(topics)
        streams = [f.iter_messages(selected) for f in self._files]
        for log_time, topic, type_name, data in heapq.merge(*streams, key=lambda m: m[0]):
            yield BagMessage(topic, type_name, int(log_time), bytes(data))

    @staticmethod
    def deserialize(data, type_name):
        """Deserialize CDR bytes into a message of ``type_name`` (imports rclpy)."""
        from rclpy.serialization import deserialize_message

        return deserialize_message(bytes(data), get_message_class(type_name))

    def decoded_messages(self, topics=None):
        """Like :meth:`messages` but yield ``(topic, message, log_time_ns)``."""
        for m in self.messages(topics):
            yield m.topic, self.deserialize(m.data, m.type_name), m.log_time_ns

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False


def bag_info(path):
    """Summarise a bag: files, duration, start/end, per-topic type, count and frequency.

    Returns
    -------
    dict
        Keys ``path``, ``files``, ``size_bytes``, ``complete``, ``storage_identifier``,
        ``message_count``, ``start_ns``, ``end_ns``, ``duration_ns``, ``duration_s`` and
        ``topics`` (name -> ``{type, count, frequency_hz, offered_qos_profiles}``).
        Frequency is ``(count - 1) / (last - first log time)``, None for fewer than 2
        messages. Times are None for an empty bag.
    """
    reader = BagReader(path)
    first, last = {}, {}
    for m in reader.messages():
        first.setdefault(m.topic, m.log_time_ns)
        last[m.topic] = m.log_time_ns
    topics = {}
    for t in reader.topics():
        freq = None
        if t.count > 1 and last.get(t.name, 0) > first.get(t.name, 0):
            freq = (t.count - 1) / ((last[t.name] - first[t.name]) * 1e-9)
        topics[t.name] = {"type": t.type, "count": t.count, "frequency_hz": freq,
                          "offered_qos_profiles": reader.offered_qos_profiles(t.name)}
    start = min(first.values()) if first else None
    end = max(last.values()) if last else None
    duration = (end - start) if first else 0
    return {
        "path": str(reader.path),
        "files": [str(f) for f in reader.files],
        "size_bytes": sum(f.stat().st_size for f in reader.files),
        "complete": reader.complete,
        "storage_identifier": "mcap",
        "message_count": sum(t["count"] for t in topics.values()),
        "start_ns": start,
        "end_ns": end,
        "duration_ns": duration,
        "duration_s": duration * 1e-9,
        "topics": topics,
    }


def _human_size(n):
    for unit in ("B", "KiB", "MiB", "GiB"):
        if n < 1024 or unit == "GiB":
            return f"{n:.1f} {unit}" if unit != "B" else f"{n} B"
        n /= 1024
    return f"{n} B"  # pragma: no cover


def _fmt_time(ns):
    if ns is None:
        return "-"
    stamp = time.strftime("%b %d %Y %H:%M:%S", time.localtime(ns // 1_000_000_000))
    return f"{stamp}.{ns % 1_000_000_000:09d} ({ns // 1_000_000_000}.{ns % 1_000_000_000:09d})"


def format_bag_info(info):
    """Format :func:`bag_info` output like ``ros2 bag info``."""
    lines = [
        f"Files:             {', '.join(Path(f).name for f in info['files'])}",
        f"Bag size:          {_human_size(info['size_bytes'])}",
        f"Storage id:        {info['storage_identifier']}",
        f"Complete:          {'yes' if info['complete'] else 'no (no footer: writer killed?)'}",
        f"Duration:          {info['duration_s']:.9f}s",
        f"Start:             {_fmt_time(info['start_ns'])}",
        f"End:               {_fmt_time(info['end_ns'])}",
        f"Messages:          {info['message_count']}",
    ]
    prefix = "Topic information: "
    if not info["topics"]:
        lines.append(prefix)
    for i, (name, t) in enumerate(sorted(info["topics"].items())):
        freq = "-" if t["frequency_hz"] is None else f"{t['frequency_hz']:.3f} Hz"
        lines.append(f"{prefix if i == 0 else ' ' * len(prefix)}Topic: {name} | "
                     f"Type: {t['type']} | Count: {t['count']} | Frequency: {freq} | "
                     "Serialization Format: cdr")
    return "\n".join(lines)


# --------------------------------------------------------------------------- playback


def play(path, topics=None, rate=1.0, loop=False, clock=False, context=None,
         qos_by_topic=None, start_paused=False, *, node_name=None, wait_for_subscribers=0.0,
         stop_event=None, clock_topic="/clock"):
    """Republish a bag's serialized messages with their recorded relative timing.

    Parameters
    ----------
    path : str or os.PathLike
        Bag directory or ``.mcap`` file.
    topics : iterable of str, optional
        Subset of topics to publish (default all).
    rate : float, optional
        Playback speed factor (2 plays twice as fast).
    loop : bool, optional
        Start over at the end until ``stop_event`` is set or the context shuts down.
    clock : bool or float, optional
        ``True``: publish ``rosgraph_msgs/Clock`` with the recorded log time of each message
        just before it. A number: publish the playback time at that frequency (Hz) instead.
        A recorded ``clock_topic`` is not republished while this is on.
    context : rclpy.context.Context, optional
        An initialised context; default: a private one, initialised and shut down here.
    qos_by_topic : mapping, optional
        topic -> QoSProfile (or offered_qos_profiles YAML) overriding the publisher QoS,
        which by default is :func:`adapt_qos` of the recorded offered profiles (depth 10).
    start_paused : bool, optional
        Wait for a call of the player's ``~/resume`` service (std_srvs/Trigger) before
        publishing; ``~/pause`` pauses again.
    node_name : str, optional
        Name of the player node.
    wait_for_subscribers : float, optional
        Up to this many seconds, wait until every publisher has a matched subscription
        (messages sent before discovery completes are otherwise lost).
    stop_event : threading.Event, optional
        Set it to stop playback.
    clock_topic : str, optional

    Returns
    -------
    dict
        Messages published per topic (``clock_topic`` included when clock is on).

    Raises
    ------
    BagError
        A bad rate/clock value or an unknown topic.
    """
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from rosgraph_msgs.msg import Clock

    from .msgs import ns_to_stamp, tool_node

    if isinstance(rate, bool) or not isinstance(rate, int | float) or not (
            math.isfinite(rate) and rate > 0):
        raise BagError(f"rate must be a positive finite number, got {rate!r}")
    clock_hz = None
    if clock is True:
        per_message_clock = True
    elif clock is False or clock is None:
        per_message_clock = False
    elif isinstance(clock, int | float) and math.isfinite(clock) and clock > 0:
        per_message_clock, clock_hz = False, float(clock)
    else:
        raise BagError(f"clock must be a bool or a positive frequency in Hz, got {clock!r}")
    use_clock = per_message_clock or clock_hz is not None

    reader = BagReader(path)
    chosen = reader._select(topics)
    selected = sorted(chosen) if chosen is not None else [t.name for t in reader.topics()]
    if use_clock:
        selected = [t for t in selected if t != clock_topic]

    counts = {t: 0 for t in selected}
    with tool_node(node_name or f"_flexarm_player_{os.getpid()}", context) as (
            context, node, executor):
        overrides = dict(qos_by_topic or {})
        publishers = {}
        for t in selected:
            qos = overrides.get(t)
            if qos is None:
                qos = adapt_qos(qos_profiles_from_yaml(reader.offered_qos_profiles(t)),
                                depth=10)
            elif isinstance(qos, str):
                qos = adapt_qos(qos_profiles_from_yaml(qos), depth=10)
            publishers[t] = node.create_publisher(get_message_class(reader.type_name(t)), t,
                                                  qos)
        clock_pub = None
        if use_clock:
            clock_pub = node.create_publisher(
                Clock, clock_topic, QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
            counts[clock_topic] = 0

        state = {"paused": bool(start_paused)}
        try:
            from std_srvs.srv import Trigger
        except ImportError:  # pragma: no cover - std_srvs ships with common_interfaces
            if start_paused:
                raise BagError("start_paused needs std_srvs (the ~/resume service)") from None
        else:
            def _set(paused):
                def cb(_request, response):
                    state["paused"] = paused
                    response.success = True
                    response.message = "paused" if paused else "playing"
                    return response
                return cb

            node.create_service(Trigger, "~/pause", _set(True))
            node.create_service(Trigger, "~/resume", _set(False))

        def stopped():
            return (stop_event is not None and stop_event.is_set()) or not context.ok()

        deadline = time.monotonic() + max(0.0, float(wait_for_subscribers))
        pubs = list(publishers.values()) + ([clock_pub] if clock_pub is not None else [])
        while (not stopped() and time.monotonic() < deadline
               and not all(p.get_subscription_count() > 0 for p in pubs)):
            executor.spin_once(timeout_sec=0.01)

        def publish_clock(ns):
            clock_pub.publish(Clock(clock=ns_to_stamp(int(ns))))
            counts[clock_topic] += 1

        while True:
            wall0 = None
            bag0 = None
            last_clock = None
            next_tick = None
            paused_since = None
            for n, m in enumerate(reader.messages(selected)):
                if bag0 is None:
                    bag0 = m.log_time_ns
                while True:
                    if stopped():
                        return counts
                    if state["paused"]:
                        if paused_since is None:
                            paused_since = time.monotonic_ns()
                        executor.spin_once(timeout_sec=0.02)
                        continue
                    if paused_since is not None:
                        if wall0 is not None:
                            wall0 += time.monotonic_ns() - paused_since
                        paused_since = None
                    now = time.monotonic_ns()
                    if wall0 is None:
                        wall0 = now
                        next_tick = now
                    target = wall0 + (m.log_time_ns - bag0) / rate
                    if clock_hz is not None and now >= next_tick:
                        publish_clock(bag0 + (now - wall0) * rate)
                        next_tick += int(1e9 / clock_hz)
                    remaining = target - now
                    if remaining <= 0:
                        break
                    wake = remaining if clock_hz is None else min(remaining, next_tick - now)
                    executor.spin_once(timeout_sec=max(0.0, min(wake * 1e-9, 0.05)))
                if per_message_clock and m.log_time_ns != last_clock:
                    publish_clock(m.log_time_ns)
                    last_clock = m.log_time_ns
                publishers[m.topic].publish(m.data)
                counts[m.topic] += 1
                if n % 100 == 99:
                    executor.spin_once(timeout_sec=0.0)
            if not loop or bag0 is None:
                return counts
