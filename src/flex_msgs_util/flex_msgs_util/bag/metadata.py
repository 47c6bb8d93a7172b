"""``metadata.yaml`` of a bag (rosbag2 metadata version 9): build, write atomically, read.

The same content is also stored in the MCAP file (metadata record ``rosbag2``), as
rosbag2's MCAP plugin does.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import yaml

from .errors import BagError, _one_line
from .qos import _parse_qos_list

METADATA_FILE = "metadata.yaml"
METADATA_VERSION = 9
ROS_DISTRO = "jazzy"
_YAML_DUMPER = getattr(yaml, "CSafeDumper", yaml.SafeDumper)


def _file_entry(name, start, end, count):
    return {"path": name,
            "starting_time": {"nanoseconds_since_epoch": start if start is not None else 0},
            "duration": {"nanoseconds": 0 if start is None else end - start},
            "message_count": count}


def _metadata_dict(files, topics, custom_data=None):
    """The ``metadata.yaml`` content of a bag.

    Parameters
    ----------
    files : list of tuple
        ``(relative file name, start_ns or None, end_ns or None, message count)``.
    topics : list of tuple
        ``(name, type, offered_qos_profiles, type hash, message count)``; the profiles as
        a YAML string or already parsed (a list of mappings: the writer parses them once,
        since it rewrites metadata.yaml several times a second while recording).
    custom_data : mapping, optional
    """
    starts = [f[1] for f in files if f[1] is not None]
    ends = [f[2] for f in files if f[2] is not None]
    start = min(starts) if starts else None
    end = max(ends) if ends else None
    return {
        "rosbag2_bagfile_information": {
            "version": METADATA_VERSION,
            "storage_identifier": "mcap",
            "duration": {"nanoseconds": 0 if start is None else end - start},
            "starting_time": {"nanoseconds_since_epoch": 0 if start is None else start},
            "message_count": sum(f[3] for f in files),
            "topics_with_message_count": [
                {
                    "topic_metadata": {
                        "name": name,
                        "type": type_name,
                        "serialization_format": "cdr",
                        "offered_qos_profiles": _parse_qos_list(qos_yaml),
                        "type_description_hash": type_hash,
                    },
                    "message_count": count,
                }
                for name, type_name, qos_yaml, type_hash, count in topics
            ],
            "compression_format": "",
            "compression_mode": "",
            "relative_file_paths": [f[0] for f in files],
            "files": [_file_entry(*f) for f in files],
            "custom_data": dict(custom_data or {}) or None,
            "ros_distro": ROS_DISTRO,
        }
    }


def _write_metadata_file(directory, meta):
    """Write ``metadata.yaml`` atomically (a reader never sees a half-written file)."""
    tmp = Path(directory) / (METADATA_FILE + ".tmp")
    tmp.write_text(yaml.dump(meta, Dumper=_YAML_DUMPER, sort_keys=False,
                             default_flow_style=False), encoding="utf-8")
    tmp.replace(Path(directory) / METADATA_FILE)


def _rosbag2_metadata_record(meta):
    """rosbag2's MCAP plugin stores the bag metadata in the file as well (record 'rosbag2')."""
    return {"serialized_metadata": yaml.dump(meta["rosbag2_bagfile_information"],
                                             Dumper=_YAML_DUMPER, sort_keys=False)}


def _load_metadata(meta_path):
    """Read and check ``metadata.yaml``; return its ``rosbag2_bagfile_information``."""
    key = "rosbag2_bagfile_information"
    try:
        text = meta_path.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise BagError(f"{meta_path} is not a UTF-8 text file (expected rosbag2 YAML)") \
            from None
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise BagError(f"{meta_path} is not valid YAML: {_one_line(exc)}") from None
    if not isinstance(doc, Mapping) or key not in doc:
        got = "an empty file" if doc is None else f"a {type(doc).__name__}"
        if isinstance(doc, Mapping):
            got = f"keys {sorted(map(str, doc))}"
        raise BagError(f"{meta_path}: expected a mapping with key '{key}', got {got}")
    info = doc[key]
    if not isinstance(info, Mapping):
        raise BagError(f"{meta_path}: {key} must be a mapping, got {info!r}")
    rel = info.get("relative_file_paths")
    if (not isinstance(rel, list) or not rel
            or not all(isinstance(r, str) and r for r in rel)):
        raise BagError(f"{meta_path}: {key}.relative_file_paths must be a non-empty list of "
                       f"file names, got {rel!r}")
    storage = info.get("storage_identifier", "mcap")
    if storage != "mcap":
        raise BagError(f"{meta_path}: {key}.storage_identifier must be 'mcap' (the only "
                       f"storage read here), got {storage!r}")
    return dict(info)
