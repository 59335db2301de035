"""The one reader of the JSON files ilflow reads back (artifact configs, dataset metadata, run files).

:func:`read_json` reads a file only if it is a regular file of at most ``max_bytes``
(a FIFO, a device such as ``/dev/zero`` or a directory is refused without being
opened for a blocking read), parses it with its nesting bounded (:data:`MAX_DEPTH`),
refuses ``NaN``/``Infinity`` and numbers too large for a float (``1e999``), and checks
the value against the file's JSON Schema (types, ranges, required fields; every file's
schema sits beside its loader). Every failure is one
:class:`~ilflow_hub.errors.IlflowError` line naming the file and the JSON path of the
bad value, e.g. ``reward/ilflow_reward.json: $.flow.hidden[0] must be integer, got
string``.
"""

from __future__ import annotations

import json
import math
import os
import stat
from collections.abc import Iterable
from functools import cache
from pathlib import Path

from ilflow_hub.errors import IlflowError

MAX_BYTES = 64 * 2**20  # the largest JSON file read back (a 100k-episode meta/ilflow.json is ~10 MB)
MAX_DEPTH = 64  # nesting levels; our files nest fewer than 10


class _NonFinite(float):
    """A ``NaN``/``Infinity``/overflowing number as parsed, so that the walk can name its path."""


def _parse_float(text: str) -> float:
    value = float(text)
    return value if math.isfinite(value) else _NonFinite(value)


def json_path(parts: Iterable) -> str:
    """``$.flow.hidden[0]`` for the keys and indices ``("flow", "hidden", 0)``."""
    out = "$"
    for p in parts:
        if isinstance(p, int):
            out += f"[{p}]"
        elif isinstance(p, str) and p.isidentifier():
            out += f".{p}"
        else:
            out += f"[{json.dumps(p)}]"
    return out


def _kind(mode: int) -> str:
    for test, name in ((stat.S_ISDIR, "a directory"), (stat.S_ISFIFO, "a FIFO"), (stat.S_ISCHR, "a character device"),
                       (stat.S_ISBLK, "a block device"), (stat.S_ISSOCK, "a socket")):
        if test(mode):
            return name
    return "a special file"


def read_bytes(path: Path, max_bytes: int = MAX_BYTES) -> bytes:
    """The bytes of the regular file ``path`` (at most ``max_bytes``); anything else is one line."""
    try:  # O_NONBLOCK: opening a FIFO returns at once instead of waiting for a writer
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
    except FileNotFoundError:
        raise IlflowError(f"{path}: missing") from None
    except OSError as e:
        raise IlflowError(f"{path}: cannot be read ({e.strerror})") from e
    st = os.fstat(fd)
    if not stat.S_ISREG(st.st_mode):
        os.close(fd)
        raise IlflowError(f"{path}: is {_kind(st.st_mode)}, not a JSON file")
    with os.fdopen(fd, "rb") as f:
        data = f.read(max_bytes + 1) if st.st_size <= max_bytes else b""
    if st.st_size > max_bytes or len(data) > max_bytes:
        raise IlflowError(f"{path}: {max(st.st_size, len(data))} bytes, over the {max_bytes}-byte limit of a "
                          "JSON file ilflow reads")
    return data


def parse_json(data: bytes | str, where: str | Path, *, nonfinite_ok: Iterable[str] = ()):
    """Parse ``data`` (the text of ``where``): bounded depth, finite numbers.

    Args:
        data: the file's bytes (UTF-8) or text.
        where: how errors name it (the file's path).
        nonfinite_ok: JSON paths (``"$.training"``) under which ``NaN`` and ``Infinity``
            stay, for descriptive records that were written with them; everywhere else
            they are refused.
    """
    try:
        text = data.decode("utf-8") if isinstance(data, bytes) else data
        value = json.loads(text, parse_float=_parse_float, parse_constant=_NonFinite)
    except RecursionError:
        raise IlflowError(f"{where}: JSON nested deeper than {MAX_DEPTH} levels") from None
    except UnicodeDecodeError as e:
        raise IlflowError(f"{where}: not UTF-8 text ({e.reason} at byte {e.start})") from None
    except ValueError as e:  # JSONDecodeError, and integers longer than Python converts
        raise IlflowError(f"{where}: not valid JSON ({' '.join(str(e).split())[:200]})") from None
    _check_tree(value, where, tuple(nonfinite_ok))
    return value


def _check_tree(value, where, nonfinite_ok: tuple[str, ...]) -> None:
    """Refuse nesting beyond :data:`MAX_DEPTH` and non-finite numbers outside ``nonfinite_ok``.

    No recursion, and each container's children are typed in one C-level pass
    (``set(map(type, ...))``), so a long array of numbers costs little.
    """
    def refuse_nonfinite(number: float, parts: tuple) -> None:
        path = json_path(parts)
        if not any(path == ok or path.startswith((ok + ".", ok + "[")) for ok in nonfinite_ok):
            raise IlflowError(f"{where}: {path} is {float(number)} (JSON values must be finite numbers)")

    if isinstance(value, _NonFinite):
        refuse_nonfinite(value, ())
    stack = [(value, ())] if isinstance(value, (dict, list)) else []
    while stack:
        node, parts = stack.pop()
        if len(parts) >= MAX_DEPTH:
            raise IlflowError(f"{where}: JSON nested deeper than {MAX_DEPTH} levels (at {json_path(parts[:8])}…)")
        types = set(map(type, node.values() if isinstance(node, dict) else node))
        if not types & {dict, list, _NonFinite}:
            continue
        for key, child in (node.items() if isinstance(node, dict) else enumerate(node)):
            if isinstance(child, (dict, list)):
                stack.append((child, (*parts, key)))
            elif isinstance(child, _NonFinite):
                refuse_nonfinite(child, (*parts, key))


def _type_name(value) -> str:
    if isinstance(value, bool):
        return "boolean"
    if value is None:
        return "null"
    return {dict: "object", list: "array", str: "string", int: "integer", float: "number"}.get(type(value), "number")


def _short(value) -> str:
    text = json.dumps(value) if not isinstance(value, (dict, list)) else _type_name(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _message(err) -> str:
    """One line for a jsonschema error, naming the path and never printing a large value whole."""
    path, kind, rule, got = json_path(err.absolute_path), err.validator, err.validator_value, err.instance
    if kind == "type":
        expected = " or ".join(rule) if isinstance(rule, list) else rule
        return f"{path} must be {expected}, got {_type_name(got)}"
    if kind in ("minimum", "maximum", "exclusiveMinimum", "exclusiveMaximum"):
        sign = {"minimum": ">=", "maximum": "<=", "exclusiveMinimum": ">", "exclusiveMaximum": "<"}[kind]
        return f"{path} must be {sign} {rule}, got {_short(got)}"
    if kind in ("minItems", "maxItems"):
        return f"{path} must hold {'at least' if kind == 'minItems' else 'at most'} {rule} items, got {len(got)}"
    if kind in ("enum", "const"):
        choices = rule if kind == "enum" else [rule]
        return f"{path} must be one of {', '.join(map(json.dumps, choices))}, got {_short(got)}"
    return f"{path}: {' '.join(err.message.split())[:200]}"


@cache
def _validator_class():
    """Draft 2020-12, with ``integer`` meaning a JSON integer (``3``, not ``3.0``: loaders use them as sizes)."""
    import jsonschema

    base = jsonschema.Draft202012Validator
    checker = base.TYPE_CHECKER.redefine("integer", lambda _, v: isinstance(v, int) and not isinstance(v, bool))
    return jsonschema.validators.extend(base, type_checker=checker)


def check(value, schema: dict, where: str | Path) -> None:
    """Raise one :class:`IlflowError` line for the first way ``value`` breaks ``schema`` (a JSON Schema)."""
    errors = sorted(_validator_class()(schema).iter_errors(value),
                    key=lambda e: (len(e.absolute_path), [str(p) for p in e.absolute_path]))
    if errors:
        raise IlflowError(f"{where}: {_message(errors[0])}")


def read_json(path: str | Path, schema: dict | None = None, *, max_bytes: int = MAX_BYTES,
              nonfinite_ok: Iterable[str] = ()):
    """Read the JSON file ``path``, checked as the module docstring says.

    Args:
        path: the file.
        schema: its JSON Schema (``None``: any JSON value).
        max_bytes: the largest file read.
        nonfinite_ok: JSON paths under which ``NaN``/``Infinity`` are kept (see :func:`parse_json`).

    Example:
        >>> import tempfile
        >>> f = Path(tempfile.mkdtemp()) / "run.json"
        >>> _ = f.write_text('{"steps": 1e999}')
        >>> read_json(f, {"type": "object"})
        Traceback (most recent call last):
        ...
        ilflow_hub.errors.IlflowError: ...run.json: $.steps is inf (JSON values must be finite numbers)
    """
    path = Path(path)
    value = parse_json(read_bytes(path, max_bytes), path, nonfinite_ok=nonfinite_ok)
    if schema is not None:
        check(value, schema, path)
    return value
