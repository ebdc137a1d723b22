"""The trials list as JSON (`/api/trials`, docs/web.md), fast on 10,000 rows.

Each cached report entry is already JSON text (the SQLite cache stores it so):
it is spliced into the answer as it is, not decoded and encoded again.
"""

from __future__ import annotations

import json
from typing import Any

from web.rows import Row
from web.views import duplicate_note


def _row_head(r: Row) -> dict[str, Any]:
    return {
        "file": r.rel,
        "status": r.status,
        "error": r.error,
        "size": r.size,
        "trial_id": r.trial_id,
        "duplicates": list(r.duplicates),
        "note": duplicate_note(r),
        "live": r.live,
        "analysed": r.analysed,
        "metadata": r.meta if not r.analysed else None,
    }


def row_json(r: Row) -> dict[str, Any]:
    """A row of `/api/trials` (docs/web.md): the file, its state, and its report entry."""
    return {**_row_head(r), "trial": r.entry}


def trials_json(rows: list[Row]) -> dict[str, Any]:
    return {"trials": [row_json(r) for r in rows], "count": len(rows)}


_dumps = json.JSONEncoder(ensure_ascii=False, allow_nan=False, separators=(",", ":")).encode
_str = json.encoder.encode_basestring  # a str as JSON (C), non-ASCII kept as it is


def _opt(v: str | None) -> str:
    return "null" if v is None else _str(v)


def row_json_text(r: Row) -> str:
    """`row_json(r)` as JSON text; the report entry spliced in as cached, not re-encoded.

    Written out field by field (the order of `_row_head`): 10,000 rows in tens of ms.
    """
    dup = "[" + ",".join(map(_str, r.duplicates)) + "]"
    meta = "null" if r.analysed or r.meta is None else _dumps(r.meta)
    entry = r.entry_json if r.entry_json is not None else _dumps(r.entry)
    return (
        f'{{"file":{_str(r.rel)},"status":"{r.status}","error":{_opt(r.error)},'
        f'"size":{r.size},"trial_id":{_opt(r.trial_id)},"duplicates":{dup},'
        f'"note":{_opt(duplicate_note(r))},"live":{"true" if r.live else "false"},'
        f'"analysed":{"true" if r.analysed else "false"},"metadata":{meta},"trial":{entry}}}'
    )


def trials_json_bytes(rows: list[Row]) -> bytes:
    """`trials_json(rows)` as UTF-8 JSON, built without re-encoding the cached entries."""
    body = ",".join([row_json_text(r) for r in rows])
    return f'{{"trials":[{body}],"count":{len(rows)}}}'.encode()
