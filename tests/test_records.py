"""One record per stream: builder -> JSON schema -> parser gives the record back, and the parser
refuses what the schema refuses."""

from __future__ import annotations

import json
import re

import jsonschema
import numpy as np
import pytest

from pagstream import records as rec
from pagstream.errors import DecodeError

from .conftest import ROOT

FOXGLOVE = ROOT / "recorders" / "foxglove"

EXAMPLES = {
    "pose": rec.Pose(1_500_000_000, (0.1, -0.2, 0.3), (0.0, 0.0, 0.6, 0.8), "base_link"),
    "poses": rec.PoseBatch([1, 2, 3], [[0.0, 0.0, 0.0], [0.001, 0, 0], [0.002, 0, 0]], None, "world"),
    "transition": rec.Transition(7, "reach"),
    "wrench": rec.Wrench(9, (1.0, 2.0, 3.0), (0.1, 0.2, 0.3)),
    "outcome": rec.Outcome(11, "failure", "+x-y"),
    "grammar": rec.Symbol(13, 42, 5, "AFF", 19),
    "annotation": rec.Annotation(15, "grate", {"reach": 0.25, "grate": 0.75}, "success", 0.125, final=True),
    "log": rec.Log(17, "behavior grate", "WARNING"),
}

INVALID = {  # payloads the schema refuses; the parser must refuse them too
    "pose": [{"timestamp": {"sec": -1, "nsec": 0}, "pose": {"position": {"x": 0, "y": 0, "z": 0}}}],
    "poses": [{"timestamps": [], "positions": []}, {"timestamps": [{"sec": 1, "nsec": 0}], "positions": [[1, 2]]}],
    "transition": [{"timestamp": {"sec": 1, "nsec": 0}, "behavior": ""}, {"timestamp": {"sec": 1, "nsec": 0}}],
    "wrench": [{"timestamp": {"sec": 1, "nsec": 0}, "force": {"x": 1, "y": 2}, "torque": {"x": 0, "y": 0, "z": 0}}],
    "outcome": [{"timestamp": {"sec": 1, "nsec": 0}, "outcome": "maybe"}],
    "grammar": [
        {"timestamp": {"sec": 1, "nsec": 0}, "index": 0, "symbol": 1, "encoder": "AFF", "base": 20},
        {"timestamp": {"sec": 1, "nsec": 0}, "index": 0, "symbol": 1, "encoder": "XFF", "base": 19},
        {"timestamp": {"sec": 1, "nsec": 0}, "index": -1, "symbol": 1, "encoder": "FF", "base": 7},
    ],
    "annotation": [
        {"timestamp": {"sec": 1, "nsec": 0}, "behavior": "a", "behavior_scores": {}, "outcome": "success",
         "outcome_score": 0.5, "final": "yes"},
        {"timestamp": {"sec": 1, "nsec": 0}, "behavior": "a", "behavior_scores": {"a": "high"}, "outcome": "success",
         "outcome_score": 0.5},
    ],
    "log": [{"timestamp": {"sec": 1, "nsec": 0}, "level": 9, "message": "m", "name": "n", "file": "", "line": 0}],
}  # fmt: skip


def schema_of(record_type) -> dict:
    if record_type.SCHEMA is not None:
        return record_type.SCHEMA
    return json.loads((FOXGLOVE / f"{record_type.SCHEMA_NAME}.json").read_text())


def test_every_stream_has_a_record_and_an_example():
    assert set(rec.RECORDS) == set(EXAMPLES) == set(INVALID)
    assert set(rec.INPUT_STREAMS) | set(rec.OUTPUT_STREAMS) == set(rec.RECORDS)


@pytest.mark.parametrize("stream", sorted(EXAMPLES))
def test_builder_output_validates_and_parses_back_to_the_same_record(stream):
    r = EXAMPLES[stream]
    payload = r.to_json()
    jsonschema.validate(payload, schema_of(type(r)))
    back = rec.parse(stream, rec.dumps(payload))
    assert back == r
    assert rec.schema_name(stream) == type(r).SCHEMA_NAME


@pytest.mark.parametrize("stream", sorted(INVALID))
def test_the_parser_refuses_what_the_schema_refuses(stream):
    schema = schema_of(rec.RECORDS[stream])
    for payload in INVALID[stream]:
        with pytest.raises(jsonschema.ValidationError):
            jsonschema.validate(payload, schema)
        with pytest.raises(DecodeError):
            rec.parse(stream, rec.dumps(payload))


def test_timestamps_beyond_int64_nanoseconds_are_refused():
    with pytest.raises(DecodeError, match="int64"):
        rec.Pose.from_json(
            {"timestamp": {"sec": 2**62, "nsec": 0}, "pose": {"position": {"x": 0.0, "y": 0.0, "z": 0.0}}}
        )
    big = rec.Pose.from_json(
        {"timestamp": {"sec": 9_000_000_000, "nsec": 0}, "pose": {"position": {"x": 0, "y": 0, "z": 0}}}
    )
    assert big.t_ns == 9_000_000_000 * 10**9


def test_robot_names_follow_one_rule_everywhere():
    assert rec.robot_name("XX+r0.4338") == "XX_r0_4338"
    assert len(rec.robot_name("a" * 500)) == rec.MAX_ROBOT_NAME
    assert rec.split_topic("/pag/cell1-arm_2/pose") == ("cell1-arm_2", "pose")
    for bad in ("pag/a.b/pose", "pag/" + "a" * 65 + "/pose", "pag//pose", "other/r/pose", "pag/r1\n/pose"):
        with pytest.raises(DecodeError):
            rec.split_topic(bad)


def test_a_batch_is_its_poses():
    b = EXAMPLES["poses"]
    assert [p.t_ns for p in b.poses()] == [1, 2, 3] and np.array_equal(b.quat, np.tile([0, 0, 0, 1.0], (3, 1)))


@pytest.mark.parametrize("cls", [rec.Pose, rec.Wrench, rec.PoseBatch])
def test_the_typed_parser_gives_what_the_dict_parser_gives(cls):
    """``from_bytes`` (the live path's typed decoding) returns the record, or raises the error,
    that ``from_json(loads(...))`` gives, for well-formed and mangled payloads alike: wrong types,
    missing fields, out-of-range and beyond-int64 stamps, NaN tokens, ints for floats, garbage,
    (batches) rows of the wrong length or count. ``Wrench.check_bytes`` says yes only to a wrench
    ``from_bytes`` accepts."""
    import random

    def outcome(parse, data: bytes):
        try:
            r = parse(data)
        except DecodeError as err:
            return "error", str(err)
        if cls is rec.PoseBatch:  # arrays (NaN included) compared by their text
            return "ok", repr((r.t_ns.tolist(), r.xyz.tolist(), r.quat.tolist(), r.frame_id))
        return "ok", r

    batch = rec.PoseBatch([1, 2, 3], [[0.1, -0.2, 0.3]] * 3, [[0.0, 0.0, 0.6, 0.8]] * 3, "world")
    example = (batch if cls is rec.PoseBatch else EXAMPLES[cls.STREAM]).to_json()
    paths = [p for p in _leaf_paths(example) if p[0] != "frame_id" or cls is not rec.Wrench]
    values = [0, 1, -1, 1.5, True, None, "a", 10**20, 2**63, 9_000_000_000, 8_999_999_999, 999_999_999, 10**9, [], {}]
    values += [[1.0, 2.0, 3.0], [1, 2, 3, 4], [[0.5, 0.5, 0.5]]]
    rng = random.Random(0)
    n_ok = 0
    for _ in range(3000):
        d = json.loads(json.dumps(example))
        for _ in range(rng.randint(0, 2)):
            *head, last = rng.choice(paths)
            node = d
            for k in head:
                node = node[k] if isinstance(node, dict | list) and k in _keys(node) else None
            if isinstance(node, dict | list) and last in _keys(node):
                if rng.random() < 0.2:
                    node.pop(last)
                else:
                    node[last] = json.loads(json.dumps(rng.choice(values)))
        data = json.dumps(d).encode()
        if rng.random() < 0.05:
            data = data.replace(b"0.1", b"NaN", 1)
        if rng.random() < 0.02:
            data = data[: len(data) // 2]
        got = outcome(cls.from_bytes, data)
        assert got == outcome(lambda b: cls.from_json(rec.loads(b)), data), data
        n_ok += got[0] == "ok"
        if cls is rec.Wrench and rec.Wrench.check_bytes(data):
            assert got[0] == "ok", data
    assert 100 < n_ok < 2900  # both accepted and refused payloads were compared


def _keys(node: dict | list) -> range | dict:
    return range(len(node)) if isinstance(node, list) else node


def _leaf_paths(d: dict, prefix: tuple = ()) -> list[tuple]:
    out = [prefix + (k,) for k in _keys(d)]
    for k in _keys(d):
        if isinstance(d[k], dict | list):
            out += _leaf_paths(d[k], prefix + (k,))
    return out


@pytest.mark.parametrize("value", ["1e308", "NaN", "Infinity", "-2e9"])
def test_a_wrench_beyond_the_limit_or_not_finite_is_refused_by_both_parsers(value):
    """An absurd wrench value is an invalid message (counted live, one line offline), not a number that
    turns the kind model's sums into inf for the rest of the run."""
    data = json.dumps(EXAMPLES["wrench"].to_json(), separators=(",", ":")).encode()
    data = re.sub(rb'"force":\{"x":[^,]+', b'"force":{"x":' + value.encode(), data)
    for parse in (rec.Wrench.from_bytes, lambda b: rec.Wrench.from_json(rec.loads(b))):
        with pytest.raises(DecodeError, match=r"force\.x must be a finite number within"):
            parse(data)
    assert rec.Wrench.from_bytes(data.replace(value.encode(), b"1e9", 1)).force[0] == 1e9
