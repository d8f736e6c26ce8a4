"""TOML files' errors say where: the line locator, syntax positions, validation fields."""

from __future__ import annotations

import tomllib

import msgspec
import pytest

from handover import tomlfile
from handover.errors import ConfigError

DOC = '''title = "x"
[task]
home = [
  1,
  [0.5]
]
note = """
[not_a_table]
"""
[task.objects.drill]
position = [0.45, -0.35, 0.12]   # [x]
[[a]]
x = 1
[[a.b]]
y = 1
[[a]]
[[a.b]]
y = 2
[a.c]
"q r".s = 4
inl = { k = 1 }
'''


@pytest.mark.parametrize("field, line", [
    ("title", 1),
    ("task.home[0]", 3),                      # inside a multi-line array: the key's line
    ("task.note", 7),                         # [0.5] above was no table header
    ("not_a_table", None),                    # written inside a string, so not written
    ("task.objects.drill.position[1]", 11),
    ("task.objects", 10),                     # written only through its subtable
    ("task.objects.pen", 2),                  # absent: the deepest part that is written
    ("a", 12),
    ("a[0].x", 13),
    ("a[0].b[0].y", 15),
    ("a[1].b[0].y", 18),                      # nested arrays are counted per parent
    ("a[1].c.inl.k", 21),                     # inside an inline table
    (["a", 1, "c", "q r", "s"], 20),          # a quoted dotted key, given as parts
    ("nothing.here", None),
])
def test_line_of_finds_the_deepest_written_part(field, line):
    tomllib.loads(DOC)                        # the document is valid TOML
    assert tomlfile.line_of(DOC, field) == line


def test_a_syntax_error_names_line_and_column():
    with pytest.raises(ConfigError) as err:
        tomlfile.parse("a = 1\nb = = 2\n", path="f.toml")
    assert (err.value.line, err.value.column) == (2, 5)
    assert str(err.value) == "f.toml:2:5: not valid TOML: Invalid value"


def test_a_syntax_error_at_the_end_of_the_text_is_placed_there():
    with pytest.raises(ConfigError) as err:
        tomlfile.parse('a = 1\nb = "open', path="f.toml")
    assert str(err.value) == "f.toml:2:10: not valid TOML: Unterminated string"


def test_a_decode_error_that_carries_its_position_is_used_as_is(monkeypatch):
    """Python 3.14's TOMLDecodeError has ``msg``, ``lineno`` and ``colno``."""
    exc = tomllib.TOMLDecodeError("Invalid value")
    exc.msg, exc.lineno, exc.colno = "Invalid value", 3, 4

    def loads(text):
        raise exc

    monkeypatch.setattr(tomlfile.tomllib, "loads", loads)
    with pytest.raises(ConfigError) as err:
        tomlfile.parse("whatever", path="f.toml")
    assert str(err.value) == "f.toml:3:4: not valid TOML: Invalid value"


class _Inner(msgspec.Struct, forbid_unknown_fields=True):
    gain: float
    limits: list[float] = []


class _Outer(msgspec.Struct, forbid_unknown_fields=True):
    inner: _Inner


@pytest.mark.parametrize("text, expected", [
    ("[sec.inner]\ngain = 1.0\nlimits = [1.0, \"x\"]\n",
     "f.toml:3: field 'sec.inner.limits[1]': Expected `float`, got `str`"),
    ("[sec.inner]\ngain = 1.0\ngian = 2.0\n",
     "f.toml:3: field 'sec.inner.gian': Object contains unknown field `gian`"),
    ("[sec.inner]\nlimits = []\n",
     "f.toml:1: field 'sec.inner.gain': Object missing required field `gain`"),
])
def test_convert_names_the_field_from_the_document_root_and_its_line(text, expected):
    with pytest.raises(ConfigError) as err:
        tomlfile.convert(tomlfile.parse(text)["sec"], _Outer, text, path="f.toml", at=("sec",))
    assert str(err.value) == expected
