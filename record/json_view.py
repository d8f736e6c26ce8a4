"""Messages as named JSON objects, with JSON Schemas to match.

On the wire the high-rate messages are ``array_like`` msgpack (compact and fast). A
recording is read by people and by tools such as Foxglove, which want objects with named
fields. This module turns any msgspec Struct into such an object and derives the matching
object-form JSON Schema from msgspec's own schema, so the two can never disagree.
"""

from __future__ import annotations

import enum
from typing import Any

import msgspec

__all__ = ["to_named", "object_schema"]


def to_named(value: Any) -> Any:
    """A msgspec Struct (recursively) as plain dicts with field names; other values as builtins."""
    if isinstance(value, msgspec.Struct):
        out: dict[str, Any] = {}
        config = value.__struct_config__
        if config.tag_field is not None:
            out[config.tag_field] = config.tag
        for name in value.__struct_fields__:
            out[name] = to_named(getattr(value, name))
        return out
    if isinstance(value, enum.Enum):
        return value.value
    if isinstance(value, (tuple, list)):
        return [to_named(v) for v in value]
    if isinstance(value, dict):
        return {str(k): to_named(v) for k, v in value.items()}
    return value


def object_schema(struct_type: type[msgspec.Struct]) -> dict[str, Any]:
    """JSON Schema (draft 2020-12) of ``to_named(struct_type(...))``.

    msgspec describes an ``array_like`` Struct as an array with ``prefixItems``; each such
    definition is rewritten as an object whose properties are the fields, in order.
    """
    schema = msgspec.json.schema(struct_type)
    structs = _struct_types(struct_type)
    for name, definition in schema.get("$defs", {}).items():
        cls = structs.get(name)
        if cls is not None and "prefixItems" in definition:
            schema["$defs"][name] = _as_object(cls, definition)
    inlined = _inline(schema["$defs"][struct_type.__name__], schema.get("$defs", {}))
    inlined["$schema"] = "https://json-schema.org/draft/2020-12/schema"
    return inlined


def _inline(node: Any, defs: dict[str, Any]) -> Any:
    """Replace every ``$ref`` by its definition: viewers such as Foxglove do not follow refs.

    Message types are not recursive, so the expansion is finite.
    """
    if isinstance(node, dict):
        ref = node.get("$ref")
        if ref is not None:
            target = _inline(defs[ref.rsplit("/", 1)[1]], defs)
            return {**target, **{k: _inline(v, defs) for k, v in node.items() if k != "$ref"}}
        return {k: _inline(v, defs) for k, v in node.items()}
    if isinstance(node, list):
        return [_inline(v, defs) for v in node]
    return node


def _as_object(cls: type[msgspec.Struct], definition: dict[str, Any]) -> dict[str, Any]:
    config = cls.__struct_config__
    names = list(cls.__struct_fields__)
    if config.tag_field is not None:
        names.insert(0, config.tag_field)
    items = definition["prefixItems"]
    required = names[: definition.get("minItems", len(items))]
    obj = {key: definition[key] for key in ("title", "description") if key in definition}
    obj.update(type="object", properties=dict(zip(names, items)), required=required)
    return obj


def _struct_types(root: type) -> dict[str, type[msgspec.Struct]]:
    """Every Struct type reachable from ``root``, by the name msgspec gives its definition."""
    found: dict[str, type[msgspec.Struct]] = {}

    def visit(t: msgspec.inspect.Type) -> None:
        if isinstance(t, msgspec.inspect.StructType):
            if t.cls.__name__ in found:
                return
            found[t.cls.__name__] = t.cls
            for f in t.fields:
                visit(f.type)
        for attr in ("item_type", "key_type", "value_type"):
            inner = getattr(t, attr, None)
            if inner is not None:
                visit(inner)
        for attr in ("types", "item_types"):
            for inner in getattr(t, attr, ()) or ():
                visit(inner)

    visit(msgspec.inspect.type_info(root))
    return found
