"""TOML files whose every error says where: ``file:line:col`` or ``file:line`` and the field.

Robot profiles, scenarios, the planner's section and the replay tools' side files are TOML
decoded by msgspec. Neither ``tomllib`` nor msgspec keep source positions, so this module
adds them, once for all of those readers:

* ``parse``: a syntax error becomes ``ConfigError`` ``<file>:<line>:<col>: not valid
  TOML: <reason>``. Python 3.14's ``TOMLDecodeError`` carries ``lineno``/``colno``;
  earlier ones only say ``(at line N, column M)`` in the message, which is parsed.
* ``convert``: msgspec's ``ValidationError`` (a wrong type, an unknown or a missing key,
  a value outside a bound) becomes ``ConfigError`` naming the dotted field
  (``timeline[2].speed_mps``) and the line it is written on.
* ``line_of``: why a hand-written line locator: it walks the table headers (``[a.b]``,
  ``[[array]]``, counted per parent) and ``key = value`` lines of the text itself, so a
  decoded path finds the line of its deepest part that is written down (an index into
  an inline array or table resolves to its key's line, a missing key to its table's,
  a table written only through its subtables to the first of them).
"""

from __future__ import annotations

import re
import tomllib
from collections.abc import Iterator, Sequence
from typing import Any, TypeVar

import msgspec

from handover.errors import ConfigError

__all__ = ["parse", "convert", "located", "line_of", "tokens", "dotted"]

T = TypeVar("T")
Token = str | int

_TOML_AT = re.compile(r"^(?P<msg>.*) \(at (?:line (?P<line>\d+), column (?P<col>\d+)"
                      r"|end of document)\)$", re.S)
_MSGSPEC_AT = re.compile(r" - at `\$(?P<path>[^`]*)`$")
_HEADER = re.compile(r"^\s*(?P<open>\[\[?)(?P<name>[^\[\]]+)\]\]?\s*(#.*)?$")
_PART = r"[A-Za-z0-9_\-]+|\"[^\"]*\"|'[^']*'"      # a bare or quoted key
_KEY_PART = re.compile(_PART)
_KEY = re.compile(rf"^\s*(?P<key>(?:{_PART})(?:\s*\.\s*(?:{_PART}))*)\s*=(?P<value>.*)$")


# ------------------------------------------------------------------ syntax

def parse(text: str, *, path: str | None = None) -> dict[str, Any]:
    """``tomllib.loads(text)``; a syntax error is a ``ConfigError`` at its line and column."""
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        message, line, column = _where(exc, text)
        raise ConfigError(f"not valid TOML: {message}", path=path, line=line,
                          column=column) from None


def _where(exc: tomllib.TOMLDecodeError, text: str) -> tuple[str, int, int]:
    """(reason, line, column) of a syntax error, from its attributes or its message."""
    line, column = getattr(exc, "lineno", None), getattr(exc, "colno", None)
    m = _TOML_AT.match(str(exc))
    message = getattr(exc, "msg", None) or (m.group("msg") if m else str(exc))
    if line is None and m and m.group("line"):
        line, column = int(m.group("line")), int(m.group("col"))
    if line is None:  # at the end of the document: where the text ends
        line = text.count("\n") + 1
        column = len(text) - (text.rfind("\n") + 1) + 1
    return message, line, column


# ------------------------------------------------------------------ validation

def convert(raw: Any, type_: type[T], text: str, *, path: str | None = None,
            at: Sequence[Token] = ()) -> T:
    """``msgspec.convert(raw, type_)`` with errors at their field and line.

    ``at`` is where ``raw`` sits in the document (``("task",)`` for the ``[task]``
    section), so fields are named from the document's root. A ``ConfigError`` raised by
    a type's own checks (``__post_init__``) is given the file and its field's line too.
    """
    try:
        return msgspec.convert(raw, type_)
    except msgspec.ValidationError as exc:
        raise _validation_error(str(exc), text, path, list(at)) from None
    except ConfigError as exc:
        raise located(exc, text, path) from None


def located(exc: ConfigError, text: str, path: str | None) -> ConfigError:
    """``exc`` (from a check that knows the field, not the file) in ``path`` at its line."""
    return ConfigError(exc.reason, path=path, field=exc.field,
                       line=line_of(text, exc.field) if exc.field else None)


def _validation_error(message: str, text: str, path: str | None,
                      at: list[Token]) -> ConfigError:
    """msgspec's ``... - at `$.a.b``` as a ConfigError naming ``a.b`` and its line. An
    unknown key is pointed at itself (it has a line); a missing one is named, at the line
    of its table (none at the top level)."""
    m = _MSGSPEC_AT.search(message)
    field = at + (tokens(m.group("path")) if m else [])
    reason = message[:m.start()] if m else message
    unknown = re.search(r"unknown field `([^`]+)`", reason)
    if unknown:
        field.append(unknown.group(1))
    line = line_of(text, field)
    missing = re.search(r"missing required field `([^`]+)`", reason)
    if missing:
        field.append(missing.group(1))
    return ConfigError(reason, path=path, field=dotted(field) or None, line=line)


def tokens(field: str) -> list[Token]:
    """``'.timeline[2].speed_mps'`` (or without the dot) -> ``['timeline', 2, 'speed_mps']``."""
    return [int(t[1:-1]) if t.startswith("[") else t
            for t in re.findall(r"\[\d+\]|[^.\[\]]+", field)]


def dotted(field: Sequence[Token]) -> str:
    """``['timeline', 2, 'speed_mps']`` -> ``'timeline[2].speed_mps'``."""
    out = ""
    for t in field:
        out += f"[{t}]" if isinstance(t, int) else (f".{t}" if out else t)
    return out


# ------------------------------------------------------------------ the line locator

def line_of(text: str, field: str | Sequence[Token]) -> int | None:
    """1-based line where the deepest written part of ``field`` is (None: no part is).

    A header below the field also writes it: ``[task.objects.drill]`` is where
    ``task.objects`` is, ``[[timeline]]`` where ``timeline`` is."""
    target = tuple(tokens(field) if isinstance(field, str) else field)
    best, depth = None, 0
    for number, written in _written(text):
        n = min(len(target), len(written))
        if n > depth and target[:n] == written[:n]:
            best, depth = number, n
    return best


def _written(text: str) -> Iterator[tuple[int, tuple[Token, ...]]]:
    """(line, document path) of every table header and key; lines inside a multi-line
    value (an array, an inline table, a string) are skipped, not read as headers."""
    table: tuple[Token, ...] = ()
    arrays: dict[tuple[Token, ...], int] = {}   # array of tables -> index of its last element
    open_value: tuple[int, str | None] = (0, None)
    for number, line in enumerate(text.splitlines(), start=1):
        if open_value != (0, None):
            open_value = _scan(line, open_value)
            continue
        header = _HEADER.match(line)
        if header:
            names = _key_parts(header.group("name"))
            if header.group("open") == "[[":
                parent = _resolve(names[:-1], arrays) + (names[-1],)
                arrays[parent] = arrays.get(parent, -1) + 1
                table = parent + (arrays[parent],)
            else:
                table = _resolve(names, arrays)
            yield number, table
            continue
        key = _KEY.match(line)
        if key:
            yield number, table + tuple(_key_parts(key.group("key")))
            open_value = _scan(key.group("value"), (0, None))


def _key_parts(key: str) -> list[str]:
    """``a."b.c" . d`` -> ``['a', 'b.c', 'd']``."""
    return [p[1:-1] if p[0] in "\"'" else p for p in _KEY_PART.findall(key)]


def _resolve(names: Sequence[str], arrays: dict[tuple[Token, ...], int]) -> tuple[Token, ...]:
    """A header's dotted name as a document path: a name that is an array of tables
    means its last element so far (``[timeline.extra]`` after the third ``[[timeline]]``
    is ``timeline[2].extra``)."""
    out: tuple[Token, ...] = ()
    for name in names:
        out += (name,)
        if out in arrays:
            out += (arrays[out],)
    return out


def _scan(text: str, state: tuple[int, str | None]) -> tuple[int, str | None]:
    """Bracket depth and open multi-line string after ``text``, from ``state`` before it.

    Single-line strings and comments are skipped; only ``\"\"\"`` and ``'''`` strings
    stay open across lines, as in TOML."""
    depth, quote = state
    i = 0
    while i < len(text):
        if quote is not None:
            if quote in ('"', '"""') and text[i] == "\\":
                i += 2
                continue
            if text.startswith(quote, i):
                i += len(quote)
                quote = None
                continue
        elif text[i] in "\"'":
            quote = text[i] * 3 if text.startswith(text[i] * 3, i) else text[i]
            i += len(quote)
            continue
        elif text[i] == "#":
            break
        elif text[i] in "[{":
            depth += 1
        elif text[i] in "]}":
            depth -= 1
        i += 1
    if quote in ('"', "'"):   # a one-line string never continues on the next line
        quote = None
    return max(depth, 0), quote
