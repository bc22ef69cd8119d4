"""`pagstream review` and the Rerun sink, read back from real .rrd files."""

import json
import logging
import subprocess
from collections import Counter

import numpy as np
import pytest
from rerun.chunk import RrdReader

from pagstream import Run, encode, records
from pagstream.analyzers.processes import free_port, wait_listening
from pagstream.analyzers.rerun_sink import RerunSink, RerunTarget, entity_name
from pagstream.analyzers.review import rerun_binary, review
from pagstream.cli import main
from pagstream.codemap import codemap_image, symbol_palette
from pagstream.pipeline import RobotPipeline, analyze_run
from pagstream.recorders.mcap_io import write_run
from pagstream.recorders.sources import read_run, read_runs

from .conftest import REAL_SUCCESS
from .rrd import file_sink, ns, rows, store

S02 = "/robots/20121127-HIROSA-S-02"


@pytest.fixture(scope="module")
def demo_rrd(demo):
    return demo[0]


def test_demo_rrd_has_both_timelines_and_every_run(demo_rrd, bundled):
    s = store(demo_rrd)
    names = s.schema().column_names()
    assert "time" in names and "sample" in names
    for p in bundled:
        run = read_run(p)
        assert any(c.startswith(f"/robots/{entity_name(run.run_id)}/position/x:") for c in names), run.run_id


def test_grammar_rows_are_the_encode_symbols_at_their_completing_samples(demo_rrd, capsys):
    s = store(demo_rrd)
    assert main(["encode", str(REAL_SUCCESS), "--json"]) == 0
    (enc,) = json.loads(capsys.readouterr().out)
    sym = rows(s, f"{S02}/grammar/symbol")
    assert sym.num_rows == len(enc["symbols"])
    assert [v[0] for v in sym.column(f"{S02}/grammar/symbol:Scalars:scalars").to_pylist()] == enc["symbols"]
    assert ns(sym) == enc["time_ns"]
    assert sym.column("sample").to_pylist() == enc["sample"]
    text = rows(s, f"{S02}/grammar/text")
    assert text.num_rows == len(enc["symbols"]) and text.column(f"{S02}/grammar/text:TextLog:text")[0].as_py()[
        0
    ].startswith("#0 ")


def test_truth_position_wrench_and_codemap_rows(demo_rrd, bundled):
    s = store(demo_rrd)
    run = read_run(REAL_SUCCESS)
    truth = rows(s, f"{S02}/behavior/truth")
    assert truth.num_rows == len(run.transitions) == 4
    assert [v[0] for v in truth.column(f"{S02}/behavior/truth:TextLog:text").to_pylist()] == [
        f"{b} starts" for _, b in run.transitions
    ]
    assert ns(truth) == [t for t, _ in run.transitions]
    for axis in "xyz":
        pos = rows(s, f"{S02}/position/{axis}")
        assert pos.num_rows == run.t.size
    x = rows(s, f"{S02}/position/x")
    assert ns(x) == run.t.tolist() and x.column("sample").to_pylist() == list(range(run.t.size))
    assert np.allclose([v[0] for v in x.column(f"{S02}/position/x:Scalars:scalars").to_pylist()], run.xyz[:, 0])
    assert rows(s, f"{S02}/wrench/fz").num_rows == run.wrench_t.size
    traj = rows(s, f"{S02}/trajectory")
    assert traj.num_rows == run.t.size
    cm = s.reader(index=None, contents="/codemap").to_arrow_table()
    fmt = cm.column("/codemap:Image:format").to_pylist()[0][0]
    assert fmt["height"] == len(bundled)
    legend = s.reader(index=None, contents="/codemap/rows").to_arrow_table()
    lines = legend.column("/codemap/rows:TextDocument:text").to_pylist()[0][0].splitlines()
    assert len(lines) == len(bundled)
    outcomes = [ln.rsplit("(", 1)[1].rstrip(")") for ln in lines]
    assert outcomes == sorted(outcomes, key=lambda o: o != "success"), "successes first, then failures"


def test_codemap_image_is_one_row_per_run_coloured_by_symbol():
    rows_ = [np.array([1, 1, 7, 2]), np.array([3])]
    img = codemap_image(rows_, 19)
    pal = symbol_palette(19)
    assert img.shape == (2, 4, 3) and img.dtype == np.uint8
    assert (img[0, 2] == pal[7]).all() and (img[1, 1:] == 0).all()
    assert len({tuple(c) for c in pal}) == 19, "every symbol has its own colour"


def _variant(tmp_path, **changes) -> str:
    run = read_run(REAL_SUCCESS)
    for k, v in changes.items():
        setattr(run, k, v(run) if callable(v) else v)
    p = tmp_path / "variant.mcap"
    write_run(run, p)
    return str(p)


def test_run_without_wrench_and_without_transitions(tmp_path):
    path = _variant(tmp_path, wrench=None, wrench_t=None, transitions=[])
    out = tmp_path / "plain.rrd"
    rep = review([path], targets=[RerunTarget("save", str(out))])
    assert rep.warnings == {}
    s = store(out)
    names = s.schema().column_names()
    assert not any("/wrench/" in c for c in names) and not any("/behavior/truth" in c for c in names)
    run = read_run(path)
    ent = f"/robots/{rep.entities[0]}"
    assert rows(s, f"{ent}/grammar/symbol").num_rows == run.encode().symbol.size
    colors = rows(s, f"{ent}/trajectory").column(f"{ent}/trajectory:Points3D:colors").to_pylist()
    assert len({c[0] for c in colors}) == 1, "no transitions: one neutral colour"


def test_nan_samples_are_refused_once_counted_and_skipped_by_the_grammar(tmp_path):
    run = read_run(REAL_SUCCESS)
    nan_at = [50, 51, 3000]
    xyz = run.xyz.copy()
    xyz[nan_at] = np.nan
    # NaN is not JSON: a recording cannot carry it, so the pipeline is fed a Run directly
    bad = Run(robot="r", run_id="nan-run", t=run.t, xyz=xyz, transitions=run.transitions)
    result = analyze_run(bad, RobotPipeline())
    assert result.faults == {"nonfinite": 3, "jump": 1}
    out = tmp_path / "nan.rrd"
    sink = file_sink(out, "nan")
    sink.log_run("r", bad, result)
    sink.close()
    assert sink.warnings == {}
    s = store(out)
    x = rows(s, "/robots/r/position/x")
    assert x.num_rows == run.t.size - 3, "the refused poses are not drawn"
    vals = [v[0] for v in x.column("/robots/r/position/x:Scalars:scalars").to_pylist()]
    assert not np.isnan(vals).any() and x.column("sample").to_pylist() == list(range(run.t.size - 3))
    assert rows(s, "/robots/r/grammar/symbol").num_rows == encode(np.delete(run.xyz, nan_at, 0)).symbol.size


def test_a_bad_value_is_a_warning_not_a_crash(tmp_path, caplog):
    sink = file_sink(tmp_path / "bad.rrd", "bad")
    with caplog.at_level(logging.WARNING):
        for i in range(3):
            sink.log_symbol("r", i, i, i, symbol=500, base=19)  # no such symbol
        sink.log_symbol("r", 3, 3, 3, symbol=2, base=19)
    sink.close()
    assert sink.warnings == {"grammar": 3}
    assert sum("rerun: grammar failed" in r.message for r in caplog.records) == 1, "logged once per kind"
    assert rows(store(tmp_path / "bad.rrd"), "/robots/r/grammar/symbol").num_rows == 1


def test_live_rows_give_the_same_rows_as_columns(tmp_path):
    run = read_run(REAL_SUCCESS)
    g = run.encode()
    out = tmp_path / "live.rrd"
    sink = file_sink(out, "live")
    k = 0
    tr = list(run.transitions)
    for i in range(run.t.size):
        while tr and tr[0][0] <= run.t[i]:
            sink.log_transition("hiro", i, tr[0][0], tr.pop(0)[1])
        sink.log_pose("hiro", i, run.t[i], run.xyz[i])
        while k < g.symbol.size and g.sample[k] == i:
            sink.log_symbol("hiro", i, g.time[k], k, int(g.symbol[k]), 19)
            k += 1
        if i % 500 == 0:
            sink.log_annotation(
                "hiro", i, records.Annotation(int(run.t[i]), "approach", {"approach": 0.9}, "success", 0.8)
            )
    sink.close()
    s = store(out)
    sym = rows(s, "/robots/hiro/grammar/symbol")
    assert ns(sym) == g.time.tolist() and sym.column("sample").to_pylist() == g.sample.tolist()
    assert rows(s, "/robots/hiro/position/z").num_rows == run.t.size
    assert rows(s, "/robots/hiro/behavior/truth").num_rows == 4
    assert rows(s, "/robots/hiro/behavior/predicted").num_rows == 1  # logged when it changes only
    assert rows(s, "/robots/hiro/outcome/score").num_rows == len(range(0, run.t.size, 500))


def test_a_robot_dropped_and_back_starts_its_run_time_at_zero(tmp_path):
    """An evicted robot that comes back starts afresh (grammar index 0): in Rerun too."""
    out = tmp_path / "live.rrd"
    sink = file_sink(out, "live")
    for start in (10, 50):  # the robot's clock in s: dropped between its two runs, no final call
        for i in range(5):
            sink.log_pose("r", i, start * 10**9 + i * 10**7, (0.0, 0.0, 0.01 * i))
        sink.forget_robot("r")
    sink.close()
    z = rows(store(out), "/robots/r/position/z", index="time")
    assert ns(z, "run_time") == [i * 10**7 for i in range(5)] * 2


def _listening(port: int, proc: subprocess.Popen, timeout: float = 30.0) -> None:
    if wait_listening(port, proc, timeout):
        return
    raise AssertionError(f"the Rerun proxy never listened on 127.0.0.1:{port} (exit {proc.poll()})")


@pytest.mark.parametrize("viewer", ["absent", "vanishes"])
def test_viewer_that_is_absent_or_vanishes_is_reported_and_the_file_is_still_written(
    tmp_path, viewer, monkeypatch, capsys
):
    port = free_port()
    url = f"rerun+http://127.0.0.1:{port}/proxy"
    proxy = None
    if viewer == "vanishes":
        rerun = [rerun_binary(), "--bind", "127.0.0.1", "--port", str(port), "--serve-grpc"]
        proxy = subprocess.Popen(
            [*rerun, "--save", str(tmp_path / "p.rrd")], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
        )
        log_run = RerunSink.log_run

        def vanish_then_log(self, *args, **kwargs):
            if proxy.poll() is None:  # connected: the viewer goes away while the review is logging
                proxy.terminate()
                proxy.wait(10)
            return log_run(self, *args, **kwargs)

        monkeypatch.setattr(RerunSink, "log_run", vanish_then_log)
    out = tmp_path / "local.rrd"
    recordings = [str(REAL_SUCCESS), str(REAL_SUCCESS.parent / "XX.mcap")]
    spelling = ["--connect", url] if viewer == "absent" else ["--rerun", f"connect:{url}"]  # both spellings
    try:
        if proxy is not None:
            _listening(port, proxy)
        code = main(["review", *recordings, *spelling, "-o", str(out)])
    finally:
        if proxy is not None and proxy.poll() is None:
            proxy.kill()
            proxy.wait(10)
    stdout, stderr = capsys.readouterr()
    assert code == 2, stderr
    assert proxy is None or proxy.returncode is not None
    assert f"wrote {out}" in stdout and "sent to" not in stdout, "never claims what did not happen"
    (line,) = [ln for ln in stderr.splitlines() if ln.startswith("pagstream: error:")]
    assert f"the Rerun viewer at {url} did not get the data" in line
    s = store(out)
    runs = read_runs(REAL_SUCCESS)
    assert rows(s, f"{S02}/position/x").num_rows == runs[0].t.size, "the local file is complete"


def test_live_analysis_whose_viewer_is_absent_says_so_and_exits_2_after_its_stats(tmp_path, capsys):
    url = f"rerun+http://127.0.0.1:{free_port()}/proxy"
    out = tmp_path / "live.rrd"
    code = main(["analyze", "--mcap", str(REAL_SUCCESS), "--rerun", f"connect:{url}", "--rerun", f"save:{out}"])
    stdout, stderr = capsys.readouterr()
    assert code == 2, stderr
    assert json.loads(stdout.strip().splitlines()[-1])["stats"]["totals"]["runs"] == 1, "the analysis went on"
    (line,) = [ln for ln in stderr.splitlines() if ln.startswith("pagstream: error:")]
    assert f"the Rerun viewer at {url} did not get the data" in line
    assert rows(store(out), "/robots/hiro/position/x").num_rows == read_run(REAL_SUCCESS).t.size, "the file is whole"


def test_demo_rrd_carries_the_classifier_annotations(demo_rrd):
    s = store(demo_rrd)
    run = read_run(REAL_SUCCESS)
    n = run.encode().symbol.size
    for b in ("approach", "rotation", "insertion", "mating"):
        assert rows(s, f"{S02}/behavior/score/{b}").num_rows == n
    score = rows(s, f"{S02}/outcome/score")
    assert score.num_rows == n
    pred = rows(s, f"{S02}/behavior/predicted")
    texts = [v[0] for v in pred.column(f"{S02}/behavior/predicted:TextLog:text").to_pylist()]
    assert texts[0] == "approach"
    assert all(a != b for a, b in zip(texts, texts[1:], strict=False)), "logged on change only"
    final = rows(s, f"{S02}/outcome/predicted").column(f"{S02}/outcome/predicted:TextLog:text").to_pylist()
    assert final[-1][0].startswith("final: success")


def test_old_rerun_spellings_still_work_with_a_deprecation_warning(capsys):
    from pagstream.cli import build_parser

    args = build_parser("review").parse_args(
        ["review", "r.mcap", "--connect", "rerun+http://127.0.0.1:1/proxy", "--spawn", "--serve-web", "9090"]
    )
    assert args.rerun == ["connect:rerun+http://127.0.0.1:1/proxy", "spawn", "serve-web:9090"]
    err = capsys.readouterr().err
    assert "--connect is deprecated; use --rerun connect:rerun+http://127.0.0.1:1/proxy" in err
    assert "--spawn is deprecated; use --rerun spawn" in err and "--serve-web is deprecated" in err


def blueprints(path) -> list[set[str]]:
    """Every blueprint a .rrd carries, each as the set of its views' contents."""
    r = RrdReader(path)
    out = []
    for entry in r.blueprints():
        queries = set()
        for c in r.stream(store=entry):
            b = c.to_record_batch()
            if "ViewContents:query" in b.column_names:
                queries.update(q for row in b.column("ViewContents:query").to_pylist() for q in row or [])
        out.append(queries)
    return out


def test_analyze_rerun_sends_the_review_blueprint_in_few_chunks_with_the_review_data(tmp_path):
    live, rev = tmp_path / "live.rrd", tmp_path / "review.rrd"
    assert main(["analyze", "--mcap", str(REAL_SUCCESS), "--rerun", f"save:{live}"]) == 0
    assert main(["review", str(REAL_SUCCESS), "--model", "-o", str(rev)]) == 0
    (review_layout,) = blueprints(rev)
    assert "/robots/hiro/trajectory" in review_layout and "/robots/hiro/grammar/text" in review_layout
    assert review_layout in blueprints(live), "the live file carries the review's layout, naming the robot"
    chunks = Counter(c.entity_path for c in RrdReader(live).stream() if c.entity_path.startswith("/robots/"))
    assert max(chunks.values()) <= 2 and sum(chunks.values()) <= 2 * len(chunks), chunks  # was 13 per pose entity
    a, b = store(live), store(rev)
    for e in ("position/x", "wrench/fz", "grammar/symbol", "behavior/score/insertion", "outcome/score"):
        ent = f"/robots/hiro/{e}"
        got, want = rows(a, ent), rows(b, ent)
        col = next(c for c in want.column_names if c.startswith(ent + ":"))
        assert got.num_rows == want.num_rows > 0, e
        assert ns(got) == ns(want) and got.column("sample").to_pylist() == want.column("sample").to_pylist(), e
        assert ns(got, "run_time") == ns(want, "run_time") and ns(got, "run_time")[0] >= 0, e  # runs overlay live too
        assert got.column(col).to_pylist() == want.column(col).to_pylist(), e
    pos = "/robots/hiro/trajectory:Points3D:positions"
    assert (
        rows(a, "/robots/hiro/trajectory").column(pos).to_pylist()
        == rows(b, "/robots/hiro/trajectory").column(pos).to_pylist()
    )


def test_behavior_colours_follow_the_name_across_tasks_and_differ_within_one():
    from pagstream.codemap import behavior_palette

    tasks = [["hover"], ["press", "retract"], ["hover", "descend", "press"], ["reach", "grasp", "lift", "carry"]]
    pals = [behavior_palette(t) for t in tasks]
    assert pals[0]["hover"] == pals[2]["hover"] and pals[1]["press"] == pals[2]["press"]
    many = [f"phase {i}" for i in range(18)]
    assert len(set(behavior_palette(many).values())) == 19, "18 names, 18 colours, and grey for none"
    assert all(p[""] == (150, 150, 150) and p[""] not in [c for n, c in p.items() if n] for p in pals)
