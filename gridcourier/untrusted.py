"""The one bounded loader for bytes from outside: the network, a file, a broker (stdlib only).

Every parser of the project reads JSON and TOML through here. Checks run cheap ones first::

    size <= max_bytes --> strict UTF-8 --> JSON syntax, with on the way:
        integers of at most MAX_INT_DIGITS digits, finite floats only (no NaN, Infinity, 1e999),
        no duplicate keys, nesting the C scanner can take (RecursionError is caught)
    --> nesting depth <= max_depth (walked without recursion)

Only the caller's error type leaves it (a subclass of :class:`GridcourierError`), with a one-line
message that names ``what`` was read and never repeats more than a few characters of the input.

Why the standard library's scanner with hooks, not a typed decoder such as msgspec: the robot's
base install stays pure Python (one wheel for every Pi), every parser already validates types
field by field, and what made hostile plans dangerous was where the work ran, not how fast it
decoded: plans are parsed in a process of their own (:mod:`gridcourier.runtime.link.intake`).
"""

from __future__ import annotations

import json
import math
import os
import stat
import tomllib
from collections.abc import Hashable, Iterable, Sequence
from pathlib import Path
from typing import Any, TypeVar

from gridcourier.errors import GridcourierError, PlanError

#: Most digits an integer may have: far beyond any count, cell or time the project sends.
MAX_INT_DIGITS = 18

#: Default nesting depth; the deepest real document (a plan's course obstacles) needs 4.
MAX_DEPTH = 16


T = TypeVar("T", bound=Hashable)


class _Refused(ValueError):
    """Raised inside the JSON hooks; turned into the caller's error."""


def _int(text: str) -> int:
    if len(text.lstrip("-")) > MAX_INT_DIGITS:
        raise _Refused(f"an integer of {len(text)} digits (the most is {MAX_INT_DIGITS})")
    return int(text)


def _float(text: str) -> float:
    value = float(text)
    if not math.isfinite(value):
        raise _Refused(f"a number out of range ({text[:20]})")
    return value


def _constant(name: str) -> float:
    raise _Refused(f"{name} (not a JSON number)")


def first_repeated(items: Iterable[T]) -> T | None:
    """The first item that stands twice in ``items``, None when every item is unique."""
    seen: set[T] = set()
    for item in items:
        if item in seen:
            return item
        seen.add(item)
    return None


def _pairs(pairs: Sequence[tuple[str, Any]]) -> dict[str, Any]:
    out = dict(pairs)
    if len(out) != len(pairs):
        duplicate = first_repeated(k for k, _ in pairs)
        raise _Refused(f"duplicate key {str(duplicate)[:40]!r}")
    return out


def depth_of(value: Any, limit: int) -> int:
    """Nesting depth of a decoded JSON value (a scalar is 0), counting no further than ``limit + 1``."""
    deepest = 0
    stack: list[tuple[Any, int]] = [(value, 1)] if isinstance(value, (dict, list)) else []
    while stack:  # only containers are stacked: a message is mostly scalars
        item, depth = stack.pop()
        if depth > deepest:
            deepest = depth
            if depth > limit:
                return deepest
        for child in item.values() if isinstance(item, dict) else item:
            if isinstance(child, (dict, list)):
                stack.append((child, depth + 1))
    return deepest


def load_json(data: bytes | str, what: str, *, max_bytes: int, max_depth: int = MAX_DEPTH,
              error: type[GridcourierError] = PlanError) -> Any:
    """Decode ``data`` as bounded JSON; ``error`` (a one-line message about ``what``) if it is not."""
    size = len(data.encode("utf-8", "surrogatepass") if isinstance(data, str) else data)
    if size > max_bytes:
        raise error(f"{what} is {size} bytes; the most is {max_bytes}")
    if isinstance(data, bytes):
        try:
            text = data.decode("utf-8")
        except UnicodeDecodeError as exc:
            raise error(f"{what} is not UTF-8 (byte {exc.start})") from None
    else:
        text = data
    try:
        value = _decoder(text)
    except _Refused as exc:
        raise error(f"{what} is refused: it holds {exc}") from None
    except RecursionError:
        raise error(f"{what} is nested too deeply (the most is {max_depth} levels)") from None
    except ValueError as exc:  # json.JSONDecodeError, and int() past Python's own digit limit
        raise error(f"{what} is not valid JSON: {str(exc).splitlines()[0][:120]}") from None
    # nothing nests deeper than the text has brackets that open (in strings they only add to the
    # count): most documents are let through by a count in C, without a walk
    if text.count("[") + text.count("{") > max_depth and depth_of(value, max_depth) > max_depth:
        raise error(f"{what} is nested too deeply (the most is {max_depth} levels)")
    return value


def _decoder(text: str) -> Any:
    return json.loads(text, parse_int=_int, parse_float=_float, parse_constant=_constant,
                      object_pairs_hook=_pairs)


def read_bounded(path: str | os.PathLike[str], what: str, max_bytes: int,
                 error: type[GridcourierError]) -> bytes:
    """A whole regular file of at most ``max_bytes``, read only once its size is known to be in bounds."""
    p = Path(path)
    try:
        # opened without blocking, so a FIFO or a device named as the file cannot hang the reader
        # before it is seen not to be a regular file (opening a FIFO waits for a writer)
        fd = os.open(p, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
        with os.fdopen(fd, "rb") as fh:
            status = os.fstat(fh.fileno())
            if not stat.S_ISREG(status.st_mode):
                raise error(f"{what} file {str(p)!r} is not a regular file")
            size = status.st_size
            if size > max_bytes:
                raise error(f"{what} file {str(p)!r} is {size} bytes; the most is {max_bytes}")
            data = fh.read(max_bytes + 1)
    except FileNotFoundError:
        raise error(f"{what} file {str(p)!r} does not exist") from None
    except IsADirectoryError:
        raise error(f"{what} file {str(p)!r} is a directory") from None
    except OSError as exc:
        raise error(f"cannot read {what} file {str(p)!r}: {exc.strerror or exc}") from None
    if len(data) > max_bytes:  # it grew while being read
        raise error(f"{what} file {str(p)!r} is over {max_bytes} bytes")
    return data


def load_json_file(path: str | os.PathLike[str], what: str, *, max_bytes: int, max_depth: int = MAX_DEPTH,
                   error: type[GridcourierError] = PlanError) -> Any:
    """A JSON file through :func:`load_json`, the file's name in any error."""
    raw = read_bounded(path, what, max_bytes, error)
    try:
        return load_json(raw, what, max_bytes=max_bytes, max_depth=max_depth, error=error)
    except GridcourierError as exc:
        raise error(f"{Path(path).name}: {exc}") from None


def load_toml_file(path: str | os.PathLike[str], what: str, *, max_bytes: int = 1_000_000,
                   error: type[GridcourierError]) -> dict[str, Any]:
    """A TOML file: bounded, strict UTF-8, every decoding problem ``error`` naming the file."""
    return load_toml(read_bounded(path, what, max_bytes, error), f"{what} file {str(path)!r}", error=error)


def load_toml(raw: bytes, what: str, *, error: type[GridcourierError]) -> dict[str, Any]:
    """TOML bytes already bounded in size: strict UTF-8, bounded nesting and integers, every
    decoding problem ``error`` naming ``what``."""
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise error(f"{what} is not UTF-8 (byte {exc.start})") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{what} is not valid TOML: {str(exc).splitlines()[0]}") from None
    except (RecursionError, ValueError) as exc:
        raise error(f"{what} is refused: {type(exc).__name__}") from None
    if depth_of(data, MAX_DEPTH) > MAX_DEPTH:
        raise error(f"{what} is nested too deeply")
    if _has_huge_int(data):
        raise error(f"{what} holds an integer of more than {MAX_INT_DIGITS} digits")
    return data


def _has_huge_int(value: Any) -> bool:
    """Whether ``value`` (decoded TOML, depth already bounded) holds a huge integer."""
    if isinstance(value, int) and not isinstance(value, bool):
        return abs(value) >= 10 ** MAX_INT_DIGITS
    if isinstance(value, dict):
        return any(_has_huge_int(v) for v in value.values())
    if isinstance(value, list):
        return any(_has_huge_int(v) for v in value)
    return False
