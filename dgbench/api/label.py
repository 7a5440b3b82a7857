"""A stable, filesystem-safe label for an agent and its parameters: the results file's name.

Scheme: the agent name, then ``_key=value`` for each parameter in sorted key order, e.g.
``fixed_look_ahead=2_time_budget=1``; no parameters gives the bare name. Values are
normalised so that the same agent gets the same label however it was spelled: numbers
(given as numbers or as text) are written in Python's shortest round-trip form without a
trailing ``.0`` (``2``, ``2.0`` and ``"2.0"`` give ``2``; ``0.82`` stays ``0.82``), booleans
as ``true``/``false``. Every character outside ``A-Z a-z 0-9 _ . - ~`` in names, keys and
text values is percent-encoded (``/`` -> ``%2F``, ``=`` -> ``%3D``), so the only ``=`` are
separators and two different parameter sets never share a label. A label longer than
`MAX_LABEL` characters is cut and ends in ``~`` and 12 hex digits of its SHA-256, keeping it
unique and within every filesystem's name limit.
"""

from __future__ import annotations

import hashlib
import math
import re
from collections.abc import Mapping
from urllib.parse import quote

MAX_LABEL = 160
_INT = re.compile(r"[+-]?\d+")


def _value_text(value: object) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        text = value.strip()
        if text.lower() in ("true", "false"):
            return text.lower()
        if _INT.fullmatch(text):
            return str(int(text))
        try:
            value = float(text)
        except ValueError:
            return text
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float) or hasattr(value, "__float__"):
        f = float(value)
        if math.isfinite(f) and f.is_integer() and abs(f) < 2**53:
            return str(int(f))
        return repr(f)
    return str(value)


def _safe(text: str) -> str:
    return quote(text, safe="")


def agent_label(name: str, params: Mapping[str, object] | None = None) -> str:
    """The label of agent ``name`` with ``params`` (text from ``--param`` or typed values)."""
    parts = [_safe(name)] + [f"{_safe(k)}={_safe(_value_text(v))}" for k, v in sorted((params or {}).items())]
    label = "_".join(parts)
    if len(label) > MAX_LABEL:
        digest = hashlib.sha256(label.encode()).hexdigest()[:12]
        label = f"{label[: MAX_LABEL - 13]}~{digest}"
    return label
