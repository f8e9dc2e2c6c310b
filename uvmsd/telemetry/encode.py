"""The fast-tick record dtype and its JSON form (payload of ``state``, schema ``uvms.State``).

JSON has no NaN or infinity (browsers' ``JSON.parse`` rejects them), so every non-finite number
is written as ``null``.
"""

from __future__ import annotations

import dataclasses
import json
import math
from typing import Any

import numpy as np

_SQUARE = ("R_e", "R_d")  # stored as 9 numbers (rows), sent as 3x3


def state_dtype(n: int) -> np.dtype:
    """The numpy structured dtype of one fast-tick record for an arm of ``n`` joints.

    Fields (NED inertial frame, body FRD, SI units, radians; docs/conventions.md): ``t`` loop
    time (s), ``mode`` (the daemon's code), ``flags`` (bit field), ``eta`` (6, m and rad),
    ``nu`` (6, m/s and rad/s), ``q`` (n, rad), ``qdot`` (n, rad/s), ``tau_m`` (n, N m),
    ``tau_v`` (6, N and N m), ``p_e`` (3, m), ``R_e`` (9, rows of NED <- tool), ``p_d`` (3, m),
    ``R_d`` (9), ``ee_error`` (m), ``u_slow`` (n, rad/s^2, Eq. 64), ``wake_us`` (wake-up
    lateness, us), ``compute_us`` (tick compute time, us).
    """
    if n < 1:
        raise ValueError(f"n must be >= 1, got {n}")
    return np.dtype(
        [
            ("t", "f8"),
            ("mode", "i4"),
            ("flags", "u4"),
            ("eta", "f8", (6,)),
            ("nu", "f8", (6,)),
            ("q", "f8", (n,)),
            ("qdot", "f8", (n,)),
            ("tau_m", "f8", (n,)),
            ("tau_v", "f8", (6,)),
            ("p_e", "f8", (3,)),
            ("R_e", "f8", (9,)),
            ("p_d", "f8", (3,)),
            ("R_d", "f8", (9,)),
            ("ee_error", "f8"),
            ("u_slow", "f8", (n,)),
            ("wake_us", "f8"),
            ("compute_us", "f8"),
        ]
    )


def state_dicts(seq: int, block: np.ndarray) -> list[dict[str, Any]]:
    """The ``uvms.State`` objects of consecutive records ``block`` numbered from ``seq``."""
    k = len(block)
    columns: dict[str, list[Any]] = {"seq": list(range(seq, seq + k))}
    finite = True
    for name in block.dtype.names or ():
        col = block[name]
        if col.dtype.kind == "f":
            finite = finite and bool(np.isfinite(col).all())
        if name in _SQUARE:
            col = col.reshape(k, 3, 3)
        columns[name] = col.tolist()
    names = list(columns)
    rows = [dict(zip(names, values, strict=True)) for values in zip(*columns.values(), strict=True)]
    return rows if finite else [json_finite(row) for row in rows]


def json_finite(value: Any) -> Any:
    """``value`` with every non-finite float replaced by None (JSON null)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: json_finite(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_finite(v) for v in value]
    return value


def _default(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: getattr(value, f.name) for f in dataclasses.fields(value)}
    if isinstance(value, (set, frozenset, tuple)):
        return list(value)
    return str(value)


def dumps(obj: Any) -> bytes:
    """Strict JSON (UTF-8): numpy values and dataclasses converted, non-finite numbers null."""
    try:
        return json.dumps(obj, default=_default, allow_nan=False, separators=(",", ":")).encode()
    except ValueError:  # a NaN or infinity somewhere
        plain = json.loads(json.dumps(obj, default=_default))
        return json.dumps(json_finite(plain), separators=(",", ":")).encode()


ELLIPSIS = "..."


def _clip(text: str, budget: int) -> str:
    """The longest prefix of ``text`` (plus ``ELLIPSIS``) whose JSON form fits ``budget`` bytes."""
    if len(json.dumps(text)) <= budget:
        return text
    if budget < len(json.dumps(ELLIPSIS)):
        return ""
    lo, hi = 0, min(len(text), budget)
    while lo < hi:  # escapes make the JSON longer than the text: search the cut
        mid = (lo + hi + 1) // 2
        if len(json.dumps(text[:mid] + ELLIPSIS)) <= budget:
            lo = mid
        else:
            hi = mid - 1
    return text[:lo] + ELLIPSIS


def capped(obj: dict[str, Any], cap: int, keep: tuple[str, ...] = ()) -> bytes:
    """``dumps(obj)`` in at most ``cap`` bytes: the longest fields cut to strings.

    Fields in ``keep`` stay whole; the others share what is left, the shortest first: one that
    fits its share stays as it is, a longer one becomes a prefix of its JSON text (a string
    ending in ``...``); ``"truncated": true`` is added. When even their names do not fit, only
    the kept fields remain. Raises ValueError when the kept fields alone do not fit.
    """
    data = dumps(obj)
    if len(data) <= cap:
        return data
    texts = {
        k: v if isinstance(v, str) else dumps(v).decode()
        for k, v in obj.items()
        if k not in keep
    }
    out: dict[str, Any] = {k: obj[k] for k in obj if k in keep}
    out.update({k: "" for k in texts})
    out["truncated"] = True
    room = cap - len(dumps(out))
    if room < 0:  # too many fields even when empty: keep what must stay
        out = {k: obj[k] for k in obj if k in keep}
        out["truncated"] = True
        data = dumps(out)
        if len(data) > cap:
            raise ValueError(f"the kept fields alone take more than {cap} bytes")
        return data
    order = sorted(texts, key=lambda k: len(texts[k]))
    for i, k in enumerate(order):
        share = room // (len(order) - i) + 2  # + 2: the quotes of "" are already counted
        whole = dumps(obj[k])
        out[k] = obj[k] if len(whole) <= share else _clip(texts[k], share)
        room -= len(dumps(out[k])) - 2
    return dumps(out)
