"""rosbag2-compatible MCAP bags: one writer for the offline simulator and the recorder, one reader.

A bag is a folder (as ``ros2 bag record -s mcap`` writes it, Jazzy, metadata version 9)::

    BAG/metadata.yaml          rosbag2_bagfile_information (counts, duration, per-topic QoS, hashes)
    BAG/<name>_0.mcap          profile ``ros2``; schemas ``ros2msg`` (full concatenated .msg text);
                               messages ``cdr``; channel metadata ``offered_qos_profiles`` and
                               ``topic_type_hash``; a ``rosbag2`` metadata record at close

Writing
-------
``BagWriter(out_dir)`` refuses an existing non-empty folder, a path that is not a folder and a
place it cannot write, when constructed (before anything runs). Messages go into small MCAP chunks
(256 KiB) and the file is flushed to the operating system at most every 0.5 s of wall time
(``flush_interval``): after a SIGKILL of the writing process everything written more than about a
second earlier is on disk. (This protects against a killed process, not against power loss: the
file is fsync'ed only at close.) ``metadata.yaml`` is written at start (provisional, marked
``custom_data: {backlash.status: recording}``) and rewritten at close with the final counts.
Any ``OSError`` while writing (disk full: ENOSPC) raises :class:`BagError` at once, naming the file
and the number of messages that were written; nothing is truncated silently.

Reading, and recovering an interrupted recording
------------------------------------------------
``BagReader(path)`` accepts a bag folder or a bare ``.mcap``. A missing, foreign or corrupt file
raises :class:`BagError` (chunk CRCs are checked). A file without footer and summary (the writer was
killed, or the disk filled up) is *truncated*: ``BagReader(path)`` refuses it with a message saying
so; ``BagReader(path, recover=True)`` reads every complete chunk (all messages but those of the
last fraction of a second) and says how many it found (:attr:`BagReader.recovery_note`).
To turn an interrupted recording into a complete bag::

    backlash export BROKEN_BAG --recover --bag FIXED_BAG      # or: recover_bag(src, dst)

``backlash replay BAG --recover`` and ``backlash export BAG --csv DIR --recover`` read it directly.
"""
from __future__ import annotations

import errno
import importlib
import io
import json
import os
import re
import struct
import sys
import time
from collections import OrderedDict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Dict, Iterable, Iterator, List, Optional, Tuple

import yaml

__all__ = [
    "BagError", "BagWriter", "BagReader", "TopicInfo", "recover_bag",
    "message_definition", "type_hash", "normalize_type", "message_class",
    "qos_to_dict", "qos_dicts", "qos_yaml", "qos_from_dict", "stamp_offset", "cdr_length",
    "DEFAULT_QOS", "ROS_DISTRO",
]

ROS_DISTRO = "jazzy"
METADATA_VERSION = 9
MCAP_MAGIC = b"\x89MCAP0\r\n"
_SEPARATOR = "=" * 80
_PRIMITIVES = {"bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16",
               "int32", "uint32", "int64", "uint64", "string", "wstring"}
_INFINITE_NS = 2**63 - 1  # RMW_DURATION_INFINITE


class BagError(Exception):
    """A bag cannot be written or read; the message names the file and the problem."""


# ------------------------------------------------------------------ type names and definitions
def normalize_type(type_name: str) -> str:
    """``pkg/Type`` or ``pkg/msg/Type`` -> ``pkg/msg/Type``."""
    parts = type_name.strip().split("/")
    if len(parts) == 2:
        parts = [parts[0], "msg", parts[1]]
    if len(parts) != 3 or not all(parts) or parts[1] != "msg":
        raise BagError(f"message type {type_name!r}: expected 'package/msg/Type'")
    return "/".join(parts)


def _share_candidates(pkg: str) -> Iterator[Path]:
    for prefix in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep):
        if prefix:
            yield Path(prefix) / "share" / pkg
    yield Path(sys.prefix) / "share" / pkg
    try:
        spec = importlib.util.find_spec(pkg)
    except (ImportError, ValueError):
        spec = None
    if spec is not None and spec.origin:
        for parent in Path(spec.origin).resolve().parents:
            yield parent / "share" / pkg


def _share_dir(pkg: str) -> Path:
    for cand in _share_candidates(pkg):
        if (cand / "msg").is_dir():
            return cand
    raise BagError(f"message package {pkg!r}: no share/{pkg}/msg folder found "
                   f"(looked in AMENT_PREFIX_PATH, {sys.prefix}/share and beside the module)")


_DEF_CACHE: Dict[str, str] = {}
_HASH_CACHE: Dict[str, str] = {}


def _msg_text(pkg: str, name: str) -> str:
    path = _share_dir(pkg) / "msg" / f"{name}.msg"
    try:
        return path.read_text(encoding="utf-8")
    except OSError as exc:
        raise BagError(f"message definition {pkg}/msg/{name}: cannot read {path}: "
                       f"{exc.strerror or exc}") from None


def _dependencies(text: str, pkg: str) -> List[str]:
    """Sorted ``pkg/Type`` names of the non-primitive field types of a .msg text."""
    deps = set()
    for line in text.splitlines():
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        base = re.sub(r"\[[^\]]*\]$", "", line.split()[0])
        base = re.sub(r"<=\d+$", "", base)
        if base in _PRIMITIVES:
            continue
        if "/" not in base:
            base = f"{pkg}/{base}"
        parts = base.split("/")
        deps.add(f"{parts[0]}/{parts[-1]}")
    return sorted(deps)


def message_definition(type_name: str) -> str:
    """Full ``ros2msg`` text as rosbag2 writes it: root .msg text, then for each dependency
    (depth first, sorted, once) a line of 80 '=' and ``MSG: pkg/Type`` and its text."""
    full = normalize_type(type_name)
    if full in _DEF_CACHE:
        return _DEF_CACHE[full]
    pkg, _, name = full.split("/")
    seen = set()

    def append(p: str, n: str, depth: int) -> str:
        if depth > 50:
            raise BagError(f"message definition of {full}: dependencies nested too deep")
        text = _msg_text(p, n)
        out = text
        for dep in _dependencies(text, p):
            if dep in seen:
                continue
            seen.add(dep)
            dp, dn = dep.split("/")
            out += f"\n{_SEPARATOR}\nMSG: {dep}\n" + append(dp, dn, depth + 1)
        return out

    result = append(pkg, name, 0)
    _DEF_CACHE[full] = result
    return result


def type_hash(type_name: str) -> str:
    """RIHS01 type description hash from ``share/<pkg>/msg/<Type>.json``."""
    full = normalize_type(type_name)
    if full in _HASH_CACHE:
        return _HASH_CACHE[full]
    pkg, _, name = full.split("/")
    path = _share_dir(pkg) / "msg" / f"{name}.json"
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
        value = next(h["hash_string"] for h in data["type_hashes"] if h["type_name"] == full)
    except (OSError, ValueError, KeyError, StopIteration) as exc:
        raise BagError(f"type hash of {full}: cannot read it from {path}: {exc}") from None
    _HASH_CACHE[full] = value
    return value


def message_class(type_name: str):
    """The Python message class for ``pkg/msg/Type`` (rosidl_runtime_py.get_message if present)."""
    full = normalize_type(type_name)
    try:
        from rosidl_runtime_py.utilities import get_message  # not shipped as a wheel here
    except ImportError:
        get_message = None
    try:
        if get_message is not None:
            return get_message(full)
        pkg, _, name = full.split("/")
        return getattr(importlib.import_module(f"{pkg}.msg"), name)
    except (ImportError, AttributeError, ValueError) as exc:
        raise BagError(f"message type {full}: its Python package is not installed ({exc})") from None


def stamp_offset(type_name: str) -> Optional[int]:
    """Byte offset of the stamp in the CDR of ``type_name``, if its first field is a
    ``std_msgs/Header`` or a ``builtin_interfaces/Time`` (int32 sec, uint32 nanosec right after the
    4-byte encapsulation header), else None."""
    fields = message_class(type_name).get_fields_and_field_types()
    if not fields:
        return None
    first = next(iter(fields.values()))
    if first in ("std_msgs/Header", "builtin_interfaces/Time"):
        return 4
    return None


# -------------------------------------------------------------- exact CDR length of a message
# rclpy.serialization.serialize_message returns the buffer of Fast CDR's size *estimate*: for
# messages with empty sequences it carries up to a dozen uninitialised bytes after the data.
# DDS puts only the real data on the wire, and strict readers (rosbags) reject the extra bytes,
# so the writer cuts the CDR to its exact length, computed here from the type's SLOT_TYPES.
_BASIC_SIZES = {"boolean": 1, "octet": 1, "char": 1, "int8": 1, "uint8": 1, "int16": 2,
                "uint16": 2, "int32": 4, "uint32": 4, "int64": 8, "uint64": 8, "float": 4,
                "double": 8}
_SIZE_PLANS: Dict[type, Any] = {}


class _NoPlan(Exception):
    pass


def _value_plan(t):
    """-> function(value, pos) -> pos after the value (pos relative to the CDR origin)."""
    from rosidl_parser import definition as d

    if isinstance(t, d.BasicType):
        size = _BASIC_SIZES.get(t.typename)
        if size is None:
            raise _NoPlan(t.typename)
        return lambda v, pos, a=size, n=size: ((pos + a - 1) & -a) + n
    if isinstance(t, d.AbstractWString):
        raise _NoPlan("wstring")
    if isinstance(t, d.AbstractString):
        def string(v, pos):
            pos = ((pos + 3) & -4) + 5
            return pos + (len(v) if v.isascii() else len(v.encode("utf-8")))
        return string
    if isinstance(t, d.NamespacedType):
        module = importlib.import_module(".".join(t.namespaces))
        cls = getattr(module, t.name)
        return lambda v, pos, c=cls: _plan(c)(v, pos)
    if isinstance(t, (d.Array, d.AbstractSequence)):
        element = t.value_type
        prefix = isinstance(t, d.AbstractSequence)
        if isinstance(element, d.BasicType) and element.typename in _BASIC_SIZES:
            size = _BASIC_SIZES[element.typename]

            def basic_array(v, pos, a=size, prefix=prefix):
                n = len(v)
                if prefix:
                    pos = ((pos + 3) & -4) + 4
                if n:
                    pos = ((pos + a - 1) & -a) + n * a
                return pos
            return basic_array
        inner = _value_plan(element)

        def array(v, pos, inner=inner, prefix=prefix):
            if prefix:
                pos = ((pos + 3) & -4) + 4
            for item in v:
                pos = inner(item, pos)
            return pos
        return array
    raise _NoPlan(type(t).__name__)


def _plan(cls):
    plan = _SIZE_PLANS.get(cls)
    if plan is None:
        steps = [(slot, _value_plan(t)) for slot, t in zip(cls.__slots__, cls.SLOT_TYPES)]

        def plan(msg, pos, steps=steps):
            for slot, fn in steps:
                pos = fn(getattr(msg, slot), pos)
            return pos
        _SIZE_PLANS[cls] = plan
    return plan


def cdr_length(msg) -> Optional[int]:
    """Exact length in bytes of the CDR serialization of ``msg`` (with the 4-byte encapsulation
    header), or None for types this does not handle (wstring, long double)."""
    try:
        return 4 + _plan(type(msg))(msg, 0)
    except _NoPlan:
        _SIZE_PLANS[type(msg)] = None
        return None
    except TypeError:
        if _SIZE_PLANS.get(type(msg), 0) is None:
            return None
        raise


# ------------------------------------------------------------------------------------- QoS
_POLICY_NAMES = {
    "history": ("system_default", "keep_last", "keep_all", "unknown"),
    "reliability": ("system_default", "reliable", "best_effort", "unknown", "best_available"),
    "durability": ("system_default", "transient_local", "volatile", "unknown", "best_available"),
    "liveliness": ("system_default", "automatic", "manual_by_topic", "unknown", "best_available"),
}

#: rclpy's default publisher QoS, as a rosbag2 v9 profile
DEFAULT_QOS = {
    "history": "keep_last", "depth": 10, "reliability": "reliable", "durability": "volatile",
    "deadline": {"sec": 0, "nsec": 0}, "lifespan": {"sec": 0, "nsec": 0},
    "liveliness": "system_default", "liveliness_lease_duration": {"sec": 0, "nsec": 0},
    "avoid_ros_namespace_conventions": False,
}


def _time_dict(value) -> Dict[str, int]:
    if isinstance(value, dict):
        return {"sec": int(value.get("sec", 0)), "nsec": int(value.get("nsec", 0))}
    ns = int(getattr(value, "nanoseconds", value))
    ns = min(max(ns, 0), _INFINITE_NS)
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def _policy(kind: str, value) -> str:
    if isinstance(value, str):
        name = value.lower()
    elif isinstance(value, int) and not hasattr(value, "name"):
        names = _POLICY_NAMES[kind]
        name = names[value] if 0 <= value < len(names) else "unknown"
    else:
        name = str(getattr(value, "name", value)).lower()
    if name not in _POLICY_NAMES[kind]:
        raise BagError(f"QoS {kind} {value!r}: expected one of {', '.join(_POLICY_NAMES[kind])}")
    return name


def qos_to_dict(qos) -> Dict[str, Any]:
    """One QoS profile (rclpy QoSProfile or a rosbag2 v9 dict) -> rosbag2 v9 dict."""
    if qos is None:
        return dict(DEFAULT_QOS)
    get = (lambda k, d: qos.get(k, d)) if isinstance(qos, dict) else \
        (lambda k, d: getattr(qos, k, d))
    return {
        "history": _policy("history", get("history", "keep_last")),
        "depth": int(get("depth", 0)),
        "reliability": _policy("reliability", get("reliability", "reliable")),
        "durability": _policy("durability", get("durability", "volatile")),
        "deadline": _time_dict(get("deadline", 0)),
        "lifespan": _time_dict(get("lifespan", 0)),
        "liveliness": _policy("liveliness", get("liveliness", "system_default")),
        "liveliness_lease_duration": _time_dict(get("liveliness_lease_duration", 0)),
        "avoid_ros_namespace_conventions": bool(get("avoid_ros_namespace_conventions", False)),
    }


def qos_dicts(qos) -> List[Dict[str, Any]]:
    """QoS argument of :meth:`BagWriter.add_topic` -> list of rosbag2 v9 dicts. Accepts None
    (rclpy's default), a QoSProfile, a dict, YAML text (as in channel metadata) or a list."""
    if qos is None:
        return [dict(DEFAULT_QOS)]
    if isinstance(qos, str):
        try:
            loaded = yaml.safe_load(qos) if qos.strip() else []
        except yaml.YAMLError as exc:
            raise BagError(f"offered_qos_profiles is not valid YAML: {exc}") from None
        qos = loaded or []
    if isinstance(qos, (list, tuple)):
        return [qos_to_dict(q) for q in qos]
    return [qos_to_dict(qos)]


class _Dumper(yaml.SafeDumper):
    """Block style with indented sequences and ``~`` for null, as yaml-cpp (rosbag2) writes."""

    def increase_indent(self, flow=False, indentless=False):
        return super().increase_indent(flow, False)


_Dumper.add_representer(type(None), lambda d, _: d.represent_scalar("tag:yaml.org,2002:null", "~"))


def _dump(data) -> str:
    return yaml.dump(data, Dumper=_Dumper, default_flow_style=False, sort_keys=False,
                     allow_unicode=True, width=1 << 20)


def qos_yaml(profiles: List[Dict[str, Any]]) -> str:
    """Channel-metadata text of ``offered_qos_profiles`` (YAML sequence, as rosbag2 writes it)."""
    return _dump(profiles).rstrip("\n") if profiles else ""


def qos_from_dict(d: Dict[str, Any], default_depth: int = 1000):
    """rosbag2 v9 dict -> rclpy QoSProfile (for replay). A recorded keep-last depth of 0
    (DDS does not report the publisher's depth) becomes ``default_depth``."""
    from rclpy.duration import Duration
    from rclpy.qos import (DurabilityPolicy, HistoryPolicy, LivelinessPolicy, QoSProfile,
                           ReliabilityPolicy)

    def pol(enum, kind, fallback):
        name = _policy(kind, d.get(kind, fallback)).upper()
        if name == "UNKNOWN":
            name = fallback.upper()
        return enum[name]

    def dur(key):
        t = _time_dict(d.get(key, {"sec": 0, "nsec": 0}))
        ns = t["sec"] * 1_000_000_000 + t["nsec"]
        return Duration(nanoseconds=0 if ns >= _INFINITE_NS - 1 else ns)

    history = pol(HistoryPolicy, "history", "keep_last")
    if history == HistoryPolicy.SYSTEM_DEFAULT:
        history = HistoryPolicy.KEEP_LAST
    depth = int(d.get("depth", 0)) or default_depth
    return QoSProfile(history=history, depth=depth,
                      reliability=pol(ReliabilityPolicy, "reliability", "reliable"),
                      durability=pol(DurabilityPolicy, "durability", "volatile"),
                      deadline=dur("deadline"), lifespan=dur("lifespan"),
                      liveliness=pol(LivelinessPolicy, "liveliness", "system_default"),
                      liveliness_lease_duration=dur("liveliness_lease_duration"),
                      avoid_ros_namespace_conventions=bool(
                          d.get("avoid_ros_namespace_conventions", False)))


# ------------------------------------------------------------------------------------ writer
def _os_error_text(exc: OSError) -> str:
    name = errno.errorcode.get(exc.errno, "") if exc.errno else ""
    text = exc.strerror or str(exc)
    if exc.errno == errno.ENOSPC:
        text = "disk full: " + text
    return f"{text} ({name})" if name else text


@dataclass
class _Topic:
    name: str
    type: str
    qos: List[Dict[str, Any]]
    hash: str
    channel_id: int
    count: int = 0


class BagWriter:
    """Write a rosbag2-compatible (Jazzy, metadata v9) MCAP bag folder.

    ``BagWriter(out_dir, storage_name=None)``: ``out_dir`` must not exist or be an empty folder;
    the MCAP file is ``<storage_name>_0.mcap`` (default: the folder's name). Usable as a context
    manager; :meth:`close` writes the summary, the ``rosbag2`` metadata record and the final
    ``metadata.yaml``.
    """

    def __init__(self, out_dir, storage_name: Optional[str] = None, *,
                 chunk_size: int = 256 * 1024, flush_interval: float = 0.5,
                 custom_data: Optional[Dict[str, str]] = None):
        from mcap.writer import CompressionType, Writer
        from mcap import __version__ as mcap_version

        self.path = Path(out_dir)
        self.closed = False
        self._failed: Optional[str] = None
        path = self.path
        if path.exists() and not path.is_dir():
            raise BagError(f"bag folder {path}: exists and is not a folder")
        if path.is_dir():
            try:
                if any(path.iterdir()):
                    raise BagError(f"bag folder {path}: exists and is not empty "
                                   f"(refusing to overwrite a recording; choose a new folder)")
            except PermissionError as exc:
                raise BagError(f"bag folder {path}: cannot list it: {_os_error_text(exc)}") from None
        try:
            path.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise BagError(f"bag folder {path}: cannot create it: {_os_error_text(exc)}") from None
        name = storage_name or path.resolve().name or "bag"
        if "/" in name or name in (".", ".."):
            raise BagError(f"storage name {name!r}: must be a plain file name")
        self.storage_name = name
        self.relative_path = f"{name}_0.mcap"
        self.mcap_path = path / self.relative_path
        self.metadata_path = path / "metadata.yaml"
        self.custom_data = {str(k): str(v) for k, v in (custom_data or {}).items()}
        try:
            self._fh = open(self.mcap_path, "xb")
        except OSError as exc:
            raise BagError(f"bag file {self.mcap_path}: cannot create it: "
                           f"{_os_error_text(exc)}") from None
        self._topics: "OrderedDict[str, _Topic]" = OrderedDict()
        self._schemas: Dict[str, int] = {}
        self._classes: Dict[str, type] = {}
        self._t_min: Optional[int] = None
        self._t_max: Optional[int] = None
        self.message_count = 0
        self._flush_interval = float(flush_interval)
        self._last_flush = time.monotonic()
        self._writer = Writer(self._fh, chunk_size=int(chunk_size),
                              compression=CompressionType.NONE, enable_crcs=True,
                              enable_data_crcs=True)
        try:
            self._writer.start(profile="ros2",
                               library=f"backlash_tools.bag (mcap-python {mcap_version})")
            self._fh.flush()
            self._write_metadata_yaml(final=False)
        except OSError as exc:
            self._abort()
            raise BagError(f"bag folder {path}: cannot write to it: {_os_error_text(exc)}") from None

    # ---------------------------------------------------------------- topics
    def add_topic(self, name: str, type_name: str, qos=None) -> None:
        """Register ``name`` with ``type_name`` (``pkg/msg/Type``) and its offered QoS profiles
        (QoSProfile, dict, list of them, YAML text or None for rclpy's default). Adding the same
        topic again with the same type does nothing."""
        self._check_open()
        if not isinstance(name, str) or not name.startswith("/"):
            raise BagError(f"topic name {name!r}: must be an absolute name starting with '/'")
        full = normalize_type(type_name)
        if name in self._topics:
            if self._topics[name].type != full:
                raise BagError(f"topic {name}: already added with type {self._topics[name].type}, "
                               f"not {full}")
            return
        profiles = qos_dicts(qos)
        thash = type_hash(full)
        try:
            if full not in self._schemas:
                self._schemas[full] = self._writer.register_schema(
                    name=full, encoding="ros2msg",
                    data=message_definition(full).encode("utf-8"))
            channel_id = self._writer.register_channel(
                topic=name, message_encoding="cdr", schema_id=self._schemas[full],
                metadata={"offered_qos_profiles": qos_yaml(profiles), "topic_type_hash": thash})
        except OSError as exc:
            self._fail(exc)
        self._topics[name] = _Topic(name, full, profiles, thash, channel_id)
        self._guarded(self._write_metadata_yaml, False)

    @property
    def topics(self) -> Dict[str, str]:
        return {t.name: t.type for t in self._topics.values()}

    def counts(self) -> Dict[str, int]:
        return {t.name: t.count for t in self._topics.values()}

    # -------------------------------------------------------------- messages
    def write(self, topic: str, cdr: bytes, log_time_ns: int,
              publish_time_ns: Optional[int] = None) -> None:
        """Append serialized CDR ``cdr`` on ``topic`` (added before) at ``log_time_ns``."""
        t = self._topics.get(topic)
        if t is None:
            self._check_open()
            raise BagError(f"topic {topic!r} was not added to {self.path} (call add_topic first)")
        if self._failed is not None or self.closed:
            self._check_open()
        log_time_ns = int(log_time_ns)
        if log_time_ns < 0:
            raise BagError(f"{topic}: negative log time {log_time_ns} ns")
        try:
            self._writer.add_message(
                t.channel_id, log_time_ns, cdr,
                log_time_ns if publish_time_ns is None else int(publish_time_ns), t.count)
            now = time.monotonic()
            if now - self._last_flush >= self._flush_interval:
                self._last_flush = now
                self._writer.flush()
        except OSError as exc:
            self._fail(exc)
        t.count += 1
        self.message_count += 1
        if self._t_min is None or log_time_ns < self._t_min:
            self._t_min = log_time_ns
        if self._t_max is None or log_time_ns > self._t_max:
            self._t_max = log_time_ns

    def write_msg(self, topic: str, msg, log_time_ns: int,
                  publish_time_ns: Optional[int] = None) -> None:
        """Serialize ``msg`` (rclpy.serialization.serialize_message) and :meth:`write` it."""
        t = self._topics.get(topic)
        if t is None:
            self._check_open()
            raise BagError(f"topic {topic!r} was not added to {self.path} (call add_topic first)")
        cls = self._classes.get(t.type)
        if cls is None:
            cls = self._classes[t.type] = message_class(t.type)
        if type(msg) is not cls:
            raise BagError(f"{topic}: message of type {type(msg).__module__}."
                           f"{type(msg).__name__}, topic has type {t.type}")
        from rclpy.serialization import serialize_message
        data = serialize_message(msg)
        n = cdr_length(msg)
        if n is not None and n < len(data):
            data = data[:n]
        self.write(topic, data, log_time_ns, publish_time_ns)

    def flush(self, sync: bool = False) -> None:
        """Finish the chunk in progress and hand everything to the OS (``sync``: also fsync)."""
        self._check_open()
        try:
            self._writer.flush()
            self._last_flush = time.monotonic()
            if sync:
                os.fsync(self._fh.fileno())
        except OSError as exc:
            self._fail(exc)

    def maybe_flush(self) -> None:
        """:meth:`flush` if the last flush is older than ``flush_interval`` (call it when idle)."""
        if not self.closed and self._failed is None and \
                time.monotonic() - self._last_flush >= self._flush_interval:
            self.flush()

    # ----------------------------------------------------------------- close
    def close(self) -> None:
        """Finish the MCAP (summary, ``rosbag2`` metadata record), write final metadata.yaml.
        After a write error it only closes the file (the bag stays incomplete: recover it)."""
        if self.closed:
            return
        if self._failed is not None:
            self._abort()
            return
        try:
            self._writer.flush()
            self._writer.add_metadata("rosbag2", {
                "serialized_metadata": _dump(self._bag_info(final=True)).rstrip("\n")})
            self._writer.finish()
            self._fh.flush()
            os.fsync(self._fh.fileno())
            self._fh.close()
            self.closed = True
            self._write_metadata_yaml(final=True)
        except OSError as exc:
            self._failed = _os_error_text(exc)
            self._abort()
            raise BagError(f"bag {self.path}: closing failed: {self._failed}; the bag is "
                           f"incomplete ({self.message_count} messages written). "
                           f"{_RECOVER_HINT}") from None

    def __enter__(self) -> "BagWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self):
        fh = getattr(self, "_fh", None)
        if fh is not None and not fh.closed:
            try:
                fh.close()
            except OSError:
                pass

    # --------------------------------------------------------------- helpers
    def _check_open(self) -> None:
        if self._failed is not None:
            raise BagError(f"bag {self.path}: writing failed earlier ({self._failed})")
        if self.closed:
            raise BagError(f"bag {self.path}: already closed")

    def _fail(self, exc: OSError):
        self._failed = _os_error_text(exc)
        raise BagError(f"writing bag {self.mcap_path} failed: {self._failed}. The recording "
                       f"stopped after {self.message_count} messages; the bag is incomplete. "
                       f"{_RECOVER_HINT}") from None

    def _guarded(self, fn, *args):
        try:
            fn(*args)
        except OSError as exc:
            self._fail(exc)

    def _abort(self) -> None:
        self.closed = True
        try:
            self._fh.close()
        except OSError:
            pass

    def _bag_info(self, final: bool) -> Dict[str, Any]:
        start = self._t_min or 0
        duration = (self._t_max - self._t_min) if self._t_min is not None else 0
        custom = dict(self.custom_data)
        if not final:
            custom["backlash.status"] = "recording"
        return {
            "version": METADATA_VERSION,
            "storage_identifier": "mcap",
            "duration": {"nanoseconds": duration},
            "starting_time": {"nanoseconds_since_epoch": start},
            "message_count": self.message_count,
            "topics_with_message_count": [
                {"topic_metadata": {"name": t.name, "type": t.type, "serialization_format": "cdr",
                                    "offered_qos_profiles": t.qos,
                                    "type_description_hash": t.hash},
                 "message_count": t.count} for t in self._topics.values()],
            "compression_format": "",
            "compression_mode": "",
            "relative_file_paths": [self.relative_path],
            "files": [{"path": self.relative_path,
                       "starting_time": {"nanoseconds_since_epoch": start},
                       "duration": {"nanoseconds": duration},
                       "message_count": self.message_count}],
            "custom_data": custom or None,
            "ros_distro": ROS_DISTRO,
        }

    def _write_metadata_yaml(self, final: bool) -> None:
        text = _dump({"rosbag2_bagfile_information": self._bag_info(final)})
        tmp = self.metadata_path.with_name("metadata.yaml.tmp")
        with open(tmp, "w", encoding="utf-8") as f:
            f.write(text)
            f.flush()
            if final:
                os.fsync(f.fileno())
        os.replace(tmp, self.metadata_path)


_RECOVER_HINT = ("Recover the complete part with `backlash export BAG --recover --bag NEW_BAG` "
                 "or BagReader(BAG, recover=True).")


# ------------------------------------------------------------------------------------ reader
@dataclass
class TopicInfo:
    name: str
    type: str
    count: int
    qos: List[Dict[str, Any]] = field(default_factory=list)
    type_hash: str = ""
    serialization_format: str = "cdr"


class _Limited:
    """Read-only view of the first ``limit`` bytes of a binary file."""

    def __init__(self, f, limit: int):
        self._f, self._left = f, limit

    def read(self, n: int = -1) -> bytes:
        if n is None or n < 0 or n > self._left:
            n = self._left
        data = self._f.read(n)
        self._left -= len(data)
        return data


class _McapFile:
    """One MCAP file: summary (complete file) or a scan of its complete records (recover)."""

    def __init__(self, path: Path, recover: bool):
        from mcap.exceptions import McapError
        from mcap.reader import SeekingReader

        self.path = path
        self.truncated = False
        self.note = ""
        try:
            self._f = open(path, "rb")
        except OSError as exc:
            raise BagError(f"{path}: cannot open: {_os_error_text(exc)}") from None
        size = os.fstat(self._f.fileno()).st_size
        head = self._f.read(len(MCAP_MAGIC))
        if head != MCAP_MAGIC:
            self._f.close()
            what = "empty file" if size == 0 else "bad magic bytes"
            raise BagError(f"{path}: not an MCAP file ({what}); the file is corrupt or of "
                           f"another format")
        complete = False
        if size >= len(MCAP_MAGIC) * 2 + 29:
            self._f.seek(-len(MCAP_MAGIC), io.SEEK_END)
            complete = self._f.read(len(MCAP_MAGIC)) == MCAP_MAGIC
        self.schemas: Dict[int, Any] = {}
        self.channels: Dict[int, Any] = {}
        self.counts: Dict[int, int] = {}
        self.start = self.end = None
        self.metadata: Dict[str, Dict[str, str]] = {}
        if complete:
            try:
                self._check_summary_crc(size)
                self._f.seek(0)
                self._reader = SeekingReader(self._f, validate_crcs=True)
                summary = self._reader.get_summary()
                if summary is None or summary.statistics is None:
                    raise BagError(f"{path}: MCAP file without summary statistics "
                                   f"(not written by rosbag2 or backlash)")
                self.schemas = dict(summary.schemas)
                self.channels = dict(summary.channels)
                st = summary.statistics
                self.counts = {cid: st.channel_message_counts.get(cid, 0) for cid in self.channels}
                if st.message_count:
                    self.start, self.end = st.message_start_time, st.message_end_time
                self._summary_ok = True
                return
            except BagError:
                self._f.close()
                raise
            except (McapError, ValueError, KeyError, struct.error, EOFError, OSError) as exc:
                if not recover:
                    self._f.close()
                    raise BagError(f"{path}: corrupt MCAP summary/footer ({exc}). "
                                   f"{_RECOVER_HINT}") from None
        if not recover:
            self._f.close()
            raise BagError(f"{path}: truncated MCAP file (no footer/summary): the recording was "
                           f"interrupted (process killed or disk full). {_RECOVER_HINT}")
        self._summary_ok = False
        self.truncated = True
        self._scan(size)

    def _check_summary_crc(self, size: int) -> None:
        """Footer (29 bytes before the closing magic) and the CRC of the summary section."""
        import zlib
        from mcap.exceptions import McapError

        f = self._f
        f.seek(size - len(MCAP_MAGIC) - 29)
        footer = f.read(29)
        opcode, length, summary_start, _offsets, crc = struct.unpack("<BQQQI", footer)
        if opcode != 0x02 or length != 20:
            raise McapError("no footer record before the closing magic")
        if summary_start == 0 or crc == 0:
            return
        if not len(MCAP_MAGIC) <= summary_start <= size - len(MCAP_MAGIC) - 29:
            raise McapError(f"footer points to a summary at offset {summary_start}, outside the file")
        f.seek(summary_start)
        value = 0
        left = size - len(MCAP_MAGIC) - 29 - summary_start
        while left > 0:
            block = f.read(min(left, 1 << 20))
            if not block:
                break
            value = zlib.crc32(block, value)
            left -= len(block)
        value = zlib.crc32(footer[:25], value)
        if value != crc:
            raise McapError(f"summary CRC mismatch (expected {crc}, computed {value})")

    # ---------- recover: scan complete records, validating chunk CRCs
    def _scan(self, size: int) -> None:
        f = self._f
        pos = len(MCAP_MAGIC)
        while pos + 9 <= size:
            f.seek(pos)
            hdr = f.read(9)
            opcode, length = struct.unpack("<BQ", hdr)
            if opcode == 0 or pos + 9 + length > size:
                break
            pos += 9 + length
            if opcode == 0x02:  # Footer
                break
        self.valid_bytes = pos
        count = 0
        problem = ""
        try:
            for kind, _rec in self._records():
                if kind == "message":
                    count += 1
        except BagError as exc:
            problem = f"; reading stopped at a {exc}"
        self.recovered = count
        self.note = (f"{self.path}: truncated file (interrupted recording): recovered {count} "
                     f"complete messages from {self.valid_bytes} of {size} bytes{problem}; "
                     f"messages of the last unfinished chunk (at most the last ~0.5-1 s) are lost")

    def _records(self) -> Iterator[Tuple[str, Any]]:
        """File-order records of the readable prefix; updates schemas/channels/counts."""
        from mcap.exceptions import McapError, EndOfFile
        from mcap.records import Channel, Message, Metadata, Schema
        from mcap.stream_reader import StreamReader

        self._f.seek(0)
        reader = StreamReader(_Limited(self._f, self.valid_bytes), validate_crcs=True)
        counts: Dict[int, int] = {}
        self.counts = counts
        it = reader.records
        while True:
            try:
                rec = next(it)
            except StopIteration:
                break
            except EndOfFile:
                break
            except (McapError, ValueError, struct.error) as exc:
                raise BagError(f"corrupt record after {sum(counts.values())} messages: "
                               f"{exc}") from None
            if isinstance(rec, Schema):
                self.schemas[rec.id] = rec
            elif isinstance(rec, Channel):
                self.channels[rec.id] = rec
                counts.setdefault(rec.id, 0)
            elif isinstance(rec, Metadata):
                self.metadata[rec.name] = dict(rec.metadata)
            elif isinstance(rec, Message):
                if rec.channel_id not in self.channels:
                    raise BagError(f"message on unknown channel {rec.channel_id}")
                counts[rec.channel_id] = counts.get(rec.channel_id, 0) + 1
                if self.start is None or rec.log_time < self.start:
                    self.start = rec.log_time
                if self.end is None or rec.log_time > self.end:
                    self.end = rec.log_time
                yield "message", rec

    def messages(self, channel_ids: Optional[set]) -> Iterator[Tuple[Any, Any]]:
        """(channel, message) in log-time order (recovered files: file order)."""
        from mcap.exceptions import McapError

        if self._summary_ok:
            topics = None if channel_ids is None else \
                [self.channels[c].topic for c in channel_ids]
            try:
                for _schema, channel, message in self._reader.iter_messages(
                        topics=topics, log_time_order=True):
                    yield channel, message
            except (McapError, ValueError, KeyError, struct.error, EOFError) as exc:
                raise BagError(f"{self.path}: corrupt MCAP data ({type(exc).__name__}: {exc}). "
                               f"{_RECOVER_HINT}") from None
            return
        try:
            for _, rec in self._records():
                if channel_ids is None or rec.channel_id in channel_ids:
                    yield self.channels[rec.channel_id], rec
        except BagError as exc:
            raise BagError(f"{self.path}: {exc}") from None

    def rosbag2_metadata(self) -> Optional[Dict[str, str]]:
        if not self._summary_ok:
            return self.metadata.get("rosbag2")
        try:
            for m in self._reader.iter_metadata():
                if m.name == "rosbag2":
                    return dict(m.metadata)
        except Exception as exc:  # noqa: BLE001 - any parse failure is a corrupt file
            raise BagError(f"{self.path}: corrupt metadata records: {exc}") from None
        return None

    def close(self) -> None:
        try:
            self._f.close()
        except OSError:
            pass


class BagReader:
    """Read a bag folder (metadata.yaml + .mcap files) or a bare ``.mcap``.

    ``topics``: ``{name: TopicInfo}``; ``messages(topics=None, raw=False)`` iterates
    ``(topic, log_time_ns, msg)`` in log-time order (``raw``: CDR bytes instead of messages).
    ``recover=True`` reads a truncated file (interrupted recording) as far as it is complete;
    ``truncated`` and ``recovery_note`` then say what was found.
    """

    def __init__(self, path, recover: bool = False):
        p = Path(path)
        self.path = p
        self.metadata_yaml: Optional[Dict[str, Any]] = None
        if not p.exists():
            raise BagError(f"{p}: no such bag (neither a bag folder nor an .mcap file)")
        if p.is_dir():
            files = self._files_of_folder(p)
        else:
            files = [p]
        self._files: List[_McapFile] = []
        try:
            for f in files:
                self._files.append(_McapFile(f, recover))
        except BagError:
            self.close()
            raise
        self.truncated = any(f.truncated for f in self._files)
        self.recovery_note = "; ".join(f.note for f in self._files if f.truncated)
        meta_topics = {}
        if self.metadata_yaml:
            for entry in self.metadata_yaml.get("topics_with_message_count") or []:
                tm = entry.get("topic_metadata") or {}
                if "name" in tm:
                    meta_topics[tm["name"]] = tm
        self.topics: Dict[str, TopicInfo] = {}
        for f in self._files:
            for cid, ch in f.channels.items():
                schema = f.schemas.get(ch.schema_id)
                if schema is None:
                    self.close()
                    raise BagError(f"{f.path}: channel {ch.topic} has no schema")
                info = self.topics.get(ch.topic)
                if info is None:
                    qos_text = ch.metadata.get("offered_qos_profiles")
                    if qos_text is None and ch.topic in meta_topics:
                        qos_text = meta_topics[ch.topic].get("offered_qos_profiles") or []
                    try:
                        profiles = qos_dicts(qos_text) if qos_text else []
                    except BagError as exc:
                        self.close()
                        raise BagError(f"{f.path}: channel {ch.topic}: {exc}") from None
                    info = self.topics[ch.topic] = TopicInfo(
                        name=ch.topic, type=schema.name, count=0, qos=profiles,
                        type_hash=ch.metadata.get("topic_type_hash", ""),
                        serialization_format=ch.message_encoding)
                info.count += f.counts.get(cid, 0)
        starts = [f.start for f in self._files if f.start is not None]
        ends = [f.end for f in self._files if f.end is not None]
        self.start_time_ns = min(starts) if starts else 0
        self.end_time_ns = max(ends) if ends else 0
        self._classes: Dict[str, type] = {}

    def _files_of_folder(self, p: Path) -> List[Path]:
        meta = p / "metadata.yaml"
        if meta.exists():
            try:
                doc = yaml.safe_load(meta.read_text(encoding="utf-8"))
                info = doc["rosbag2_bagfile_information"]
                storage = info.get("storage_identifier", "mcap")
                rel = list(info["relative_file_paths"])
            except (OSError, yaml.YAMLError, TypeError, KeyError) as exc:
                raise BagError(f"{meta}: not a valid rosbag2 metadata file "
                               f"({type(exc).__name__}: {exc})") from None
            if storage != "mcap":
                raise BagError(f"{p}: storage {storage!r} is not supported (only MCAP bags)")
            self.metadata_yaml = info
            files = []
            for r in rel:
                fp = p / r
                if not fp.exists():
                    raise BagError(f"{p}: metadata.yaml lists {r}, which is missing")
                files.append(fp)
            if not files:
                raise BagError(f"{p}: metadata.yaml lists no files")
            return files
        files = sorted(p.glob("*.mcap"))
        if not files:
            raise BagError(f"{p}: not a bag folder (no metadata.yaml and no .mcap file)")
        return files

    # ------------------------------------------------------------------ info
    @property
    def message_count(self) -> int:
        return sum(t.count for t in self.topics.values())

    @property
    def duration_ns(self) -> int:
        return max(0, self.end_time_ns - self.start_time_ns)

    def rosbag2_metadata(self) -> Optional[Dict[str, Any]]:
        """The ``rosbag2`` MCAP metadata record's serialized_metadata, parsed (first file)."""
        rec = self._files[0].rosbag2_metadata() if self._files else None
        if not rec or "serialized_metadata" not in rec:
            return None
        try:
            return yaml.safe_load(rec["serialized_metadata"])
        except yaml.YAMLError as exc:
            raise BagError(f"{self._files[0].path}: rosbag2 metadata record is not YAML: "
                           f"{exc}") from None

    def describe(self) -> str:
        lines = [f"bag:        {self.path}",
                 f"messages:   {self.message_count}",
                 f"start:      {self.start_time_ns / 1e9:.9f} s",
                 f"duration:   {self.duration_ns / 1e9:.6f} s"]
        if self.truncated:
            lines.append(f"TRUNCATED:  {self.recovery_note}")
        width = max((len(t) for t in self.topics), default=5)
        for t in sorted(self.topics.values(), key=lambda t: t.name):
            lines.append(f"  {t.name:<{width}}  {t.type:<38} {t.count:>9}")
        return "\n".join(lines)

    # -------------------------------------------------------------- messages
    def messages(self, topics: Optional[Iterable[str]] = None,
                 raw: bool = False) -> Iterator[Tuple[str, int, Any]]:
        """Yield ``(topic, log_time_ns, msg)``; ``raw``: CDR bytes instead of messages."""
        wanted = None if topics is None else set(topics)
        if wanted is not None:
            unknown = wanted - set(self.topics)
            if unknown:
                raise BagError(f"{self.path}: no topic(s) {', '.join(sorted(unknown))} in the bag "
                               f"(it has {', '.join(sorted(self.topics)) or 'none'})")
        deserialize = None
        if not raw:
            from rclpy.serialization import deserialize_message as deserialize
        for f in self._files:
            ids = None if wanted is None else \
                {cid for cid, ch in f.channels.items() if ch.topic in wanted}
            if ids is not None and not ids:
                continue
            for channel, message in f.messages(ids):
                if raw:
                    yield channel.topic, message.log_time, message.data
                    continue
                cls = self._classes.get(channel.topic)
                if cls is None:
                    cls = self._classes[channel.topic] = message_class(
                        self.topics[channel.topic].type)
                try:
                    msg = deserialize(message.data, cls)
                except Exception as exc:  # noqa: BLE001 - rclpy raises plain exceptions
                    raise BagError(f"{f.path}: message on {channel.topic} at "
                                   f"{message.log_time} ns cannot be decoded as "
                                   f"{self.topics[channel.topic].type}: {exc}") from None
                yield channel.topic, message.log_time, msg

    def __iter__(self):
        return self.messages()

    def close(self) -> None:
        for f in getattr(self, "_files", []):
            f.close()

    def __enter__(self) -> "BagReader":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def recover_bag(src, dst, progress=None) -> Tuple[int, str]:
    """Copy every readable message of bag ``src`` (complete or truncated) into a new complete bag
    ``dst``. Returns (messages written, the reader's note)."""
    with BagReader(src, recover=True) as reader:
        with BagWriter(dst, custom_data={"backlash.recovered_from": str(src)}) as writer:
            for t in reader.topics.values():
                writer.add_topic(t.name, t.type, t.qos or None)
            n = 0
            for topic, log_time, data in reader.messages(raw=True):
                writer.write(topic, data, log_time)
                n += 1
                if progress is not None and n % 100_000 == 0:
                    progress(n, reader.message_count)
        return n, reader.recovery_note or f"{src}: complete bag, {n} messages copied"
