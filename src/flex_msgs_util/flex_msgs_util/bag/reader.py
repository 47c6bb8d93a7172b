"""Reading bags: :class:`BagReader` (bag folder or ``.mcap`` file; finished files through
their summary, unfinished ones with the stream reader), :func:`bag_info` and
:func:`format_bag_info`.
"""

from __future__ import annotations

import collections
import heapq
import logging
import os
import struct
import time
from pathlib import Path
from typing import NamedTuple

from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Channel, Header, Message, Schema
from mcap.stream_reader import StreamReader

from ..msgs import MessageError, get_message_class
from .cdr import TypesupportStderr
from .errors import BagError, _one_line
from .metadata import METADATA_FILE, _load_metadata

#: The logger of the one warning line about undecodable messages (Python's last-resort
#: handler prints it to stderr as is when the application configured no logging).
LOG = logging.getLogger("flex_msgs_util.bag")

_MAGIC = b"\x89MCAP0\r\n"
# What a truncated or corrupt MCAP file raises inside the mcap library.
_READ_ERRORS = (McapError, EOFError, OSError, ValueError, struct.error, KeyError)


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


def _has_footer(path):
    """Cheap check: the file ends with the MCAP magic (a finished writer wrote it)."""
    size = path.stat().st_size
    if size < 2 * len(_MAGIC):
        return False
    with open(path, "rb") as fh:
        fh.seek(-len(_MAGIC), os.SEEK_END)
        return fh.read(len(_MAGIC)) == _MAGIC


def _check_magic(path):
    """Raise BagError unless ``path`` starts like an MCAP file."""
    try:
        size = path.stat().st_size
        with open(path, "rb") as fh:
            head = fh.read(len(_MAGIC))
    except IsADirectoryError:
        raise BagError(f"{path} is a directory, expected an MCAP file") from None
    if size == 0:
        raise BagError(f"{path} is empty (0 bytes), expected an MCAP file")
    if head != _MAGIC:
        if len(head) < len(_MAGIC) and _MAGIC.startswith(head):
            raise BagError(f"{path} is not an MCAP file (truncated inside the magic, "
                           f"{size} bytes)")
        raise BagError(f"{path} is not an MCAP file (bad magic)")


def _subdirectory_bags(path):
    """Subfolders of ``path`` that look like bags (hold metadata.yaml or a .mcap file)."""
    try:
        subs = sorted(p for p in path.iterdir() if p.is_dir())
    except OSError:
        return []
    return [p for p in subs if (p / METADATA_FILE).is_file() or any(p.glob("*.mcap"))]


def _resolve_bag(path, use_metadata=True):
    """``(directory, files, metadata info or None)`` of a bag path.

    Raises
    ------
    FileNotFoundError
        Nothing at ``path``.
    BagError
        A folder that holds no bag (empty, only other files, a run folder holding the bag in
        a subfolder), a bad ``metadata.yaml`` or one naming missing files.
    """
    path = Path(path)
    if path.is_file():
        return path.parent, [path], None
    if not path.is_dir():
        raise FileNotFoundError(f"no bag at {path} (no such file or directory)")
    meta_path = path / METADATA_FILE
    info = None
    if use_metadata and meta_path.is_file():
        info = _load_metadata(meta_path)
        files = [path / r for r in info["relative_file_paths"]]
        missing = [str(f) for f in files if not f.is_file()]
        if missing:
            raise BagError(f"{meta_path} names missing files: {missing}")
        return path, files, info
    files = sorted(p for p in path.glob("*.mcap") if p.is_file())
    if files:
        return path, files, None
    subs = _subdirectory_bags(path)
    if subs:
        raise BagError(f"no bag at {path}; did you mean {' or '.join(map(str, subs))}?")
    if not any(path.iterdir()):
        raise BagError(f"bag directory {path} is empty (no .mcap file, no {METADATA_FILE})")
    raise BagError(f"bag directory {path} contains no .mcap file")


class _FileState:
    """What is known of one MCAP file: schemas, channels, counts, time range."""

    def __init__(self, path):
        self.path = path
        self.complete = False
        self.truncated = False  # reading stopped on a truncated or corrupt record
        self.channels: dict[int, Channel] = {}
        self.schemas: dict[int, Schema] = {}
        self.counts: dict[int, int] = {}
        self.start_ns = self.end_ns = None

    def _type(self, channel):
        schema = self.schemas.get(channel.schema_id)
        return schema.name if schema is not None else ""

    def topic_rows(self):
        """``(name, type, qos YAML, type hash, count)`` per channel."""
        return [(c.topic, self._type(c), c.metadata.get("offered_qos_profiles", ""),
                 c.metadata.get("topic_type_hash", ""), self.counts.get(cid, 0))
                for cid, c in sorted(self.channels.items())]


class _McapFile(_FileState):
    """One MCAP file: summary-indexed when finished, else scanned with the stream reader."""

    def __init__(self, path):
        super().__init__(path)
        self._scanned: list[tuple[int, int, int, bytes]] | None = None
        _check_magic(path)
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
            stats = summary.statistics
            self.counts = {cid: int(stats.channel_message_counts.get(cid, 0))
                           for cid in self.channels}
            if stats.message_count:
                self.start_ns, self.end_ns = stats.message_start_time, stats.message_end_time
        else:
            self._scan()

    def _scan(self):
        """Read every complete record up to the first truncated or corrupt one."""
        messages = []
        for record in _stream_records(self.path, self):
            if isinstance(record, Schema):
                self.schemas[record.id] = record
            elif isinstance(record, Channel):
                self.channels[record.id] = record
            elif isinstance(record, Message) and record.channel_id in self.channels:
                messages.append((record.log_time, len(messages), record.channel_id,
                                 record.data))
        messages.sort()
        self._scanned = messages
        self.counts = {cid: 0 for cid in self.channels}
        for _, _, cid, _ in messages:
            self.counts[cid] += 1
        if messages:
            self.start_ns, self.end_ns = messages[0][0], messages[-1][0]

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


def _stream_records(path, state):
    """Yield the records of ``path`` in file order up to the first unreadable one.

    Sets ``state.truncated`` when reading stopped early (a truncated or corrupt record: the
    file of a killed writer ends inside its last chunk). Chunks are decompressed and their
    CRCs checked, so a damaged chunk yields nothing.

    Raises
    ------
    BagError
        The file does not start with an MCAP header record.
    """
    first = True
    with open(path, "rb") as fh:
        records = StreamReader(fh, validate_crcs=True).records
        while True:
            try:
                record = next(records)
            except StopIteration:
                return
            except _READ_ERRORS as exc:
                if first:
                    raise BagError(f"{path}: no MCAP header record after the magic "
                                   f"(truncated or corrupt: {_one_line(exc)})") from None
                state.truncated = True
                return
            if first and not isinstance(record, Header):
                raise BagError(f"{path}: the first MCAP record is a {type(record).__name__}, "
                               "expected a Header")
            first = False
            yield record


class BagReader:
    """Read a bag directory (with or without ``metadata.yaml``) or a bare ``.mcap`` file.

    Finished files are read through their summary (chunk indexes); a file without footer
    (writer killed) is scanned with ``mcap.stream_reader.StreamReader`` up to its last
    complete chunk, and :attr:`complete` is False.

    Undecodable messages
        A bag records what the wire carried, which can include bytes that are no valid CDR
        of the topic's type (a foreign publisher's malformed message). :meth:`decoded_messages`
        skips each such message, counts it in :attr:`undecodable` (per topic; a message is
        counted once however often it is read) and, at the end of a pass that found new
        ones, logs one warning line ("bag X: N undecodable messages skipped (...)") on
        :data:`LOG`. :meth:`messages` yields the raw bytes of every message, as recorded.

    Parameters
    ----------
    path : str or os.PathLike

    Raises
    ------
    FileNotFoundError
        No such path.
    BagError
        A folder holding no bag (empty, no MCAP file, a run folder with the bag in a
        subfolder: the text names it), a bad ``metadata.yaml`` (the text names the field),
        a ``metadata.yaml`` naming missing files, or a file that is no MCAP file (empty,
        bad magic, no header record).
    """

    def __init__(self, path):
        self.path = Path(path)
        directory, files, info = _resolve_bag(self.path)
        self.metadata = None if info is None else {"rosbag2_bagfile_information": info}
        self.directory = directory
        self.files = files
        self._files = [_McapFile(f) for f in files]
        self._topics = self._collect_topics()
        self._skipped: dict[str, set[int]] = {}  # topic -> indexes (in the topic) skipped
        self._warned = 0  # undecodable messages already named in a warning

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

    @property
    def truncated(self):
        """True if reading an unfinished file stopped on a truncated or corrupt record."""
        return any(f.truncated for f in self._files)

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

    def count(self, topics=None):
        """Number of messages on ``topics`` (all topics by default)."""
        selected = self._select(topics)
        return sum(e["count"] for name, e in self._topics.items()
                   if selected is None or name in selected)

    @staticmethod
    def deserialize(data, type_name):
        """Deserialize CDR bytes into a message of ``type_name`` (imports rclpy).

        Raises
        ------
        MessageError
            ``type_name`` is not importable.
        RuntimeError
            rclpy's ``RMWError`` ("failed to deserialize ROS message"): the bytes are no
            valid CDR of the type.
        """
        from rclpy.serialization import deserialize_message

        return deserialize_message(bytes(data), get_message_class(type_name))

    @property
    def undecodable(self) -> dict[str, int]:
        """Undecodable messages found so far, per topic (only topics that have some).

        Counted by :meth:`decoded_messages` and :meth:`check_decoding` over what they have
        read; each message once, however often it was read."""
        return {t: len(v) for t, v in sorted(self._skipped.items()) if v}

    @property
    def undecodable_count(self) -> int:
        """Total of :attr:`undecodable`."""
        return sum(len(v) for v in self._skipped.values())

    def _decode(self, topics):
        """Yield ``(topic, message or None, log_time_ns)``; None for an undecodable message,
        which is counted. A topic of a type that is not importable raises MessageError."""
        from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
        from rclpy.serialization import deserialize_message

        classes, index = {}, collections.Counter()
        with TypesupportStderr() as quiet:  # its line per malformed buffer: counted instead
            for m in self.messages(topics):
                k = index[m.topic]
                index[m.topic] += 1
                cls = classes.get(m.type_name)
                if cls is None:
                    cls = classes[m.type_name] = get_message_class(m.type_name)
                try:
                    msg = quiet.call(deserialize_message, m.data, cls)
                except _rclpy.RMWError:  # rmw's CDR reader refused the bytes
                    self._skipped.setdefault(m.topic, set()).add(k)
                    yield m.topic, None, m.log_time_ns
                    continue
                yield m.topic, msg, m.log_time_ns

    def _warn_undecodable(self):
        total = self.undecodable_count
        if total > self._warned:
            self._warned = total
            per_topic = ", ".join(f"{t}: {n}" for t, n in self.undecodable.items())
            LOG.warning("bag %s: %d undecodable message%s skipped (%s; bytes that are no "
                        "valid CDR of the topic's type)", self.path, total,
                        "" if total == 1 else "s", per_topic)

    def decoded_messages(self, topics=None):
        """Like :meth:`messages` but yield ``(topic, message, log_time_ns)``.

        Undecodable messages are skipped and counted (see the class); the pass ends with
        one warning line if it found any not counted before.

        Raises
        ------
        BagError
            A topic not in the bag.
        MessageError
            A wanted topic's type is not importable (no message of it can be decoded).
        """
        try:
            for topic, msg, log_time_ns in self._decode(topics):
                if msg is not None:
                    yield topic, msg, log_time_ns
        finally:
            self._warn_undecodable()

    def check_decoding(self, topics=None) -> dict[str, int | None]:
        """Decode every message of ``topics`` (default all) and count the undecodable ones.

        No warning is logged (the caller reports the counts).

        Returns
        -------
        dict
            Topic -> undecodable messages; None for a topic whose type is not importable
            here (its messages cannot be checked).
        """
        selected = self._select(topics)
        names = sorted(self._topics if selected is None else selected)
        known = []
        for name in names:
            try:
                get_message_class(self._topics[name]["type"])
            except MessageError:
                continue
            known.append(name)
        if known:
            for _ in self._decode(known):
                pass
        return {n: (len(self._skipped.get(n, ())) if n in known else None) for n in names}

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False


def bag_info(path, check_decoding=True):
    """Summarise a bag: files, duration, start/end, per-topic type, count and frequency,
    and how many messages cannot be decoded.

    Times are the recorded log times (sim time for the recorder's default ``log_time``).

    Parameters
    ----------
    path : str or os.PathLike
    check_decoding : bool
        Decode every message (with rclpy) to count the undecodable ones, what every reader
        of :meth:`BagReader.decoded_messages` skips (about 60 µs per message). False, or
        rclpy not importable: the counts are None.

    Returns
    -------
    dict
        Keys ``path``, ``files``, ``size_bytes``, ``complete``, ``storage_identifier``,
        ``message_count`` (every recorded message), ``undecodable_count``, ``start_ns``,
        ``end_ns``, ``duration_ns``, ``duration_s`` and ``topics`` (name -> ``{type, count,
        undecodable, frequency_hz, offered_qos_profiles}``). Frequency is
        ``(count - 1) / (last - first log time)``, None for fewer than 2 messages. Times
        are None for an empty bag. ``undecodable`` is None for a topic whose type is not
        importable; ``undecodable_count`` sums the others (None if none was checked).

    Raises
    ------
    FileNotFoundError, BagError
        As :class:`BagReader`.
    """
    reader = BagReader(path)
    first, last = {}, {}
    for m in reader.messages():
        first.setdefault(m.topic, m.log_time_ns)
        last[m.topic] = m.log_time_ns
    undecodable = {}
    if check_decoding:
        try:
            undecodable = reader.check_decoding()
        except ImportError:  # no rclpy here: nothing can be decoded, nothing is counted
            undecodable = {}
    topics = {}
    for t in reader.topics():
        freq = None
        if t.count > 1 and last.get(t.name, 0) > first.get(t.name, 0):
            freq = (t.count - 1) / ((last[t.name] - first[t.name]) * 1e-9)
        topics[t.name] = {"type": t.type, "count": t.count,
                          "undecodable": undecodable.get(t.name), "frequency_hz": freq,
                          "offered_qos_profiles": reader.offered_qos_profiles(t.name)}
    checked = [t["undecodable"] for t in topics.values() if t["undecodable"] is not None]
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
        "undecodable_count": sum(checked) if checked else None,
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
    if ns < 10 * 365 * 86_400 * 1_000_000_000:  # < 10 years: sim time, not a date
        return f"{ns // 1_000_000_000}.{ns % 1_000_000_000:09d} s"
    stamp = time.strftime("%b %d %Y %H:%M:%S", time.localtime(ns // 1_000_000_000))
    return f"{stamp}.{ns % 1_000_000_000:09d} ({ns // 1_000_000_000}.{ns % 1_000_000_000:09d})"


def format_bag_info(info):
    """Format :func:`bag_info` output like ``ros2 bag info``."""
    lines = [
        f"Files:             {', '.join(Path(f).name for f in info['files'])}",
        f"Bag size:          {_human_size(info['size_bytes'])}",
        f"Storage id:        {info['storage_identifier']}",
        f"Complete:          "
        f"{'yes' if info['complete'] else 'no (no footer: writer killed? see reindex)'}",
        f"Duration:          {info['duration_s']:.9f}s",
        f"Start:             {_fmt_time(info['start_ns'])}",
        f"End:               {_fmt_time(info['end_ns'])}",
        f"Messages:          {info['message_count']}",
    ]
    bad = info.get("undecodable_count")
    if bad is None:
        lines.append("Undecodable:       not checked")
    else:
        lines.append(f"Undecodable:       {bad}" + (" (skipped by the readers: bytes that are "
                                                    "no valid CDR of the topic's type)"
                                                    if bad else ""))
    prefix = "Topic information: "
    if not info["topics"]:
        lines.append(prefix)
    for i, (name, t) in enumerate(sorted(info["topics"].items())):
        freq = "-" if t["frequency_hz"] is None else f"{t['frequency_hz']:.3f} Hz"
        n_bad = t.get("undecodable")
        bad_text = ("" if n_bad == 0 or (n_bad is None and bad is None)
                    else " | Undecodable: not checked (type not installed)" if n_bad is None
                    else f" | Undecodable: {n_bad}")
        lines.append(f"{prefix if i == 0 else ' ' * len(prefix)}Topic: {name} | "
                     f"Type: {t['type']} | Count: {t['count']}{bad_text} | Frequency: {freq} "
                     "| Serialization Format: cdr")
    return "\n".join(lines)
