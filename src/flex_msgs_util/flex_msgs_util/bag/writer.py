"""The crash-safe bag writer :class:`BagWriter` (chunking and flushing: see the
:mod:`flex_msgs_util.bag` docstring, *Chunks and crash safety*).
"""

from __future__ import annotations

import math
import os
import threading
import time
import weakref
from pathlib import Path

from mcap import __version__ as _MCAP_VERSION
from mcap.writer import CompressionType, Writer

from ..msgs import message_definition, type_description_hash
from .cdr import serialize
from .errors import BagError
from .metadata import _metadata_dict, _rosbag2_metadata_record, _write_metadata_file
from .qos import _parse_qos_list, qos_profile_to_yaml

#: Uncompressed chunk size in bytes (rosbag2's MCAP default is 768 KiB). At the stack's data
#: rates the time bound (:data:`DEFAULT_MAX_UNFLUSHED_S`) closes chunks before they fill.
DEFAULT_CHUNK_SIZE = 256 * 1024
#: Default bound [s] on the log-time span and the wall-time age of the open chunk: what a
#: hard kill of the writer can lose.
DEFAULT_MAX_UNFLUSHED_S = 0.5
#: Shortest wall time [s] between two rewrites of ``metadata.yaml`` while recording.
METADATA_PERIOD_S = 0.25
_METADATA_PERIOD_NS = int(METADATA_PERIOD_S * 1e9)
LIBRARY = f"flex_msgs_util.bag (mcap-python {_MCAP_VERSION})"
_U64 = 2**64
_COMPRESSIONS = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4,
                 "none": CompressionType.NONE, "": CompressionType.NONE}
# Bytes of an MCAP Message record besides its payload: opcode 1, length 8, channel id 2,
# sequence 4, log time 8, publish time 8.
_MESSAGE_RECORD_OVERHEAD = 31
# The mcap Writer closes a chunk by itself once it holds chunk_size bytes, but then leaves
# the chunk's tail in the file object's buffer; BagWriter closes every chunk itself with
# Writer.flush() (which also flushes the stream) and passes this "never" size instead.
_NO_AUTOMATIC_CHUNKS = 2**62


def _check_time(value, name):
    if type(value) is int and 0 <= value < _U64:  # the common case, checked first (cheap)
        return value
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
    __slots__ = ("name", "type_name", "qos_yaml", "qos", "type_hash", "channel_id", "count",
                 "flushed", "sequence")

    def __init__(self, name, type_name, qos_yaml, qos, type_hash, channel_id):
        self.name, self.type_name, self.qos_yaml = name, type_name, qos_yaml
        self.qos = qos  # the same profiles parsed once (metadata.yaml is rewritten often)
        self.type_hash, self.channel_id = type_hash, channel_id
        self.count = 0  # messages written
        self.flushed = 0  # of which in chunks already handed to the OS
        self.sequence = 0

    def row(self, flushed_only):
        return (self.name, self.type_name, self.qos, self.type_hash,
                self.flushed if flushed_only else self.count)


def _watch(ref, wake):
    """The watcher thread of a BagWriter (see BagWriter._watch_once)."""
    while True:
        wake.clear()
        writer = ref()
        if writer is None:
            return
        wait = writer._watch_once()
        del writer
        if wait is False:
            return
        wake.wait(1.0 if wait is None else min(wait, 1.0))


class BagWriter:
    """Write a rosbag2-style MCAP bag directory, crash-safe within ``max_unflushed_s``.

    Parameters
    ----------
    directory : str or os.PathLike
        Bag directory to create (may exist if empty). The MCAP file is
        ``<directory>/<directory name>_0.mcap``.
    qos_by_topic : mapping, optional
        Default ``offered_qos_profiles`` per topic name for :meth:`add_topic` (values: YAML
        string, QoSProfile or list of QoSProfile).
    chunk_size : int, optional
        Uncompressed chunk size in bytes: a chunk is closed once it holds this much.
    compression : {'zstd', 'lz4', 'none'}, optional
        Chunk compression.
    custom_data : mapping of str to str, optional
        ``custom_data`` of metadata.yaml.
    max_unflushed_s : float, optional
        Loss bound [s]: the open chunk is closed and handed to the OS once its messages span
        this much log time or it has been open this long in wall time, whichever comes
        first. A writer killed hard keeps everything older.

    Notes
    -----
    Use as a context manager or call :meth:`close` (idempotent) to write the MCAP summary
    and footer and the final ``metadata.yaml``. :meth:`write` is thread-safe. A daemon
    thread closes chunks that grow old while no message arrives and rewrites
    ``metadata.yaml`` (never more often than every :data:`METADATA_PERIOD_S`); it ends in
    :meth:`close`.
    """

    def __init__(self, directory, qos_by_topic=None, *, chunk_size=DEFAULT_CHUNK_SIZE,
                 compression="zstd", custom_data=None,
                 max_unflushed_s=DEFAULT_MAX_UNFLUSHED_S):
        self.directory = Path(directory)
        if compression not in _COMPRESSIONS:
            raise BagError(f"compression must be one of zstd, lz4, none; got {compression!r}")
        if isinstance(chunk_size, bool) or not isinstance(chunk_size, int) or chunk_size < 1:
            raise BagError(f"chunk_size must be a positive integer, got {chunk_size!r}")
        if (isinstance(max_unflushed_s, bool) or not isinstance(max_unflushed_s, int | float)
                or not (math.isfinite(max_unflushed_s) and max_unflushed_s > 0)):
            raise BagError("max_unflushed_s must be a positive finite number of seconds, "
                           f"got {max_unflushed_s!r}")
        self.chunk_size = chunk_size
        self.max_unflushed_s = float(max_unflushed_s)
        self._span_ns = int(self.max_unflushed_s * 1e9)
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
        self._writer = Writer(self._fh, chunk_size=_NO_AUTOMATIC_CHUNKS,
                              compression=_COMPRESSIONS[compression])
        self._writer.start(profile="ros2", library=LIBRARY)
        self._fh.flush()
        self._lock = threading.Lock()
        self._topics: dict[str, _Topic] = {}
        self._schemas: dict[str, int] = {}
        self._start = self._end = None  # log times of everything written
        self._flushed_start = self._flushed_end = None  # ... of what is on disk
        self._closed = False
        # the open chunk: bytes (uncompressed, estimated), first/last log time, opened at
        self._chunk_bytes = 0
        self._chunk_min = self._chunk_max = None
        self._chunk_opened_ns = None  # time.monotonic_ns() of its first message
        self.flush_count = 0
        self.last_error = None  # an OSError the watcher thread met while flushing
        self._meta_dirty = False
        self._meta_written_ns = time.monotonic_ns()
        _write_metadata_file(self.directory, self._metadata_locked(flushed_only=True))
        self._wake = threading.Event()
        # The thread holds only a weak reference: a writer dropped without close() is still
        # collected (its thread then ends within a second).
        self._thread = threading.Thread(target=_watch, args=(weakref.ref(self), self._wake),
                                        name=f"bag-{self.path.name}", daemon=True)
        self._thread.start()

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

    @property
    def unflushed_count(self):
        """Messages written but not yet handed to the OS (in the open chunk)."""
        with self._lock:
            return sum(t.count - t.flushed for t in self._topics.values())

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
            qos = _parse_qos_list(qos_yaml, f"offered_qos_profiles of topic {name!r}")
            definition = message_definition(type_name)
            if type_hash is None:
                type_hash = type_description_hash(type_name)
            schema_id = self._schemas.get(type_name)
            if schema_id is None:
                data = definition.encode("utf-8")
                schema_id = self._writer.register_schema(
                    name=type_name, encoding="ros2msg", data=data)
                self._schemas[type_name] = schema_id
                self._chunk_bytes += len(data) + len(type_name) + 30
            metadata = {"offered_qos_profiles": qos_yaml}
            if type_hash:
                metadata["topic_type_hash"] = type_hash
            channel_id = self._writer.register_channel(
                topic=name, message_encoding="cdr", schema_id=schema_id, metadata=metadata)
            self._chunk_bytes += len(name) + len(qos_yaml) + len(type_hash or "") + 60
            self._topics[name] = _Topic(name, type_name, qos_yaml, qos, type_hash or "",
                                        channel_id)
            self._meta_dirty = True
        self._wake.set()
        return channel_id

    def write(self, topic, data, log_time_ns, publish_time_ns=None):
        """Append one serialized message.

        The message goes into the open chunk; the chunk is closed and handed to the OS
        when it is full or spans ``max_unflushed_s`` (log or wall time).

        Parameters
        ----------
        topic : str
            A topic added with :meth:`add_topic`.
        data : bytes-like
            CDR-serialized message.
        log_time_ns : int
            Log time, integer ns (any order).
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
        if type(data) is not bytes:
            data = bytes(data)
        opened = False
        with self._lock:
            if self._closed:
                raise BagError(f"bag {self.directory} is closed; cannot write to {topic!r}")
            entry = self._topics.get(topic)
            if entry is None:
                raise BagError(f"topic {topic!r} was not added to bag {self.directory}")
            entry.sequence += 1
            self._writer.add_message(channel_id=entry.channel_id, log_time=log_time_ns,
                                     data=data, publish_time=publish_time_ns,
                                     sequence=entry.sequence % 2**32)
            entry.count += 1
            if self._start is None:
                self._start = self._end = log_time_ns
            elif log_time_ns < self._start:
                self._start = log_time_ns
            elif log_time_ns > self._end:
                self._end = log_time_ns
            now = time.monotonic_ns()
            if self._chunk_opened_ns is None:
                self._chunk_opened_ns = now
                self._chunk_min = self._chunk_max = log_time_ns
                opened = True
            elif log_time_ns < self._chunk_min:
                self._chunk_min = log_time_ns
            elif log_time_ns > self._chunk_max:
                self._chunk_max = log_time_ns
            self._chunk_bytes += len(data) + _MESSAGE_RECORD_OVERHEAD
            flushed = (self._chunk_bytes >= self.chunk_size
                       or self._chunk_max - self._chunk_min >= self._span_ns
                       or now - self._chunk_opened_ns >= self._span_ns)
            if flushed:
                self._flush_locked()
        if opened or flushed:
            self._wake.set()  # the watcher: a new deadline, or metadata.yaml to refresh

    def write_message(self, topic, msg, log_time_ns, publish_time_ns=None):
        """Serialize ``msg`` with :func:`serialize` and :meth:`write` it."""
        self.write(topic, serialize(msg), log_time_ns, publish_time_ns)

    def flush(self):
        """Close the open chunk now and hand it to the OS (no fsync)."""
        with self._lock:
            if not self._closed:
                self._flush_locked()
        self._wake.set()

    def _flush_locked(self):
        # Writer.flush() is the mcap API that ends the chunk in progress (compressed chunk
        # record + message indexes, nothing if it holds no message) and flushes the stream.
        self._writer.flush()
        if self._chunk_opened_ns is not None:
            for t in self._topics.values():
                t.flushed = t.count
            if self._flushed_start is None:
                self._flushed_start, self._flushed_end = self._chunk_min, self._chunk_max
            else:
                self._flushed_start = min(self._flushed_start, self._chunk_min)
                self._flushed_end = max(self._flushed_end, self._chunk_max)
            self.flush_count += 1
            self._meta_dirty = True
        self._chunk_bytes = 0
        self._chunk_opened_ns = self._chunk_min = self._chunk_max = None

    def _watch_once(self):
        """One pass of the watcher thread: flush an old chunk, refresh metadata.yaml.

        Returns
        -------
        float, None or False
            Seconds until the next deadline, None if there is none, False once closed.
        """
        meta = None
        waits = []
        with self._lock:
            if self._closed:
                return False
            now = time.monotonic_ns()
            if self._chunk_opened_ns is not None:
                due = self._chunk_opened_ns + self._span_ns
                if now >= due:
                    try:
                        self._flush_locked()
                    except OSError as exc:  # disk full...: the next write raises it
                        self.last_error = exc
                        self._chunk_opened_ns = None
                else:
                    waits.append(due - now)
            if self._meta_dirty:
                due = self._meta_written_ns + _METADATA_PERIOD_NS
                if now >= due:
                    meta = self._metadata_locked(flushed_only=True)
                    self._meta_dirty = False
                    self._meta_written_ns = now
                else:
                    waits.append(due - now)
        if meta is not None:
            try:
                _write_metadata_file(self.directory, meta)
            except OSError:  # disk full or folder removed: the next refresh retries
                self._meta_dirty = True
            return 0.0
        return min(waits) * 1e-9 if waits else None

    # -- closing
    def metadata(self):
        """The ``metadata.yaml`` content (a dict) for everything written so far."""
        with self._lock:
            return self._metadata_locked()

    def _metadata_locked(self, flushed_only=False):
        topics = [t.row(flushed_only) for t in self._topics.values()]
        if flushed_only:
            start, end = self._flushed_start, self._flushed_end
        else:
            start, end = self._start, self._end
        count = sum(row[4] for row in topics)
        return _metadata_dict([(self.path.name, start, end, count)], topics,
                              self._custom_data)

    def close(self):
        """Finish the MCAP (summary, footer) and write ``metadata.yaml``. Idempotent."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self._chunk_opened_ns = None
            meta = self._metadata_locked()
            try:
                self._writer.add_metadata("rosbag2", _rosbag2_metadata_record(meta))
                self._writer.finish()
                self._fh.flush()
                os.fsync(self._fh.fileno())
            finally:
                self._fh.close()
        self._wake.set()
        if self._thread is not threading.current_thread():
            self._thread.join()
        _write_metadata_file(self.directory, meta)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False
