"""Hypothesis strategies of bad input for the daemon: RPC requests, goals, human frames.

Each strategy yields a ``Case``: the bytes to send, what is wrong with them (``what``),
and what the daemon must answer. Most cases carry one deliberate defect with a known
answer (an ``ErrorCode`` and the field it must name); the rest are random or mutated
bytes (``code=None``) whose answer is whatever the daemon's own typed decoder says
about them: those check that no byte sequence crashes or confuses the daemon, the
constructed ones check that every refusal names the right problem.

Published messages (goal, human) are ``array_like``: a msgpack array led by the tag,
fields in definition order. ``position`` computes where a field sits in that array, to
break it; the daemon's refusal names the field itself (``$.goal_id``), never the position.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import msgspec
from hypothesis import strategies as st

from daemon_support import standing_person
from handover.models.human import LAYOUTS
from handover.proto import codec
from handover.proto.checks import ProtocolError
from handover.proto.keys import RPC_VERBS
from handover.proto.messages import KEYPOINT_LAYOUTS, HumanFrame, JointGoal
from handover.proto.rpc import ErrorCode

__all__ = ["Case", "request_cases", "valid_request", "goal_cases", "human_cases", "position",
           "local_request_error"]

_MSGPACK = msgspec.msgpack.Encoder()
_WIRE_INT = st.integers(-2**63, 2**64 - 1)      # what msgpack can carry
_JSON = msgspec.json.Encoder()
# Values of the wrong type for a float, an int, an array field (none of them converts).
_NOT_A_FLOAT = st.one_of(st.text(max_size=8), st.none(), st.booleans(), st.binary(max_size=8),
                         st.lists(st.floats(), max_size=3), st.dictionaries(st.text(max_size=3),
                                                                             _WIRE_INT,
                                                                             max_size=2))
_NOT_AN_INT = st.one_of(st.text(max_size=8), st.none(), st.booleans(), st.floats(),
                        st.lists(_WIRE_INT, max_size=2))   # msgspec takes no float as int
_NOT_AN_ARRAY = st.one_of(st.text(max_size=8), st.none(), st.booleans(), _WIRE_INT,
                          st.floats(), st.dictionaries(st.text(max_size=3), _WIRE_INT,
                                                       max_size=2))
_KINECT = list(LAYOUTS["kinect_v2"])
_NON_FINITE = st.sampled_from([math.nan, math.inf, -math.inf])
_NEGATIVE = st.floats(max_value=-1e-9)     # strictly negative: never -0.0 or a denormal


@dataclass(frozen=True)
class Case:
    """One bad input: ``payload``, the defect in words, and the expected refusal.

    ``code`` None: no constructed defect; the expected answer is what the daemon's own
    decoder makes of the bytes (``local_request_error``). ``field`` is the field the
    error must name, exactly (None: not checked). ``mentions`` is text the refusal must
    contain (published messages get no reply; their refusal is logged and counted).
    """

    what: str
    payload: bytes
    code: ErrorCode | None = None
    field: str | None = None
    mentions: str | None = None


def position(cls: type, name: str) -> int:
    """Index of field ``name`` in the wire array of an ``array_like`` tagged Struct."""
    names = [f.name for f in msgspec.structs.fields(cls)]
    return names.index(name) + 1  # element 0 is the tag


def local_request_error(verb: str, payload: bytes) -> ProtocolError | None:
    """What the daemon's typed decoder says about ``payload`` (None: it decodes)."""
    try:
        codec.decode_request(verb, payload)
    except ProtocolError as exc:
        return exc
    return None


def _encode(obj, as_json: bool) -> bytes:
    return _JSON.encode(obj) if as_json else _MSGPACK.encode(obj)


@st.composite
def _byte_mutations(draw, valid: bytes) -> tuple[str, bytes]:
    """Truncated, extended, bit-flipped or random bytes, and which.

    Positions are drawn as fractions of the length: the valid bytes carry a fresh
    timestamp whose text length varies, and hypothesis must draw the same way on replay.
    """
    def at(fraction: float, n: int) -> int:
        return min(int(fraction * n), n - 1)

    kinds = ["truncated", "trailing", "bitflip", "garbage"]
    kind = draw(st.sampled_from(kinds if len(valid) > 1 else kinds[1:]))
    if kind == "truncated":
        return kind, valid[:1 + at(draw(st.floats(0.0, 1.0)), len(valid) - 1)]
    if kind == "trailing":
        return kind, valid + draw(st.binary(min_size=1, max_size=16))
    if kind == "bitflip":
        data = bytearray(valid)
        for _ in range(draw(st.integers(1, 4))):
            data[at(draw(st.floats(0.0, 1.0)), len(data))] ^= 1 << draw(st.integers(0, 7))
        return kind, bytes(data)
    return kind, draw(st.binary(max_size=2048))


# ------------------------------------------------------------------ RPC requests

@st.composite
def _valid_move(draw, home) -> dict:
    """A move request inside every limit (near ``home``)."""
    q = [h + draw(st.floats(-0.2, 0.2)) for h in home]
    return {"verb": "move", "v": 1, "q": q, "speed_scale": draw(st.floats(0.05, 1.0)),
            "t_sent": time.monotonic()}


@st.composite
def _move_defect(draw, home, lower, upper) -> Case:
    """A move request with exactly one known defect."""
    as_json = draw(st.booleans())
    req = draw(_valid_move(home))
    n = len(home)
    i = draw(st.integers(0, n - 1))
    kind = draw(st.sampled_from(["non_finite", "out_of_limits", "wrong_length", "huge",
                                 "speed_scale", "version", "tag", "tag_type", "type",
                                 "missing_q"]))
    if kind == "non_finite":
        req["q"][i] = draw(_NON_FINITE)
        if as_json:  # JSON has no NaN/inf: the encoder writes null, which is not a float
            return Case("non-finite joint (JSON null)", _encode(req, True),
                        ErrorCode.MALFORMED, f"$.q[{i}]")
        return Case("non-finite joint", _encode(req, False), ErrorCode.NOT_FINITE, f"q[{i}]")
    if kind == "out_of_limits":
        beyond = draw(st.floats(1e-6, 1e6))
        req["q"][i] = upper[i] + beyond if draw(st.booleans()) else lower[i] - beyond
        return Case("joint outside its limits", _encode(req, as_json), ErrorCode.OUT_OF_LIMITS,
                    f"q[{i}]")
    if kind in ("wrong_length", "huge"):
        length = draw(st.integers(0, 64).filter(lambda k: k != n) if kind == "wrong_length"
                      else st.integers(1_000, 20_000))
        req["q"] = [0.0] * length
        return Case(f"{length} joints", _encode(req, as_json), ErrorCode.WRONG_LENGTH, "q")
    if kind == "speed_scale":
        s = draw(st.one_of(st.floats(max_value=0.0), st.floats(min_value=1.0, exclude_min=True),
                           _NON_FINITE))
        req["speed_scale"] = s
        if as_json and not math.isfinite(s):
            return Case("non-finite speed scale (JSON null)", _encode(req, True),
                        ErrorCode.MALFORMED, "$.speed_scale")
        code = ErrorCode.OUT_OF_LIMITS if math.isfinite(s) else ErrorCode.NOT_FINITE
        return Case("speed scale outside (0, 1]", _encode(req, as_json), code, "speed_scale")
    if kind == "missing_q":
        del req["q"]
        return Case("no joint vector", _encode(req, as_json), ErrorCode.MALFORMED,
                    mentions="`q`")
    return _common_defect(draw, kind, req, as_json, "move", ("q", "speed_scale", "t_sent"))


def _common_defect(draw, kind: str, req: dict, as_json: bool, verb: str,
                   typed_fields: tuple[str, ...]) -> Case:
    """Defects every request can have: version, tag, tag type, a field's type."""
    if kind == "version":
        req["v"] = draw(st.integers(-2**63, 2**64 - 1).filter(lambda v: v != 1))
        return Case("unsupported schema version", _encode(req, as_json),
                    ErrorCode.UNSUPPORTED_VERSION, "v")
    if kind == "tag":
        req["verb"] = draw(st.one_of(st.sampled_from([v for v in RPC_VERBS if v != verb]),
                                     st.text(max_size=12).filter(lambda t: t != verb)))
        return Case("request sent to the wrong verb", _encode(req, as_json),
                    ErrorCode.WRONG_VERB, "verb")
    if kind == "tag_type":
        req["verb"] = draw(st.one_of(_WIRE_INT, st.none(), st.lists(_WIRE_INT,
                                                                        max_size=2)))
        return Case("tag of the wrong type", _encode(req, as_json), ErrorCode.MALFORMED,
                    "$.verb")
    name = draw(st.sampled_from(("v",) + typed_fields))
    if name == "v":
        req["v"] = draw(_NOT_AN_INT)
    elif name == "q":
        if draw(st.booleans()):
            req["q"] = draw(_NOT_AN_ARRAY)
        else:
            j = draw(st.integers(0, len(req["q"]) - 1))
            req["q"][j] = draw(_NOT_A_FLOAT)
            name = f"q[{j}]"
    elif name == "close":
        req[name] = draw(_NOT_A_BOOL)
    else:
        req[name] = draw(_NOT_A_FLOAT)
    return Case(f"{name} of the wrong type", _encode(req, as_json), ErrorCode.MALFORMED,
                f"$.{name}")


_NOT_A_BOOL = st.one_of(_WIRE_INT, st.floats(), st.text(max_size=5), st.none())
_EXTRA_FIELDS = {"gripper": {"close": st.booleans()}}   # required fields of a verb


def valid_request(verb: str) -> dict:
    """The simplest valid request of a verb other than move."""
    return {"verb": verb, "v": 1, **{k: False for k in _EXTRA_FIELDS.get(verb, {})}}


@st.composite
def _plain_defect(draw, verb: str) -> Case:
    """A defect of a request without a joint vector (status, stop, ..., gripper)."""
    as_json = draw(st.booleans())
    req = {"verb": verb, "v": 1, **{k: draw(v) for k, v in _EXTRA_FIELDS.get(verb, {}).items()}}
    kind = draw(st.sampled_from(["version", "tag", "tag_type", "type", "not_an_object"]))
    if kind == "not_an_object":
        value = draw(st.one_of(st.lists(_WIRE_INT, max_size=3), _WIRE_INT, st.none(),
                               st.text(max_size=5), st.floats()))
        payload = _MSGPACK.encode(value)       # JSON would not start with '{'
        return Case("not an object", payload, ErrorCode.MALFORMED)
    return _common_defect(draw, kind, req, as_json, verb, tuple(_EXTRA_FIELDS.get(verb, ())))


@st.composite
def _valid_request(draw, verb: str, home) -> bytes:
    """A valid request, possibly with fields this daemon does not know (they are ignored)."""
    if verb == "move":
        req = draw(_valid_move(home))
    else:
        fields = {k: draw(v) for k, v in _EXTRA_FIELDS.get(verb, {}).items()}
        req = {"verb": verb, "v": 1, **fields} if draw(st.booleans()) else fields
    extra = draw(st.dictionaries(st.text(min_size=1, max_size=6).filter(
        lambda k: k not in ("verb", "v", "q", "speed_scale", "t_sent", "close")),
        st.one_of(_WIRE_INT, st.text(max_size=4), st.none()), max_size=3))
    return _encode({**req, **extra}, draw(st.booleans()))


def request_cases(verb: str, home, lower, upper) -> st.SearchStrategy[Case]:
    """Bad (and some valid or random) payloads for ``rpc/<verb>``."""
    defect = (_move_defect(home, lower, upper) if verb == "move" else _plain_defect(verb))
    mutated = _valid_request(verb, home).flatmap(_byte_mutations).map(
        lambda km: Case(f"{km[0]} bytes", km[1]))
    return st.one_of(defect, defect, defect, mutated)


# ------------------------------------------------------------------ published messages

def _frame(**changes) -> list:
    """A valid human frame (a person 2.5 m away, captured now) as its wire array."""
    keypoints = standing_person()
    n = len(keypoints)
    now = time.monotonic()
    frame = HumanFrame(seq=1, t_capture=now - 0.01, t_sent=now, layout="kinect_v2",
                       keypoints=keypoints, confidence=(0.95,) * n,
                       std=((0.004, 0.004, 0.004),) * n, source="fuzz")
    wire = msgspec.to_builtins(frame)
    wire = [list(x) if isinstance(x, tuple) else x for x in wire]
    for name, value in changes.items():
        wire[position(HumanFrame, name)] = value
    return wire


def _goal(q) -> list:
    goal = JointGoal(goal_id=7, t_sent=time.monotonic(), q=tuple(q), speed_scale=0.5,
                     source="fuzz")
    return [list(x) if isinstance(x, tuple) else x for x in msgspec.to_builtins(goal)]


def _malformed_at(cls: type, wire: list, name: str, value, what: str) -> Case:
    wire[position(cls, name)] = value
    return Case(what, _MSGPACK.encode(wire), ErrorCode.MALFORMED, mentions=f"`$.{name}`")


_ARRAY_DEFECTS = ["tag", "version", "too_short", "type"]


@st.composite
def _array_defect(draw, kind: str, cls: type, wire: list, int_fields: tuple[str, ...],
                  float_fields: tuple[str, ...]) -> Case:
    """Defects every array_like message can have: tag, version, length, a field's type."""
    if kind == "tag":
        wire[0] = draw(st.one_of(st.sampled_from(["goal", "human", "state", "event"]),
                                 st.text(max_size=8), _WIRE_INT).filter(
            lambda t: t != cls.__struct_config__.tag))
        return Case("wrong tag", _MSGPACK.encode(wire), ErrorCode.MALFORMED, mentions="`$.type`")
    if kind == "version":
        wire[1] = draw(st.integers(-2**63, 2**64 - 1).filter(lambda v: v != 1))
        return Case("unsupported schema version", _MSGPACK.encode(wire),
                    ErrorCode.UNSUPPORTED_VERSION, mentions="schema version")
    if kind == "too_short":
        required = 1 + max(i for i, f in enumerate(msgspec.structs.fields(cls)) if f.required)
        cut = draw(st.integers(0, required))
        return Case(f"{cut} of {required + 1} leading elements", _MSGPACK.encode(wire[:cut]),
                    ErrorCode.MALFORMED, mentions="length")
    name = draw(st.sampled_from(int_fields + float_fields))
    bad = draw(_NOT_AN_INT if name in int_fields else _NOT_A_FLOAT)
    return _malformed_at(cls, wire, name, bad, f"{name} of the wrong type")


@st.composite
def _time_defect(draw, kind: str, wire: list, max_age_s: float) -> Case:
    """A frame captured longer before its sending than the daemon accepts, captured after
    its own sending, or stamped with no time at all (both stamps are the sender's clock)."""
    at_capture = position(HumanFrame, "t_capture")
    if kind == "stale":
        wire[at_capture] -= max_age_s + draw(st.floats(0.05, 1e6))
        return Case("stale frame", _MSGPACK.encode(wire), ErrorCode.STALE,
                    mentions="t_capture")
    if kind == "future":
        wire[at_capture] += draw(st.floats(0.5, 1e6))
        return Case("captured after sending", _MSGPACK.encode(wire), ErrorCode.STALE,
                    mentions="future")
    name = draw(st.sampled_from(["t_capture", "t_sent"]))
    wire[position(HumanFrame, name)] = draw(_NON_FINITE)
    return Case(f"non-finite {name}", _MSGPACK.encode(wire), ErrorCode.NOT_FINITE,
                mentions=name)


@st.composite
def _goal_defect(draw, home, lower, upper) -> Case:
    q = [h + draw(st.floats(-0.2, 0.2)) for h in home]
    wire = _goal(q)
    at_q, n = position(JointGoal, "q"), len(home)
    i = draw(st.integers(0, n - 1))
    kind = draw(st.sampled_from(["non_finite", "out_of_limits", "wrong_length", "huge",
                                 "speed_scale", "clock", "negative_id", *_ARRAY_DEFECTS]))
    if kind == "non_finite":
        wire[at_q][i] = draw(_NON_FINITE)
        return Case("non-finite joint", _MSGPACK.encode(wire), ErrorCode.NOT_FINITE,
                    mentions=f"q[{i}]")
    if kind == "out_of_limits":
        beyond = draw(st.floats(1e-6, 1e6))
        wire[at_q][i] = upper[i] + beyond if draw(st.booleans()) else lower[i] - beyond
        return Case("joint outside its limits", _MSGPACK.encode(wire), ErrorCode.OUT_OF_LIMITS,
                    mentions=f"q[{i}]")
    if kind in ("wrong_length", "huge"):
        length = draw(st.integers(0, 64).filter(lambda k: k != n) if kind == "wrong_length"
                      else st.integers(1_000, 20_000))
        wire[at_q] = [0.0] * length
        return Case(f"{length} joints", _MSGPACK.encode(wire), ErrorCode.WRONG_LENGTH,
                    mentions=f"q has {length} joints")
    if kind == "speed_scale":
        s = draw(st.one_of(st.floats(max_value=0.0), st.floats(min_value=1.0, exclude_min=True),
                           _NON_FINITE))
        wire[position(JointGoal, "speed_scale")] = s
        code = ErrorCode.OUT_OF_LIMITS if math.isfinite(s) else ErrorCode.NOT_FINITE
        return Case("speed scale outside (0, 1]", _MSGPACK.encode(wire), code,
                    mentions="speed_scale")
    if kind == "clock":
        # a goal's age counts from its arrival (clocks of other hosts are never compared),
        # so its only timestamp defect is a value that is no time at all
        wire[position(JointGoal, "t_sent")] = draw(_NON_FINITE)
        return Case("non-finite t_sent", _MSGPACK.encode(wire), ErrorCode.NOT_FINITE,
                    mentions="t_sent")
    if kind == "negative_id":
        return _malformed_at(JointGoal, wire, "goal_id", draw(st.integers(-2**63, -1)),
                             "negative goal id")
    return draw(_array_defect(kind, JointGoal, wire, ("v", "goal_id"),
                              ("t_sent", "speed_scale")))


@st.composite
def _human_defect(draw, max_age_s: float) -> Case:
    n = KEYPOINT_LAYOUTS["kinect_v2"]
    i = draw(st.integers(0, n - 1))
    wire = _frame()
    at = {name: position(HumanFrame, name) for name in ("keypoints", "confidence", "std")}
    kind = draw(st.sampled_from(["layout", "count", "huge", "keypoint", "confidence", "std",
                                 "stale", "future", "clock", "not_detected", "negative_seq",
                                 *_ARRAY_DEFECTS]))
    if kind == "layout":
        layout = draw(st.text(max_size=12).filter(lambda t: t not in KEYPOINT_LAYOUTS))
        wire[position(HumanFrame, "layout")] = layout
        return Case("unknown layout", _MSGPACK.encode(wire), ErrorCode.OUT_OF_LIMITS,
                    mentions="layout")
    if kind in ("count", "huge"):
        name = draw(st.sampled_from(list(at)))
        length = draw(st.integers(0, 40).filter(lambda k: k != n) if kind == "count"
                      else st.integers(1_000, 20_000))
        item = 0.9 if name == "confidence" else [0.1, 0.1, 0.1]
        wire[at[name]] = [item] * length
        return Case(f"{length} {name}", _MSGPACK.encode(wire), ErrorCode.WRONG_LENGTH,
                    mentions=f"{name} has {length} entries")
    if kind == "keypoint":
        point = list(wire[at["keypoints"]][i])
        point[draw(st.integers(0, 2))] = draw(_NON_FINITE)
        wire[at["keypoints"]][i] = point
        return Case("non-finite detected keypoint", _MSGPACK.encode(wire), ErrorCode.NOT_FINITE,
                    mentions=f"keypoints[{i}]")
    if kind == "confidence":
        wire[at["confidence"]][i] = draw(st.one_of(
            _NEGATIVE, st.floats(min_value=1.0, exclude_min=True), _NON_FINITE))
        return Case("confidence outside [0, 1]", _MSGPACK.encode(wire), ErrorCode.OUT_OF_LIMITS,
                    mentions=f"confidence[{i}]")
    if kind == "std":
        std = list(wire[at["std"]][i])
        std[draw(st.integers(0, 2))] = draw(st.one_of(_NEGATIVE, _NON_FINITE))
        wire[at["std"]][i] = std
        return Case("negative or non-finite std", _MSGPACK.encode(wire), ErrorCode.OUT_OF_LIMITS,
                    mentions=f"std[{i}]")
    if kind in ("stale", "future", "clock"):
        return draw(_time_defect(kind, wire, max_age_s))
    if kind == "not_detected":
        # head and neck unseen: the robot cannot keep clear of a head it cannot see
        for k in (_KINECT.index("Neck"), _KINECT.index("Head")):
            wire[at["confidence"]][k] = 0.0
        return Case("head not detected", _MSGPACK.encode(wire), ErrorCode.OUT_OF_LIMITS,
                    mentions="not detected")
    if kind == "negative_seq":
        return _malformed_at(HumanFrame, wire, "seq", draw(st.integers(-2**63, -1)),
                             "negative seq")
    return draw(_array_defect(kind, HumanFrame, wire, ("v", "seq", "std_window"),
                              ("t_capture", "t_sent")))


def _undecodable(message_codec, valid: st.SearchStrategy[bytes]) -> st.SearchStrategy[Case]:
    """Mutated bytes of valid messages that the typed decoder refuses, with its reason."""
    def refusal(kind_payload) -> Case | None:
        kind, payload = kind_payload
        try:
            message_codec.decode(payload)
        except ProtocolError as exc:
            return Case(f"{kind} bytes", payload, exc.code)
        return None

    return valid.flatmap(_byte_mutations).map(refusal).filter(lambda c: c is not None)


def goal_cases(home, lower, upper) -> st.SearchStrategy[Case]:
    """Goals the daemon must refuse, every one."""
    valid = st.builds(lambda: _MSGPACK.encode(_goal(home)))
    defect = _goal_defect(home, lower, upper)
    return st.one_of(defect, defect, defect, _undecodable(codec.GOAL, valid))


def human_cases(max_age_s: float) -> st.SearchStrategy[Case]:
    """Human frames the daemon must refuse, every one."""
    valid = st.builds(lambda: _MSGPACK.encode(_frame()))
    defect = _human_defect(max_age_s)
    return st.one_of(defect, defect, defect, _undecodable(codec.HUMAN, valid))
