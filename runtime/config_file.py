"""Changing keys of the runtime's TOML in place: the rest of the file, comments too, is kept.

Only ``key = value`` lines of one table are replaced (or added at the end of the table, which is
added when missing); the result is parsed again and must give back the values written, so a file
this cannot edit safely is refused, never garbled. The write is atomic and keeps the file's mode.
"""

from __future__ import annotations

import os
import re
import tomllib
from pathlib import Path

from gridcourier.errors import ConfigError
from gridcourier.fileio import atomic_write_text

_TABLE = re.compile(r"^\s*\[([^\[\]]+)\]\s*(#.*)?$")


def _format(value: float | int | str | bool) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return repr(float(value)) if isinstance(value, float) else str(value)
    return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'


def set_keys(text: str, table: str, values: dict[str, float | int | str | bool]) -> str:
    """``text`` with ``[table]``'s keys set to ``values``."""
    lines = text.splitlines()
    headers = [(i, m.group(1).strip()) for i, line in enumerate(lines) if (m := _TABLE.match(line))]
    start = next((i for i, name in headers if name == table), None)
    if start is None:
        lines += ["", f"[{table}]"]
        start = len(lines) - 1
    end = next((i for i in range(start + 1, len(lines)) if _TABLE.match(lines[i])), len(lines))
    pending = dict(values)
    for i in range(start + 1, end):
        m = re.match(r"^(\s*)([A-Za-z0-9_]+)(\s*=\s*)([^#]*?)(\s*#.*)?$", lines[i])
        if m and m.group(2) in pending:
            value = _format(pending.pop(m.group(2)))
            lines[i] = f"{m.group(1)}{m.group(2)}{m.group(3)}{value}{m.group(5) or ''}"
    last = end
    while last > start + 1 and not lines[last - 1].strip():
        last -= 1
    lines[last:last] = [f"{key} = {_format(value)}" for key, value in pending.items()]
    out = "\n".join(lines) + "\n"
    try:
        parsed = tomllib.loads(out)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"could not set [{table}] keys in the configuration safely: {exc}") from None
    got = parsed.get(table, {})
    for key, wanted in values.items():
        if got.get(key) != wanted:
            raise ConfigError(f"could not set [{table}] {key} in the configuration safely")
    return out


def write_keys(path: str | os.PathLike[str], table: str, values: dict[str, float | int | str | bool]) -> None:
    """Set ``[table]``'s keys in the TOML file ``path`` (created if missing), atomically."""
    p = Path(path)
    text = p.read_text(encoding="utf-8") if p.exists() else ""
    atomic_write_text(p, set_keys(text, table, values))
