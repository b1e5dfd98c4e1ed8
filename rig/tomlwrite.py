"""A small TOML writer for config snapshots (tomllib reads TOML but cannot write it).

Handles what `RigConfig.to_toml_dict()` holds: tables of str, int, float, bool, lists and nested
tables. `None` has no TOML form: such keys are written as a comment so the snapshot still shows them.
"""

from __future__ import annotations

import json
import math
from typing import Any


def value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)  # a JSON string is a valid TOML basic string
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{json.dumps(str(k))} = {value(x)}" for k, x in v.items() if x is not None) + "}"
    raise TypeError(f"cannot write {type(v).__name__} as TOML")


def dumps(tables: dict[str, dict[str, Any]]) -> str:
    lines: list[str] = []
    for name, table in tables.items():
        lines.append(f"[{name}]")
        for key, v in table.items():
            lines.append(f"# {key} is not set" if v is None else f"{key} = {value(v)}")
        lines.append("")
    return "\n".join(lines)
