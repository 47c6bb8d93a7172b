"""ROS message helpers: JointState packing by joint name, stamps, dict/YAML, definitions.

Everything here works on plain rosidl-generated Python message classes and needs no ROS
context (nothing imports ``rclpy``), so ROS-free cores, the bag tools and the tests can all
use it.

* :func:`pack_joint_state` / :func:`unpack_by_name` build and read ``sensor_msgs/JointState``
  by joint *name* (consumers never rely on the position of a joint in the arrays).
* :func:`stamp_to_ns` / :func:`ns_to_stamp` convert ``builtin_interfaces/Time`` with exact
  integer arithmetic.
* :func:`message_to_dict` / :func:`message_to_yaml` print messages like ``ros2 topic echo``.
  ``rosidl_runtime_py`` (which ``ros2 topic echo`` uses) ships no wheel for this environment
  and cannot be installed here, so the converter is written against the generated classes'
  ``get_fields_and_field_types()``.
* :func:`get_message_class` imports a class from a ``pkg/msg/Type`` string and
  :func:`message_definition` returns the concatenated ``.msg`` text that rosbag2 writes as
  the MCAP schema (encoding ``ros2msg``).
"""

from __future__ import annotations

import array
import contextlib
import functools
import importlib
import json
import math
import operator
import os
import re
import sys
from collections.abc import Sequence

import numpy as np
import yaml
from builtin_interfaces.msg import Time
from sensor_msgs.msg import JointState

from .errors import MessageError

__all__ = [
    "JOINT_STATE_FIELDS",
    "MessageError",
    "get_message_class",
    "message_definition",
    "message_to_dict",
    "message_to_yaml",
    "ns_to_stamp",
    "pack_joint_state",
    "package_share_directory",
    "split_type_name",
    "stamp_to_ns",
    "tool_node",
    "type_description_hash",
    "unpack_by_name",
    "unpack_torque",
]

#: The per-joint array fields of ``sensor_msgs/JointState``.
JOINT_STATE_FIELDS = ("position", "velocity", "effort")

_NS_PER_S = 1_000_000_000
_INT32_MIN, _INT32_MAX = -(2**31), 2**31 - 1
_NAME_RE = re.compile(r"^[A-Za-z][A-Za-z0-9_]*$")
#: Separator rosbag2 puts between the sections of a full message definition.
DEFINITION_SEPARATOR = "=" * 80


# --------------------------------------------------------------------------- JointState


def _as_int(value, name):
    """Return ``value`` as a Python int, refusing floats and bools (exact arithmetic)."""
    if isinstance(value, bool):
        raise MessageError(f"{name} must be an integer number of nanoseconds, got {value!r}")
    try:
        return operator.index(value)
    except TypeError:
        raise MessageError(
            f"{name} must be an integer number of nanoseconds, got {value!r}") from None


def _joint_names(names):
    """Validate joint names: a sequence of unique non-empty strings."""
    if isinstance(names, str) or not isinstance(names, Sequence | np.ndarray):
        raise MessageError(f"names must be a sequence of joint-name strings, got {names!r}")
    out = []
    for i, name in enumerate(names):
        if not isinstance(name, str) or not name:
            raise MessageError(f"names[{i}] must be a non-empty string, got {name!r}")
        out.append(name)
    seen = set()
    for name in out:
        if name in seen:
            raise MessageError(f"joint name {name!r} appears more than once in names")
        seen.add(name)
    return out


def _joint_values(values, field, names):
    """Validate one per-joint array: 1-D, one finite float per joint name."""
    try:
        arr = np.asarray(values, dtype=np.float64)
    except (TypeError, ValueError):
        raise MessageError(f"{field} must be numeric, got {values!r}") from None
    if arr.ndim != 1:
        raise MessageError(f"{field} must be 1-D, got shape {arr.shape}")
    if arr.size != len(names):
        raise MessageError(
            f"{field} has length {arr.size}, expected {len(names)} (one per name)")
    bad = np.flatnonzero(~np.isfinite(arr))
    if bad.size:
        i = int(bad[0])
        raise MessageError(f"{field}[{names[i]!r}] is not finite ({arr[i]})")
    return arr


def pack_joint_state(names, position=None, velocity=None, effort=None, *, stamp_ns,
                     frame_id=""):
    """Build a ``sensor_msgs/JointState``.

    Parameters
    ----------
    names : sequence of str
        Joint names, unique and non-empty.
    position, velocity, effort : array_like or None, optional
        One finite value per name; ``None`` leaves the field empty (allowed by the message
        definition).
    stamp_ns : int
        Header stamp in integer nanoseconds (ROS time: sim time in lockstep).
    frame_id : str, optional
        Header frame id.

    Returns
    -------
    sensor_msgs.msg.JointState

    Raises
    ------
    MessageError
        Duplicate or non-string names, a field of the wrong length or shape, a non-finite
        value (the message names the field and joint) or a bad stamp.
    """
    joint_names = _joint_names(names)
    msg = JointState()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.header.frame_id = str(frame_id)
    msg.name = joint_names
    for field, values in zip(JOINT_STATE_FIELDS, (position, velocity, effort), strict=True):
        if values is not None:
            setattr(msg, field, array.array("d", _joint_values(values, field, joint_names)))
    return msg


def unpack_by_name(msg, names, field):
    """Read one per-joint field of a JointState for the given joints, found by name.

    Parameters
    ----------
    msg : sensor_msgs.msg.JointState
        The message (any joint order, extra joints allowed).
    names : sequence of str
        The joints wanted, in the order wanted.
    field : {'position', 'velocity', 'effort'}
        Which array to read.

    Returns
    -------
    numpy.ndarray
        float64 array, ``len(names)`` values in the order of ``names``.

    Raises
    ------
    MessageError
        Unknown field, a wanted joint missing from ``msg.name``, duplicated names in the
        message, a field whose length differs from ``len(msg.name)``, or a non-finite value
        for a wanted joint. The message names the joint or field.
    """
    if field not in JOINT_STATE_FIELDS:
        raise MessageError(f"field must be one of {JOINT_STATE_FIELDS}, got {field!r}")
    wanted = _joint_names(names)
    msg_names = list(msg.name)
    index = {}
    for i, name in enumerate(msg_names):
        if name in index:
            raise MessageError(f"joint {name!r} appears more than once in JointState.name")
        index[name] = i
    values = np.asarray(getattr(msg, field), dtype=np.float64)
    if values.size != len(msg_names):
        raise MessageError(
            f"JointState.{field} has length {values.size}, expected {len(msg_names)} "
            f"(one per name)")
    out = np.empty(len(wanted), dtype=np.float64)
    for k, name in enumerate(wanted):
        i = index.get(name)
        if i is None:
            raise MessageError(f"joint {name!r} missing from JointState.name {msg_names}")
        value = values[i]
        if not math.isfinite(value):
            raise MessageError(f"JointState.{field}[{name!r}] is not finite ({value})")
        out[k] = value
    return out


def unpack_torque(msg):
    """Stamp [ns] and the 2 torques [N m] of a torque message (names exactly joint1, joint2).

    Raises
    ------
    MessageError
        Unknown or missing joint names, wrong lengths, non-finite values, bad stamp.
    """
    from .names import JOINTS

    names = list(msg.name)
    if sorted(names) != sorted(JOINTS):
        raise MessageError(f"torque message joint names {names}: expected exactly "
                           f"{list(JOINTS)}")
    stamp_ns = stamp_to_ns(msg.header.stamp)
    return stamp_ns, unpack_by_name(msg, JOINTS, "effort")


# --------------------------------------------------------------------------- stamps


def stamp_to_ns(stamp):
    """Convert a ``builtin_interfaces/Time`` to integer nanoseconds (exact).

    Raises
    ------
    MessageError
        If ``nanosec`` is not in ``[0, 1e9)``.
    """
    sec, nanosec = int(stamp.sec), int(stamp.nanosec)
    if not 0 <= nanosec < _NS_PER_S:
        raise MessageError(f"stamp.nanosec must be in [0, 1e9), got {nanosec}")
    return sec * _NS_PER_S + nanosec


def ns_to_stamp(ns):
    """Convert integer nanoseconds to ``builtin_interfaces/Time`` (exact, floor division).

    Negative times get a negative ``sec`` and ``0 <= nanosec < 1e9``, as ROS does.

    Raises
    ------
    MessageError
        If ``ns`` is not an integer or ``sec`` would not fit in int32.
    """
    ns = _as_int(ns, "stamp_ns")
    sec, nanosec = divmod(ns, _NS_PER_S)
    if not _INT32_MIN <= sec <= _INT32_MAX:
        raise MessageError(f"stamp_ns {ns} is out of range for builtin_interfaces/Time.sec")
    return Time(sec=sec, nanosec=nanosec)


# --------------------------------------------------------------------------- dict / YAML


def _is_message(value):
    return hasattr(value, "get_fields_and_field_types")


def _to_plain(value):
    """Convert one field value to plain Python (lists, ints, floats, str, dicts)."""
    if _is_message(value):
        return message_to_dict(value)
    if isinstance(value, bytes):
        # 'byte'/'octet' fields hold length-1 bytes; print their integer value (YAML-safe).
        return value[0] if len(value) == 1 else list(value)
    if isinstance(value, np.ndarray | array.array):
        return [_to_plain(v) for v in value.tolist()]
    if isinstance(value, list | tuple):
        return [_to_plain(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    return value


def message_to_dict(msg):
    """Convert a ROS message to nested plain dicts (field order kept; arrays become lists).

    Parameters
    ----------
    msg : ROS message instance

    Returns
    -------
    dict
    """
    if not _is_message(msg):
        raise MessageError(f"expected a ROS message instance, got {type(msg).__name__}")
    return {name: _to_plain(getattr(msg, name)) for name in msg.get_fields_and_field_types()}


class _EchoDumper(yaml.SafeDumper):
    """YAML dumper for echo output (safe types only)."""


def message_to_yaml(msg):
    """Format a message like ``ros2 topic echo``: a YAML block followed by ``---``.

    Returns
    -------
    str
        Ends with ``"---\\n"``.
    """
    text = yaml.dump(message_to_dict(msg), Dumper=_EchoDumper, sort_keys=False,
                     default_flow_style=False, allow_unicode=True, width=sys.maxsize)
    return text + "---\n"


# --------------------------------------------------------------------------- types


def split_type_name(type_name):
    """Split ``'pkg/msg/Type'`` (or ``'pkg/Type'``) into ``(pkg, 'msg', Type)``.

    Raises
    ------
    MessageError
        If the name is not of that form.
    """
    parts = type_name.split("/") if isinstance(type_name, str) else []
    if len(parts) == 2:
        parts = [parts[0], "msg", parts[1]]
    if len(parts) != 3 or parts[1] != "msg" or not all(_NAME_RE.match(p) for p in parts):
        raise MessageError(f"message type must look like 'pkg/msg/Type', got {type_name!r}")
    return tuple(parts)


@functools.cache
def get_message_class(type_name):
    """Import the Python class of a message type given as ``'pkg/msg/Type'``.

    Raises
    ------
    MessageError
        Malformed name, package not importable, or no such message in the package.
    """
    pkg, sub, name = split_type_name(type_name)
    try:
        module = importlib.import_module(f"{pkg}.{sub}")
    except ImportError as exc:
        raise MessageError(f"message package {pkg!r} of type {type_name!r} is not "
                           f"importable: {exc}") from None
    cls = getattr(module, name, None)
    if cls is None or not hasattr(cls, "get_fields_and_field_types"):
        raise MessageError(f"package {pkg!r} has no message {name!r} (type {type_name!r})")
    return cls


def package_share_directory(package):
    """Return the share directory of an installed ROS package.

    Uses ``ament_index_python`` (``AMENT_PREFIX_PATH``); when that is unset or does not know
    the package (pip wheels do not set it), falls back to ``<sys.prefix>/share/<package>``,
    where the ROS wheels install their interface files.

    Raises
    ------
    MessageError
        If no share directory is found.
    """
    try:
        from ament_index_python.packages import (
            PackageNotFoundError,
            get_package_share_directory,
        )
    except ImportError:  # pragma: no cover - ament_index_python ships with rclpy
        pass
    else:
        try:
            return get_package_share_directory(package)
        except (OSError, PackageNotFoundError, LookupError, ValueError):
            pass
    path = os.path.join(sys.prefix, "share", package)
    if os.path.isdir(path):
        return path
    raise MessageError(f"share directory of package {package!r} not found "
                       f"(AMENT_PREFIX_PATH or {path})")


def _interface_file(type_name, ext):
    pkg, sub, name = split_type_name(type_name)
    path = os.path.join(package_share_directory(pkg), sub, f"{name}.{ext}")
    if not os.path.isfile(path):
        raise MessageError(f"no {ext} file for {type_name!r} at {path}")
    return path


def _nested_types(cls):
    """Full names ``pkg/msg/Type`` of the non-primitive field types of a message class."""
    from rosidl_parser.definition import AbstractNestedType, NamespacedType

    out = set()
    for slot_type in cls.SLOT_TYPES:
        if isinstance(slot_type, AbstractNestedType):
            slot_type = slot_type.value_type
        if isinstance(slot_type, NamespacedType):
            out.add("/".join([*slot_type.namespaces, slot_type.name]))
    return out


def _short(type_name):
    """``'pkg/msg/Type'`` -> ``'pkg/Type'`` (the form rosbag2 uses after ``MSG:``)."""
    pkg, _, name = split_type_name(type_name)
    return f"{pkg}/{name}"


@functools.cache
def message_definition(type_name):
    """Full message definition text, as rosbag2 writes it into MCAP schemas (``ros2msg``).

    The ``.msg`` text of the type, then for each nested non-primitive type (recursively,
    each once, depth first, dependencies of a type in sorted order like rosbag2) a line of
    80 ``=``, a line ``MSG: pkg/Type`` and that type's ``.msg`` text.

    Parameters
    ----------
    type_name : str
        ``'pkg/msg/Type'``.

    Returns
    -------
    str

    Raises
    ------
    MessageError
        Unknown type or missing ``.msg`` file.
    """
    seen = set()

    def text_of(full):
        with open(_interface_file(full, "msg"), encoding="utf-8") as fh:
            result = fh.read()
        for dep in sorted(_nested_types(get_message_class(full)), key=_short):
            if dep not in seen:
                seen.add(dep)
                result += f"\n{DEFINITION_SEPARATOR}\nMSG: {_short(dep)}\n" + text_of(dep)
        return result

    pkg, sub, name = split_type_name(type_name)
    return text_of(f"{pkg}/{sub}/{name}")


@functools.cache
def type_description_hash(type_name):
    """The ``RIHS01_...`` type description hash of a message type, or ``''`` if unknown.

    Read from the ``.json`` type description the ROS packages install next to the ``.msg``.
    """
    try:
        path = _interface_file(type_name, "json")
        with open(path, encoding="utf-8") as fh:
            hashes = json.load(fh).get("type_hashes", [])
    except (MessageError, OSError, ValueError):
        return ""
    pkg, sub, name = split_type_name(type_name)
    for entry in hashes:
        if entry.get("type_name") == f"{pkg}/{sub}/{name}":
            return str(entry.get("hash_string", ""))
    return ""


@contextlib.contextmanager
def tool_node(name, context=None):
    """Yield ``(context, node, executor)`` for a command-line tool (echo, bag play).

    With ``context=None`` a private context is initialised and shut down afterwards; the
    node is spun by its own SingleThreadedExecutor. Everything is torn down on exit.
    """
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor

    own_context = context is None
    if own_context:
        context = Context()
        rclpy.init(context=context)
    node = executor = None
    try:
        node = rclpy.create_node(name, context=context)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        yield context, node, executor
    finally:
        if executor is not None:
            executor.shutdown(timeout_sec=1.0)
        if node is not None:
            node.destroy_node()
        if own_context:
            rclpy.try_shutdown(context=context)
