"""Broken robot profiles and scenario files are refused with the field and the line.

Hypothesis takes the shipped files (deploy/config/*.toml, tests/scenarios/*.toml),
breaks one line (a value of another type or out of range, an unknown key, a syntax
error) and loads the result. Loading either succeeds (the new value happens to be
allowed) or raises ``ConfigError`` whose text starts with ``file:line`` and that names
the broken key on the broken line or, for a cross-field check, another field on exactly
the line where that field is written; a syntax error starts with ``file:line:column``
of the broken line. Nothing else may escape.
"""

from __future__ import annotations

import re
import string
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from handover.bench.reliability import record
from handover.daemon.profile import CONFIG_DIR, load_profile
from handover.errors import ConfigError
from handover.task.scenario import parse_scenario
from reliability.conftest import fuzz_settings

SCENARIOS = sorted((Path(__file__).resolve().parents[1] / "scenarios").glob("*.toml"))
PROFILES = sorted(CONFIG_DIR.glob("*.toml"))
_KEY_LINE = re.compile(r"^(?P<indent>\s*)(?P<key>[A-Za-z0-9_]+)\s*=")
_TABLE = re.compile(r"^\s*\[\[?\s*(?P<name>[A-Za-z0-9_.]+)\s*\]\]?")
_WORD = st.text(alphabet=string.ascii_letters + string.digits + " _-.", max_size=10)


def _toml(value) -> str:
    """``value`` as a TOML literal (nan and inf included: TOML has them)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return {"nan": "nan", "inf": "inf", "-inf": "-inf"}.get(repr(value), repr(value))
    if isinstance(value, int):
        return str(value)
    if isinstance(value, str):
        return '"' + value + '"'
    if isinstance(value, list):
        return "[" + ", ".join(_toml(v) for v in value) + "]"
    return "{" + ", ".join(f"{k} = {_toml(v)}" for k, v in value.items()) + "}"


_SCALAR = st.one_of(st.booleans(), st.integers(-2**63, 2**63 - 1), st.floats(), _WORD)
_VALUE = st.one_of(_SCALAR, st.lists(_SCALAR, max_size=12),
                   st.dictionaries(st.sampled_from(["a", "b", "x"]), _SCALAR, max_size=2))


def _key_lines(text: str, skip_keys: dict[str, set[str]] | None = None) -> list[tuple[int, str]]:
    """(line number, key) of every ``key = value`` line, minus ``skip_keys[table]``."""
    out, table = [], ""
    for number, line in enumerate(text.splitlines(), start=1):
        header = _TABLE.match(line)
        if header:
            table = header.group("name")
            continue
        m = _KEY_LINE.match(line)
        if m and m.group("key") not in (skip_keys or {}).get(table, set()):
            out.append((number, m.group("key")))
    return out


@st.composite
def _broken(draw, text: str, skip_keys=None) -> tuple[str, int, str, str]:
    """(broken text, line number, key, what): one line of ``text`` broken."""
    lines = text.splitlines()
    number, key = draw(st.sampled_from(_key_lines(text, skip_keys)))
    indent = _KEY_LINE.match(lines[number - 1]).group("indent")
    kind = draw(st.sampled_from(["value", "value", "value", "unknown_key", "syntax"]))
    if kind == "value":
        literal = _toml(draw(_VALUE))
        lines[number - 1] = f"{indent}{key} = {literal}"
        what = literal
    elif kind == "unknown_key":
        key = "unknown_" + draw(st.sampled_from(["speed", "gain", "x"]))
        lines.insert(number, f"{indent}{key} = 1")
        number += 1
        what = key
    else:
        lines[number - 1] = f"{indent}{key} = " + draw(st.sampled_from(
            ["= 1", '"open', "1 2", "{a = }", ""]))
        what = "syntax"
    return "\n".join(lines) + "\n", number, key, what


def _check_refusal(err: ConfigError, text_of_file: str, path: str, number: int, key: str,
                   what: str) -> None:
    """The refusal points at a real place: the broken key on its line, or (a cross-field
    check) another field, on exactly the line where that field is written."""
    text = str(err)
    if what == "syntax":
        assert re.match(rf"{re.escape(path)}:{number}:\d+: not valid TOML: ", text), text
        return
    assert err.field is not None and text.startswith(f"{path}:{err.line}:"), text
    named = re.sub(r"\[\d+\]", "", err.field).split(".")[-1]
    if err.line == number and named == key:
        return
    line = text_of_file.splitlines()[err.line - 1]
    assert re.match(rf"\s*{re.escape(named)}\s*=", line) or named in line, (number, key, text)


@pytest.mark.parametrize("profile", PROFILES, ids=lambda p: p.stem)
def test_broken_profiles_name_the_field_and_line(profile, tmp_path):
    # the shipped Zenoh file is relative to deploy/config; this copy lives elsewhere
    text = re.sub(r'config_file = "[^"]*"', 'config_file = ""', profile.read_text())
    load_profile(_write(tmp_path, profile.name, text))          # the base is valid
    tried = refused = 0

    @fuzz_settings(ci_examples=150, full_examples=2000)
    @given(broken=_broken(text))
    def one(broken) -> None:
        nonlocal tried, refused
        tried += 1
        new, number, key, what = broken
        path = _write(tmp_path, profile.name, new)
        try:
            load_profile(path)
        except ConfigError as err:
            refused += 1
            _check_refusal(err, new, str(path), number, key, what)

    one()
    assert refused > 0
    record("bad_input", f"profile/{profile.stem}", count=tried,
           outcome="refused_or_accepted", refused=refused)


@pytest.mark.parametrize("scenario", SCENARIOS, ids=lambda p: p.stem)
def test_broken_scenarios_name_the_field_and_line(scenario):
    text = scenario.read_text()
    parse_scenario(text, path="s.toml")
    tried = refused = 0

    @fuzz_settings(ci_examples=30, full_examples=300)   # per file; there are dozens
    @given(broken=_broken(text))
    def one(broken) -> None:
        nonlocal tried, refused
        tried += 1
        new, number, key, what = broken
        try:
            parse_scenario(new, path="s.toml")
        except ConfigError as err:
            refused += 1
            _check_refusal(err, new, "s.toml", number, key, what)

    one()
    assert refused > 0
    record("bad_input", f"scenario/{scenario.stem}", count=tried,
           outcome="refused_or_accepted", refused=refused)


@pytest.mark.parametrize("key, value", [("deadman_timeout_s", "0.0"), ("rate_hz", "100.0"),
                                        ("call_timeout_ms", "1001"),
                                        ("gripper_stroke_m", "-1.0"),
                                        ("joint_speed_limit_rad_s", "[1.0]")])
def test_kortex_range_errors_name_the_line(tmp_path, key, value):
    text = (CONFIG_DIR / "kinova_gen3_7dof.toml").read_text()
    text = re.sub(r'config_file = "[^"]*"', 'config_file = ""', text)
    number = next(n for n, k in _key_lines(text) if k == key)
    lines = text.splitlines()
    lines[number - 1] = f"{key} = {value}"
    path = _write(tmp_path, "kinova.toml", "\n".join(lines) + "\n")
    with pytest.raises(ConfigError) as info:
        load_profile(path)
    assert str(info.value).startswith(f"{path}:{number}:")


def _write(tmp_path: Path, name: str, text: str) -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path
