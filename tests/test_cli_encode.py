"""`pagstream encode`, `demo`, `bench`, `--help`, and the core's independence from the adapters."""

import json
import subprocess
import sys

import numpy as np
import pytest

from pagstream import encode, segment_grammar
from pagstream.cli import build_parser, main
from pagstream.recorders.mcap_io import iter_messages, read_metadata
from pagstream.recorders.sources import read_run

from .conftest import REAL_SUCCESS, ROOT


def test_encode_json_matches_the_library_and_segments_follow_transitions(capsys):
    assert main(["encode", str(REAL_SUCCESS), "--encoder", "ff", "--base", "91", "--json"]) == 0
    (out,) = json.loads(capsys.readouterr().out)
    run = read_run(REAL_SUCCESS)
    g = encode(run.xyz, "ff", 91, t=run.t)
    assert out["symbols"] == g.symbol.tolist() and out["time_ns"] == g.time.tolist()
    assert [s["behavior"] for s in out["segments"]] == ["approach", "rotation", "insertion", "mating"]
    assert sum(len(s["symbols"]) for s in out["segments"]) == len(out["symbols"])
    starts = [s["start_ns"] for s in out["segments"]]
    for seg, nxt in zip(out["segments"], starts[1:] + [2**62], strict=True):
        idx = [i for i, t in enumerate(out["time_ns"]) if seg["start_ns"] <= t < nxt]
        assert seg["symbols"] == [out["symbols"][i] for i in idx]
    assert out["stats"]["jumps"] == 1 and out["encoder"] == "FF" and out["base"] == 91


def test_encode_text_prints_one_line_per_behavior(capsys):
    assert main(["encode", str(REAL_SUCCESS)]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert "AFF/DCC19" in lines[0] and "1 jumps" in lines[0]
    assert [ln.split()[0] for ln in lines[1:]] == ["approach", "rotation", "insertion", "mating"]


def test_encode_output_adds_the_grammar_channel_and_keeps_everything_else(tmp_path):
    dest = tmp_path / "with-grammar.mcap"
    assert main(["encode", str(REAL_SUCCESS), "-o", str(dest)]) == 0
    before: dict[str, int] = {}
    for m in iter_messages(REAL_SUCCESS):
        before[m.topic] = before.get(m.topic, 0) + 1
    after: dict[str, int] = {}
    grammar = []
    for m in iter_messages(dest):
        after[m.topic] = after.get(m.topic, 0) + 1
        if m.topic == "/pag/hiro/grammar":
            assert m.schema == "pag.Symbol"
            grammar.append((m.log_time, json.loads(m.data)))
    run = read_run(REAL_SUCCESS)
    g = run.encode("aff", 19)
    assert after.pop("/pag/hiro/grammar") == g.symbol.size
    assert after == before
    assert [d["symbol"] for _, d in grammar] == g.symbol.tolist()
    assert [d["index"] for _, d in grammar] == list(range(g.symbol.size))
    assert [t for t, _ in grammar] == g.time.tolist()
    assert {d["encoder"] for _, d in grammar} == {"AFF"} and {d["base"] for _, d in grammar} == {19}
    assert dict(read_metadata(dest))["pag.run"] == dict(read_metadata(REAL_SUCCESS))["pag.run"]


def test_bad_recording_is_one_line_and_exit_2(tmp_path, capsys):
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"this is not mcap" * 10)
    assert main(["encode", str(junk)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(junk) in err[0] and err[0].startswith("pagstream: error:")
    assert main(["encode", str(tmp_path / "missing.mcap")]) == 2
    assert "no such file" in capsys.readouterr().err


def test_demo_summarises_every_bundled_run(bundled, demo):
    out = demo[1]
    for p in bundled:
        assert read_run(p).run_id in out


def test_segments_cover_every_symbol_once():
    run = read_run(REAL_SUCCESS)
    g = run.encode()
    segs = segment_grammar(g, run.transitions)
    assert [b for b, _, _ in segs] == [b for _, b in run.transitions]
    assert np.array_equal(np.concatenate([s for _, _, s in segs]), g.symbol)


def _commands(parser, prefix=()):
    for action in parser._actions:
        if action.__class__.__name__ == "_SubParsersAction":
            for name, sub in action.choices.items():
                yield (*prefix, name)
                yield from _commands(sub, (*prefix, name))


@pytest.mark.parametrize("cmd", [(), *_commands(build_parser())], ids=lambda c: " ".join(c) or "top")
def test_every_command_has_help_with_an_example(cmd, capsys):
    with pytest.raises(SystemExit) as e:
        main([*cmd, "--help"])
    assert e.value.code == 0
    out = capsys.readouterr().out
    assert "usage: pagstream" in out
    if cmd and cmd != ("import",):
        assert "Example: pagstream" in out


def test_console_script_runs():
    bin_ = ROOT / ".venv" / "bin" / "pagstream"
    exe = [str(bin_)] if bin_.exists() else [sys.executable, "-m", "pagstream"]
    r = subprocess.run([*exe, "--version"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and r.stdout.startswith("pagstream ")


def test_bench_prints_ratios_against_the_floor(capsys):
    assert main(["bench", str(REAL_SUCCESS), "--quick", "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    for n in ("ff", "aff"):
        assert res[f"{n}_batch_vs_floor"] > 0 and res[f"{n}_chunk64_vs_batch"] > 0
    assert res["samples"] == read_run(REAL_SUCCESS).t.size
    assert res["rolling_symbols"] == read_run(REAL_SUCCESS).encode().symbol.size and res["rolling_vs_encode"] > 0
