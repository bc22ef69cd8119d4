"""Every message pagstream writes validates against its schema: Foxglove's own for foxglove.*."""

import json
import time

import jsonschema
from mcap.reader import make_reader

from pagstream.analyzers.processes import free_port
from pagstream.cli import main
from pagstream.recorders.mcap_io import FOXGLOVE_SCHEMAS

from .conftest import REAL_SUCCESS, RECORDINGS
from .proc import finish, run, start, wait_line

OFFICIAL = {p.stem: json.loads(p.read_text()) for p in FOXGLOVE_SCHEMAS.glob("foxglove.*.json")}


def validate_file(path) -> dict[str, int]:
    """Validate every message; returns messages checked per schema name."""
    seen: dict[str, int] = {}
    validators: dict[int, jsonschema.protocols.Validator] = {}
    with open(path, "rb") as f:
        for schema, channel, m in make_reader(f).iter_messages(log_time_order=False):
            assert schema.encoding == "jsonschema" and channel.message_encoding == "json"
            if schema.id not in validators:
                embedded = json.loads(schema.data)
                if schema.name.startswith("foxglove."):
                    assert embedded == OFFICIAL[schema.name], "the file embeds Foxglove's published schema"
                cls = jsonschema.validators.validator_for(embedded)
                cls.check_schema(embedded)
                validators[schema.id] = cls(embedded)
            validators[schema.id].validate(json.loads(m.data))
            seen[schema.name] = seen.get(schema.name, 0) + 1
    return seen


def test_vendored_schemas_are_foxglove_s():
    assert set(OFFICIAL) == {"foxglove.PoseInFrame", "foxglove.Log"}
    assert all("foxglove-sdk" in s["$comment"] for s in OFFICIAL.values())


def test_every_topic_pagstream_writes_validates(tmp_path):
    seen = validate_file(REAL_SUCCESS)  # a bundled recording, every message
    assert seen["foxglove.PoseInFrame"] == 6659 and {"pag.Transition", "pag.Wrench", "pag.Outcome"} <= set(seen)
    assert main(["analyze", "--mcap", str(RECORDINGS / "XX.mcap"), "--record", str(tmp_path / "an.mcap")]) == 0
    seen = validate_file(tmp_path / "an.mcap")
    assert {"pag.Symbol", "pag.Annotation", "foxglove.Log", "foxglove.PoseInFrame"} <= set(seen)
    assert main(["encode", str(REAL_SUCCESS), "-o", str(tmp_path / "enc.mcap")]) == 0
    assert "pag.Symbol" in validate_file(tmp_path / "enc.mcap")
    # and what `record` writes from zenoh
    ep = f"tcp/127.0.0.1:{free_port()}"
    rec = start("record", "-o", str(tmp_path / "rec.mcap"), "--listen", ep)
    try:
        wait_line(rec, "recording")
        assert run("replay", str(RECORDINGS / "XX.mcap"), "--rate", "0", "--connect", ep).returncode == 0
        time.sleep(0.5)
    finally:
        code, _, err = finish(rec)
    assert code == 0, err
    assert validate_file(tmp_path / "rec.mcap")["foxglove.PoseInFrame"] == 683


def test_the_log_channel_carries_grammar_and_annotations(tmp_path):
    assert main(["analyze", "--mcap", str(RECORDINGS / "XX.mcap"), "--record", str(tmp_path / "an.mcap")]) == 0
    with open(tmp_path / "an.mcap", "rb") as f:
        logs = [json.loads(m.data) for _, ch, m in make_reader(f).iter_messages(topics=["/pag/hiro/log"])]
    assert sum(m["message"].startswith("grammar #") for m in logs) == 27
    assert logs[-1]["message"].startswith("run 1 ends: outcome") and logs[-1]["level"] in (2, 3)
