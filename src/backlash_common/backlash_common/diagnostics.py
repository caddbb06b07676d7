"""``diagnostic_msgs`` helpers: one status per node, values as strings."""
from __future__ import annotations

import json
from typing import Iterable

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

from . import topics as T

def diag_status(name: str, hardware_id: str, values: dict, level=DiagnosticStatus.OK,
                message: str = "") -> DiagnosticStatus:
    st = DiagnosticStatus()
    st.level = level
    st.name = name
    st.hardware_id = hardware_id
    st.message = message
    st.values = [KeyValue(key=str(k), value=_fmt(v)) for k, v in values.items()]
    return st


def diag_array(stamp_ns: int, statuses: Iterable[DiagnosticStatus]) -> DiagnosticArray:
    m = DiagnosticArray()
    m.header.stamp = T.stamp(max(0, int(stamp_ns)))
    m.status = list(statuses)
    return m


def _fmt(v) -> str:
    if isinstance(v, float):
        return repr(v)
    if isinstance(v, (list, tuple, dict)):
        return json.dumps(v)            # (backlash analyze decodes the values as JSON)
    return str(v)


def flatten(prefix: str, d: dict) -> dict:
    return {f"{prefix}{k}": v for k, v in d.items()}
