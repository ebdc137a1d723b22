"""JSON payloads to columns: one batch decode per topic, validated against the topic's schema.

`decode(topic, datas)` returns the topic's columns (key -> list of values, in the
order `pandas.DataFrame.from_records` would give them; NaN where a message lacks
the key) and the indexes of the messages kept. The fast path decodes the whole
batch with msgspec into typed structs built from the topic's JSON Schema (the
same rules as `valid`; msgspec refuses a number out of range, so none is infinite);
anything it does not accept (bad JSON, a wrong type, a key the schema does not
name, a number out of range) sends the batch down the
exact path: `json.loads` per batch, else per message, and `valid` per message.
A message that does not decode or does not fit is left out, never a NaN row.
"""

from __future__ import annotations

import functools
import json
import math
from typing import Any

import msgspec

from recorder import contract

_TYPES: dict[str, tuple[type, ...]] = {
    "integer": (int,),
    "number": (int, float),
    "string": (str,),
    "boolean": (bool,),
    "array": (list,),
    "object": (dict,),
}
_ANNOTATION: dict[str, Any] = {
    "integer": int,
    "number": int | float,
    "string": str,
    "boolean": bool,
    "array": list,
    "object": dict,
}

# Keys a message must have to be a row. The other schema-required keys are type-checked
# when present but not demanded, so files written before a field was added still load.
MUST = {
    contract.TELEMETRY.name: ("t_robot_ms", "pitch_deg", "pwm_left", "pwm_right"),
    contract.TRIAL_EVENT.name: ("kind",),
}
NAN = math.nan  # the one NaN object standing for a missing key
Columns = dict[str, list[Any]]


@functools.cache
def fields(topic: str) -> tuple[tuple[str, ...], tuple[tuple[str, tuple[type, ...], bool], ...]]:
    """The keys a message must have, and (key, types, required) for every typed property."""
    t = contract.JSON_TOPICS.get(topic)
    if t is None:
        return (), ()
    req = tuple(t.schema.get("required", ()))
    props = t.schema.get("properties", {})
    typed = tuple(
        (k, _TYPES[v["type"]], k in req) for k, v in props.items() if v.get("type") in _TYPES
    )
    return MUST.get(topic, ()), typed


def _no_constant(name: str) -> Any:
    raise ValueError(f"{name} is not a number")


def valid(topic: str, m: Any) -> bool:
    """A decoded message fits its schema: an object with the keys it must have (or, for
    other topics, at least one known key), every typed field present of its type (an
    integer is not a bool or a float; null only where optional), every number finite."""
    if not isinstance(m, dict):
        return False
    must, typed = fields(topic)
    if any(k not in m for k in must) or (typed and not any(k in m for k, _t, _r in typed)):
        return False
    for k, types, required in typed:
        if k not in m:
            continue
        v = m[k]
        if v is None and not required:
            continue
        if isinstance(v, bool) and bool not in types:
            return False
        if not isinstance(v, types):
            return False
        if isinstance(v, float) and not math.isfinite(v):
            return False
    return True


@functools.cache
def _decoder(topic: str) -> tuple[msgspec.json.Decoder[Any], tuple[str, ...]] | None:
    """A batch decoder into structs that accept exactly what `valid` accepts (and no key
    the schema does not name); None for a topic without a schema."""
    t = contract.JSON_TOPICS.get(topic)
    if t is None:
        return None
    must, _typed = fields(topic)
    req = set(t.schema.get("required", ()))
    spec: list[Any] = []
    for k, v in t.schema.get("properties", {}).items():
        ann: Any = _ANNOTATION.get(v.get("type"), Any)
        if ann is not Any and k not in req:
            ann = ann | None
        if k in must:
            spec.append((k, ann))
        else:
            spec.append((k, ann if ann is Any else ann | msgspec.UnsetType, msgspec.UNSET))
    spec.sort(key=lambda f: len(f) == 3)  # fields without a default first
    struct = msgspec.defstruct(
        "Row_" + t.schema_name.replace(".", "_"), spec, forbid_unknown_fields=True, gc=False
    )
    rows: Any = list[struct]  # type: ignore[valid-type]
    return msgspec.json.Decoder(rows), tuple(f[0] for f in spec)


def decode(topic: str, datas: list[bytes]) -> tuple[Columns, list[int]]:
    """The columns of the messages that decode and fit the schema, and their indexes."""
    fast = _fast(topic, datas)
    if fast is not None:
        return fast, list(range(len(datas)))
    msgs, keep = _exact(topic, datas)
    return _records_to_columns(msgs), keep


def _fast(topic: str, datas: list[bytes]) -> Columns | None:
    dec = _decoder(topic)
    if dec is None or not datas:
        return None
    decoder, names = dec
    try:
        rows = decoder.decode(b"[" + b",".join(datas) + b"]")
    except msgspec.DecodeError:  # ValidationError included
        return None
    if len(rows) != len(datas):  # a payload holding a comma-joined pair, say
        return None
    tuples = map(msgspec.structs.astuple, rows)
    cols = dict(zip(names, map(list, zip(*tuples, strict=True)), strict=True))
    must, typed = fields(topic)
    unset = msgspec.UNSET
    n = len(rows)
    missing = {k: col.count(unset) for k, col in cols.items()}  # messages without the key
    present = {k: m < n for k, m in missing.items()}
    tk = [k for k, _t, _r in typed]
    maybe_bare = tk and not set(tk) & set(must) and all(missing[k] for k in tk)
    rows_t = zip(*(cols[k] for k in tk), strict=True)
    if maybe_bare and any(all(v is unset for v in r) for r in rows_t):
        return None  # a message with no typed key: the exact path leaves it out
    order = _key_order(datas, cols, present)
    out: Columns = {}
    for k in order:
        col = cols[k]
        out[k] = [NAN if v is unset else v for v in col] if missing[k] else col
    return out


def _key_order(datas: list[bytes], cols: Columns, present: dict[str, bool]) -> list[str]:
    """The keys in the order of their first appearance, message by message (as
    `DataFrame.from_records` orders its columns)."""
    unset = msgspec.UNSET
    order = [k for k in msgspec.json.decode(datas[0]) if present.get(k)]
    missing = {k for k, p in present.items() if p} - set(order)
    while missing:
        i = min(next(j for j, v in enumerate(cols[k]) if v is not unset) for k in missing)
        new = [k for k in msgspec.json.decode(datas[i]) if k in missing]
        order += new
        missing -= set(new)
    return order


def _exact(topic: str, datas: list[bytes]) -> tuple[list[dict[str, Any]], list[int]]:
    """The messages that decode and fit, and the indexes of those kept (json.loads).

    Bad JSON, `NaN`/`Infinity` (not JSON), numbers that overflow to infinity,
    non-objects and wrong types are left out, never turned into empty or NaN rows."""
    try:
        msgs = json.loads(b"[" + b",".join(datas) + b"]", parse_constant=_no_constant)
        if len(msgs) != len(datas):  # a payload holding a comma-joined pair, say
            raise ValueError("not one value per message")
    except ValueError:
        msgs = []
        for d in datas:
            try:
                msgs.append(json.loads(d, parse_constant=_no_constant))
            except ValueError:
                msgs.append(None)
    keep = [i for i, m in enumerate(msgs) if valid(topic, m)]
    return [msgs[i] for i in keep], keep


def _records_to_columns(msgs: list[dict[str, Any]]) -> Columns:
    """Columns as `DataFrame.from_records(msgs)` has them (NaN where a key is missing)."""
    order: dict[str, None] = {}
    for m in msgs:
        order.update(dict.fromkeys(m))
    return {k: [m.get(k, NAN) for m in msgs] for k in order}
