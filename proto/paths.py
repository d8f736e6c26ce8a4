"""Field names in msgspec's error paths: ``$[7][2]`` of a human frame is ``$.keypoints[2]``.

msgspec reports where a payload went wrong as a path from the root (``$``). For an
``array_like`` Struct (our high-rate streams, and the loop statistics and counters
inside a state) that path holds array positions: ``Expected `float`, got `str` - at
`$[7][2]``` tells a sender nothing unless they count fields. Every refusal the daemon,
the planner or the ``zenoh`` CLI codec reports goes through ``name_fields`` so it names
the field instead, walking the message type as msgspec describes it
(``msgspec.inspect``). Positions inside sequences stay positions (``keypoints[2]``); a
step the type cannot resolve (a position past the fields, an ambiguous union) leaves the
rest of the path as msgspec wrote it.
"""

from __future__ import annotations

import functools
import re

import msgspec.inspect as mi

__all__ = ["named_path", "name_fields"]

_MARKER = " - at `"
_STEP = re.compile(r"\.([^.\[`]+)|\[(\d+|\.\.\.)\]")
_SEQUENCES = (mi.ListType, mi.VarTupleType, mi.SetType, mi.FrozenSetType)


@functools.lru_cache(maxsize=None)
def _info(message_type: object) -> mi.Type:
    return mi.type_info(message_type)


def named_path(message_type: object, path: str) -> str:
    """``path`` (msgspec's, from ``$``) with every struct position replaced by its field."""
    if not path.startswith("$"):
        return path
    info: mi.Type | None = _info(message_type)
    named, at = "$", 1
    while at < len(path):
        match = _STEP.match(path, at)
        if match is None or info is None:
            return named + path[at:]
        step, info = _step(info, match.group(1), match.group(2))
        named += step if step is not None else match.group(0)
        at = match.end()
    return named


def name_fields(text: str, message_type: object) -> str:
    """A msgspec error message with its path (the trailing `` - at `$...` ``) named."""
    head, marker, path = text.rpartition(_MARKER)
    if not marker or not path.endswith("`"):
        return text
    return f"{head}{marker}{named_path(message_type, path[:-1])}`"


def _step(info: mi.Type, name: str | None, index: str | None) -> tuple[str | None, mi.Type | None]:
    """One path step: its named text (None: keep msgspec's) and the type it leads to."""
    info = _resolve(info, name)
    if isinstance(info, mi.StructType):
        return _struct_step(info, name, index)
    if index is None:
        return None, None
    if isinstance(info, _SEQUENCES):
        return None, info.item_type
    if isinstance(info, mi.TupleType) and index.isdigit() and int(index) < len(info.item_types):
        return None, info.item_types[int(index)]
    if isinstance(info, (mi.DictType, mi.FrozenDictType)):
        return None, info.value_type
    return None, None


def _struct_step(info: mi.StructType, name: str | None,
                 index: str | None) -> tuple[str | None, mi.Type | None]:
    """A field of a Struct: by name (``$.q``) or, ``array_like``, by position (``$[4]``)."""
    if name is not None:
        field = next((f for f in info.fields if f.encode_name == name), None)
        return None, None if field is None else field.type
    if not info.array_like or index is None or not index.isdigit():
        return None, None
    position = int(index)
    if info.tag is not None:
        if position == 0:
            return f".{info.tag_field}", None
        position -= 1
    if position >= len(info.fields):
        return None, None
    field = info.fields[position]
    return f".{field.encode_name}", field.type


def _resolve(info: mi.Type, name: str | None) -> mi.Type:
    """The member of a union the next step goes into, when only one can be meant: the one
    non-None type of an optional, or the one Struct with a field called ``name``."""
    if not isinstance(info, mi.UnionType):
        return info
    members = [t for t in info.types if not isinstance(t, mi.NoneType)]
    if len(members) == 1:
        return members[0]
    if name is not None:
        owners = [t for t in members if isinstance(t, mi.StructType)
                  and any(f.encode_name == name for f in t.fields)]
        if len(owners) == 1:
            return owners[0]
    return info
