"""Bad input and unusable outputs, command by command, as real processes: one line
(``pagstream: error: ...`` naming the file or folder), exit code 2, never a traceback, and nothing
good lost (a recording cut short by a full disk keeps every complete chunk; an output that fails
never replaces the file that was there)."""

from __future__ import annotations

import contextlib
import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from pagstream.analyzers.processes import free_port
from pagstream.recorders.mcap_io import McapRecordWriter, iter_messages, read_metadata
from pagstream.recorders.sources import read_run

from .conftest import HIRO_FIXTURES, RECORDINGS, ROOT
from .proc import call, finish, start, wait_line

REC = RECORDINGS / "XX.mcap"
REAL = RECORDINGS / "20121127-HIROSA-S-02.mcap"
SIM_TRIAL = HIRO_FIXTURES / "sim_failure" / "XX+r0.4338"
REAL_TRIAL = HIRO_FIXTURES / "real_failure" / "20160930-HIRO_ERROR-06"

# Runs a pagstream command as a process whose files may not grow past argv[1] bytes: writes beyond
# that fail with EFBIG, as on a full disk (SIGXFSZ, which would kill the process, is ignored).
FULL_DISK = """
import os, resource, signal, sys
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
resource.setrlimit(resource.RLIMIT_FSIZE, (int(sys.argv[1]), int(sys.argv[1])))
os.execv(sys.executable, [sys.executable, "-m", "pagstream", *sys.argv[2:]])
"""


def pag(*args: str, timeout: float = 60.0, limit: int | None = None) -> subprocess.CompletedProcess:
    pre = [sys.executable, "-c", FULL_DISK, str(limit)] if limit else [sys.executable, "-m", "pagstream"]
    return subprocess.run([*pre, *map(str, args)], cwd=ROOT, capture_output=True, text=True, timeout=timeout)


def one_error(p: subprocess.CompletedProcess | tuple, *needles: str) -> str:
    """The single ``pagstream: error:`` line of a command that failed as it should; it holds ``needles``."""
    code, err = (p.returncode, p.stderr) if isinstance(p, subprocess.CompletedProcess) else (p[0], p[2])
    assert "Traceback" not in err, err
    lines = [ln for ln in err.splitlines() if ln.startswith("pagstream: error:")]
    assert code == 2 and len(lines) == 1, (code, err)
    for n in needles:
        assert n in lines[0], (n, lines[0])
    return lines[0]


@contextlib.contextmanager
def tmpfs(path: Path, *options: str):
    """A small tmpfs at ``path`` (root only); skips the test where mounting is not possible."""
    path.mkdir()
    opts = ",".join(("size=2m", *options))
    if subprocess.run(["mount", "-t", "tmpfs", "-o", opts, "tmpfs", str(path)], capture_output=True).returncode:
        pytest.skip("cannot mount a tmpfs here")
    try:
        yield path
    finally:
        subprocess.run(["umount", "-l", str(path)], capture_output=True)


def no_partial_files(folder: Path) -> None:
    assert not [p.name for p in folder.rglob("*") if ".partial" in p.name or p.name.endswith(".check")]


# -- 1. unwritable outputs ------------------------------------------------------------------------
def _hiro_in(tmp_path: Path) -> Path:
    src = tmp_path / "hiro"
    shutil.copytree(SIM_TRIAL, src / "sim_failure" / SIM_TRIAL.name)
    return src


OUTPUTS = {
    # command -> (arguments before the output, the output argument as a format of the output path)
    "encode": (["encode", REC], ["-o", "{}"]),
    "import": (["import", "hiro", "{hiro}", "-q"], ["-o", "{}"]),
    "review": (["review", REC], ["-o", "{}"]),
    "review-rerun-save": (["review", REC], ["--rerun", "save:{}"]),
    "train": (["train", RECORDINGS, "--task", "outcome", "--no-tune"], ["-o", "{}"]),
    "evaluate-plots": (["evaluate", REC, "--model"], ["--plots", "{}"]),
    "recover": (["recover", REC], ["-o", "{}"]),
    "analyze-record": (["analyze", "--mcap", REC], ["--record", "{}"]),
}


def _unwritable(kind: str, tmp_path: Path, stack: contextlib.ExitStack) -> tuple[Path, str]:
    """A folder nobody (root included) can write into, and the words the error must say about it."""
    if kind == "file-in-the-way":
        blocker = tmp_path / "afile"
        blocker.write_text("keep me")
        return blocker, f"{blocker} is a file, not a folder"
    if kind == "proc":
        return Path("/proc"), "/proc"
    ro = stack.enter_context(tmpfs(tmp_path / "ro", "ro"))
    return ro, "read-only file system"


@pytest.mark.parametrize("kind", ["file-in-the-way", "proc", "read-only-mount"])
@pytest.mark.parametrize("command", sorted(OUTPUTS))
def test_unwritable_output_is_one_line_naming_it(tmp_path, command, kind):
    with contextlib.ExitStack() as stack:
        folder, why = _unwritable(kind, tmp_path, stack)
        before, out_arg = OUTPUTS[command]
        name = {"import": "out", "evaluate-plots": "plots", "train": "m.pagmodel"}.get(command, "x.mcap")
        out = folder / name
        hiro = _hiro_in(tmp_path) if command == "import" else None
        args = [str(a).format(hiro=hiro) for a in before] + [a.format(out) for a in out_arg]
        one_error(pag(*args), str(out), why)
    if kind == "file-in-the-way":
        assert (tmp_path / "afile").read_text() == "keep me"
    no_partial_files(tmp_path)


@pytest.mark.parametrize("kind", ["file-in-the-way", "proc"])
def test_record_to_an_unwritable_path_is_one_line_at_once(tmp_path, kind):
    with contextlib.ExitStack() as stack:
        folder, why = _unwritable(kind, tmp_path, stack)
        out = folder / "x.mcap"
        p = pag("record", "-o", out, "--listen", f"tcp/127.0.0.1:{free_port()}", "--duration", "1", timeout=30)
        one_error(p, str(out), why)
        assert "recording" not in p.stderr  # refused before listening


@pytest.mark.parametrize("command", sorted(set(OUTPUTS) - {"import", "evaluate-plots"}) + ["record"])
def test_an_output_that_is_a_device_or_fifo_is_refused_and_left_as_it_is(tmp_path, command):
    """``-o /dev/null`` or a FIFO: a file written under a hidden name would replace it, a failed
    write would remove it (as root: the system's own /dev entry)."""
    import os
    import stat

    fifo = tmp_path / "x.mcap"
    os.mkfifo(fifo)
    if command == "record":
        args = ["record", "-o", fifo, "--listen", f"tcp/127.0.0.1:{free_port()}", "--duration", "1"]
    else:
        before, out_arg = OUTPUTS[command]
        args = [*before, *(a.format(fifo) for a in out_arg)]
    p = call(*map(str, args))
    one_error((p.returncode, p.stdout, p.stderr), str(fifo), "not a regular file")
    assert stat.S_ISFIFO(os.stat(fifo).st_mode)
    no_partial_files(tmp_path)


# -- 2. a full disk -----------------------------------------------------------------------------------
def _record_until_the_disk_is_full(out: Path, limit: int | None) -> tuple[int, str, str]:
    ep = f"tcp/127.0.0.1:{free_port()}"
    args = ["record", "-o", str(out), "--listen", ep, "--duration", "60"]
    rec = (
        subprocess.Popen(
            [sys.executable, "-c", FULL_DISK, str(limit), *args],
            cwd=ROOT,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )  # fmt: skip
        if limit
        else start(*args)
    )
    rep = None
    try:
        wait_line(rec, "recording")
        rep = start("replay", *map(str, sorted(RECORDINGS.glob("*.mcap"))), "--rate", "0", "--connect", ep)
        out_text, err = rec.communicate(timeout=60)
        code = rec.returncode
    finally:
        if rec.poll() is None:
            finish(rec)
        if rep is not None:
            finish(rep, timeout=30)
    return code, out_text, err


@pytest.mark.parametrize("disk", ["file-size-limit", "tmpfs"])
def test_recorder_on_a_full_disk_stops_with_one_line_and_keeps_every_complete_chunk(tmp_path, disk):
    with contextlib.ExitStack() as stack:
        if disk == "tmpfs":
            out = stack.enter_context(tmpfs(tmp_path / "small")) / "run.mcap"
            code, stdout, err = _record_until_the_disk_is_full(out, None)
            why = "no space left on the device"
        else:
            out = tmp_path / "run.mcap"
            code, stdout, err = _record_until_the_disk_is_full(out, 2_000_000)
            why = "file too large"
        line = one_error((code, stdout, err), str(out), why, "stopped writing")
        assert "wrote" not in stdout
        kept = int(re.search(r"keeps the (\d+) messages", line).group(1))
        assert kept > 0
        # finished without a summary: readable as it is, every message whole, and recover rebuilds it
        msgs = list(iter_messages(out))
        assert len(msgs) == kept and all(json.loads(m.data) for m in msgs)
        fixed = tmp_path / "fixed.mcap"
        r = call("recover", str(out), "-o", str(fixed))  # in-process: the recorder's process was the point
        assert r.returncode == 0 and f"{kept} messages salvaged" in r.stdout, r.stderr
        assert len(list(iter_messages(fixed))) == kept


def test_a_live_analyzer_whose_recording_fills_the_disk_says_so_once_and_analyses_on(tmp_path):
    """``analyze --record`` live on a disk that fills: one warning with what the file keeps, every
    message still analysed and confirmed, the stats printed, then the error line and exit 2."""
    from .proc import last_json

    out, ep = tmp_path / "live.mcap", f"tcp/127.0.0.1:{free_port()}"
    an = subprocess.Popen(
        [sys.executable, "-c", FULL_DISK, "2000000", "analyze", "--listen", ep, "--record", str(out)],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        wait_line(an, "analyzing")
        rep = pag("replay", *sorted(RECORDINGS.glob("*.mcap")), "--rate", "0", "--expect", "1", "--connect", ep,
                  timeout=120)  # fmt: skip
    finally:
        code, stdout, err = finish(an)
    assert rep.returncode == 0, rep.stderr  # every message analysed and confirmed
    line = one_error((code, stdout, err), str(out), "file too large", "stopped writing")
    assert "internal error" not in err and err.count("stopped writing") == 2, err  # the warning, then the error
    assert last_json(stdout)["stats"]["totals"]["runs"] == 26
    kept = int(re.search(r"keeps the (\d+) messages", line).group(1))
    assert 0 < kept == len(list(iter_messages(out)))


def test_encode_and_recover_on_a_full_disk_keep_the_file_that_was_there(tmp_path):
    out = tmp_path / "copy.mcap"
    out.write_bytes(b"an older file")
    one_error(pag("encode", REAL, "-o", out, limit=20_000), str(out), "file too large", "already there is kept")
    one_error(pag("recover", REAL, "-o", out, limit=20_000), str(out), "file too large")
    assert out.read_bytes() == b"an older file"
    no_partial_files(tmp_path)


def test_import_on_a_full_disk_stops_with_one_line_and_no_half_file(tmp_path):
    src = tmp_path / "in"
    shutil.copytree(REAL_TRIAL, src / "real_failure" / REAL_TRIAL.name)
    shutil.copytree(SIM_TRIAL, src / "sim_failure" / SIM_TRIAL.name)
    out = tmp_path / "out"
    p = pag("import", "hiro", src, "-o", out, "-q", limit=150_000)  # the real trial's 230 KB do not fit
    one_error(p, str(out / f"{REAL_TRIAL.name}.mcap"), "file too large")
    assert "0 warnings, 1 errors; stopped with 2 trial folders not imported" in p.stdout
    assert not out.exists(), "no half file, and the folder made for the import is gone again"


# The .rrd cases fill the disk after the blueprint: with a limit below the blueprint's size the Rerun
# SDK (0.41) can hang inside RecordingStream.set_sinks once its file-writer thread has died.
@pytest.mark.parametrize(
    "args,path,limit",
    [
        (["review", REC, REAL, "-o", "{tmp}/r.rrd"], "r.rrd", 100_000),
        (["demo", "-o", "{tmp}/d.rrd"], "d.rrd", 100_000),
        (["train", RECORDINGS, "--task", "outcome", "--no-tune", "-o", "{tmp}/m.pagmodel"], "m.pagmodel", 4_000),
        (["evaluate", REC, "--plots", "{tmp}/plots"], "plots/codemap.png", 4_000),
    ],
    ids=["review", "demo", "train", "evaluate-plots"],
)
def test_other_outputs_on_a_full_disk_are_one_line_and_never_said_written(tmp_path, args, path, limit):
    (tmp_path / path).parent.mkdir(exist_ok=True)
    (tmp_path / path).write_bytes(b"an older file")
    p = pag(*[str(a).format(tmp=tmp_path) for a in args], limit=limit, timeout=120)
    one_error(p, str(tmp_path / path))
    assert "wrote" not in p.stdout
    assert (tmp_path / path).read_bytes() == b"an older file"
    no_partial_files(tmp_path)


@pytest.mark.parametrize(
    "args",
    [
        ["review", REC, "-o", "{}/r.rrd"],
        ["encode", REC, "-o", "{}/e.mcap"],
        ["import", "hiro", SIM_TRIAL, "-o", "{}/i"],
    ],
    ids=["review", "encode", "import"],
)
def test_an_already_full_disk_is_refused_before_any_work(tmp_path, args):
    with tmpfs(tmp_path / "full") as full:
        with open(full / "filler", "wb") as f, contextlib.suppress(OSError):
            while True:
                f.write(b"\0" * 65536)
        one_error(pag(*[str(a).format(full) for a in args]), str(full), "full disk")
        assert sorted(p.name for p in full.iterdir()) in (["filler"], ["filler", "i"])


# -- 3. HIRO folders with absurd values ----------------------------------------------------------------
def _set(name: str, line: int, column: int, value: str):
    def damage(d: Path) -> None:
        lines = (d / name).read_text().splitlines()
        cells = lines[line - 1].split()
        cells[column] = value
        lines[line - 1] = "\t".join(cells)
        (d / name).write_text("\n".join(lines) + "\n")

    return damage


def _states(*values: str):
    return lambda d: (d / "R_State.dat").write_text("\n".join(values) + "\n")


HIRO_DAMAGE = {
    # name -> (damage, file named, words of the warning, poses and wrench rows lost)
    "state-nan": (_states("0.0", "nan"), "R_State.dat", "rotation at nan s (line 2)", 0, 0),
    "state-inf": (_states("0.0", "inf"), "R_State.dat", "rotation at inf s", 0, 0),
    "state-1e300": (_states("0.0", "1e300"), "R_State.dat", "rotation at 1e+300 s", 0, 0),
    "state-1e20": (_states("0.0", "1e20"), "R_State.dat", "rotation at 1e+20 s", 0, 0),
    "state-negative": (_states("0.0", "-5"), "R_State.dat", "rotation at -5 s", 0, 0),
    "state-backwards": (_states("0.0", "3", "1"), "R_State.dat", "before the start of rotation", 0, 0),
    "pos-1e300": (
        _set("R_CartPos.dat", 100, 1, "1e300"),
        "R_CartPos.dat",
        "beyond +-100000 (first at line 100) dropped",
        1,
        0,
    ),  # noqa: E501
    "pos-time-1e20": (_set("R_CartPos.dat", 100, 0, "1e20"), "R_CartPos.dat", "1 rows with a time outside", 1, 0),
    "pos-time-backwards": (_set("R_CartPos.dat", 100, 0, "0.1"), "R_CartPos.dat", "out of order", 1, 0),
    "pos-time-negative": (_set("R_CartPos.dat", 1, 0, "-3"), "R_CartPos.dat", "time outside", 1, 0),
    "pos-nan": (_set("R_CartPos.dat", 5, 2, "nan"), "R_CartPos.dat", "non-numbers", 1, 0),
    "torques-1e300": (_set("R_Torques.dat", 100, 3, "1e300"), "R_Torques.dat", "forces or torques beyond", 0, 1),
    "torques-time-1e20": (_set("R_Torques.dat", 100, 0, "1e20"), "R_Torques.dat", "time outside", 0, 1),
    "torques-time-backwards": (_set("R_Torques.dat", 200, 0, "0.1"), "R_Torques.dat", "out of order", 0, 1),
    "torques-nan": (_set("R_Torques.dat", 7, 4, "inf"), "R_Torques.dat", "non-numbers", 0, 1),
}


@pytest.fixture(scope="module")
def hiro_import(tmp_path_factory) -> tuple[subprocess.CompletedProcess, Path, Path]:
    """One import of a set folder holding a clean trial, one trial per damage above and one trial with
    no usable row at all: (the finished process, the input folder, the output folder)."""
    tmp = tmp_path_factory.mktemp("hiro")
    sim = tmp / "in" / "sim_failure"
    for case, (damage, *_) in HIRO_DAMAGE.items():
        shutil.copytree(SIM_TRIAL, sim / f"XX+{case}")
        damage(sim / f"XX+{case}")
    shutil.copytree(SIM_TRIAL, sim / "XX+clean")
    shutil.copytree(SIM_TRIAL, sim / "XX+nothing-usable")
    rows = (sim / "XX+nothing-usable" / "R_CartPos.dat").read_text().splitlines()
    (sim / "XX+nothing-usable" / "R_CartPos.dat").write_text("\n".join("1e20" + r[r.index("\t") :] for r in rows))
    return pag("import", "hiro", tmp / "in", "-o", tmp / "out", "-q"), sim, tmp / "out"


@pytest.mark.parametrize("case", sorted(HIRO_DAMAGE))
def test_absurd_hiro_values_are_counted_warnings_and_every_folder_imports(hiro_import, case):
    p, sim, out = hiro_import
    _, file, words, lost_poses, lost_wrench = HIRO_DAMAGE[case]
    assert "Traceback" not in p.stderr, p.stderr
    warns = [ln for ln in p.stderr.splitlines() if str(sim / f"XX+{case}" / file) in ln and "WARNING" in ln]
    assert len(warns) == 1 and words in warns[0], p.stderr
    clean, broken = read_run(out / "XX+clean.mcap"), read_run(out / f"XX+{case}.mcap")
    assert broken.t.size == clean.t.size - lost_poses and broken.wrench_t.size == clean.wrench_t.size - lost_wrench
    assert (np.diff(broken.t) > 0).all() and (np.diff(broken.wrench_t) > 0).all()
    assert np.abs(broken.xyz).max() < 10 and np.abs(broken.wrench).max() < 1e3
    assert broken.encode().symbol.size > 0


def test_a_hiro_folder_with_no_usable_row_is_one_error_and_the_others_import(hiro_import):
    p, sim, out = hiro_import
    one_error(p, str(sim / "XX+nothing-usable" / "R_CartPos.dat"), "no usable rows: 895 rows with a time outside")
    assert sorted(f.name for f in out.iterdir()) == sorted([f"XX+{c}.mcap" for c in HIRO_DAMAGE] + ["XX+clean.mcap"])
    assert f"imported {len(HIRO_DAMAGE) + 1} trials" in p.stdout


# -- 4. missing input, bad option values ----------------------------------------------------------------
@pytest.mark.parametrize(
    "args,needles",
    [
        (["recover", "/missing.mcap", "-o", "{tmp}/x.mcap"], ["/missing.mcap", "no such file"]),
        (["analyze", "--mcap", REC, "--shard", "5/2"], ["--shard", "5/2"]),
        (["train", REC, "--task", "outcome", "-o", "{tmp}/afile/m.pagmodel"], ["{tmp}/afile/m.pagmodel"]),
        (["evaluate", REC, "--online", "--cv", "5"], ["--cv", "2 distinct runs"]),
        (["train", REC, "--task", "outcome", "-o", "{tmp}/newdir/"], ["{tmp}/newdir/", "it is a folder"]),
    ],
    ids=["recover-missing", "shard-5-of-2", "train-unwritable", "cv-more-folds-than-runs", "train-to-a-folder-name"],
)
def test_missing_input_and_bad_values_are_one_line(tmp_path, args, needles):
    (tmp_path / "afile").write_text("")
    one_error(pag(*[str(a).format(tmp=tmp_path) for a in args]), *[n.format(tmp=tmp_path) for n in needles])
    assert not (tmp_path / "x.mcap").exists() and not (tmp_path / "newdir").exists()


# -- 5. hostile messages inside a recording --------------------------------------------------------------
def _with_bad_pose(path: Path, payload) -> int:
    """A copy of REC whose 5th pose message is ``payload(original)``; returns its number on the topic."""
    n = 0
    with McapRecordWriter(path) as w:
        for m in iter_messages(REC):
            data = m.data
            if m.topic.endswith("/pose"):
                n += 1
                if n == 5:
                    data = payload(m.data)
            w.write_raw(m.topic, m.schema, data, m.log_time)
        for name, values in read_metadata(REC):
            w.add_metadata(name, values)
    return 5


def _deep(_: bytes) -> bytes:
    return b"[" * 100_000 + b"]" * 100_000


def _sec_2_62(data: bytes) -> bytes:
    d = json.loads(data)
    d["timestamp"]["sec"] = 2**62
    return json.dumps(d).encode()


def _x_400_digits(data: bytes) -> bytes:
    d = json.loads(data)
    d["pose"]["position"]["x"] = 10**400  # beyond float range: it overflowed converting (a traceback)
    return json.dumps(d).encode()


@pytest.mark.parametrize(
    "payload", [_deep, _sec_2_62, _x_400_digits], ids=["100k-nested-arrays", "sec-2-62", "x-400-digits"]
)
@pytest.mark.parametrize("command", [["encode"], ["encode", "-o", "{tmp}/o.mcap"], ["review", "-o", "{tmp}/o.rrd"]])
def test_hostile_messages_are_one_line_naming_file_topic_and_message(tmp_path, payload, command):
    bad = tmp_path / "bad.mcap"
    _with_bad_pose(bad, payload)
    args = [command[0], bad, *[a.format(tmp=tmp_path) for a in command[1:]]]
    one_error(pag(*args), str(bad), "/pag/hiro/pose", "message")
    assert not (tmp_path / "o.mcap").exists() and not (tmp_path / "o.rrd").exists()


def test_analyze_mcap_that_fails_keeps_the_file_already_at_record(tmp_path):
    bad, keep = tmp_path / "bad.mcap", tmp_path / "keep.mcap"
    _with_bad_pose(bad, _sec_2_62)
    keep.write_bytes(b"an older file")
    r = call("analyze", "--mcap", str(bad), "--record", str(keep))
    one_error((r.returncode, r.stdout, r.stderr), str(bad), "/pag/hiro/pose message 5")
    assert keep.read_bytes() == b"an older file"
    no_partial_files(tmp_path)


def test_recover_leaves_out_an_invalid_message_so_the_run_reads_again(tmp_path):
    bad, fixed = tmp_path / "bad.mcap", tmp_path / "fixed.mcap"
    _with_bad_pose(bad, _sec_2_62)
    line = one_error(pag("encode", bad), str(bad), "/pag/hiro/pose message 5")
    assert "pagstream recover" in line
    r = call("recover", str(bad), "-o", str(fixed))
    assert r.returncode == 0 and "1 invalid message(s) left out (/pag/hiro/pose 1)" in r.stdout, r.stdout + r.stderr
    poses = sum(m.topic.endswith("/pose") for m in iter_messages(REC))
    assert sum(m.topic.endswith("/pose") for m in iter_messages(fixed)) == poses - 1
    assert read_run(fixed).t.size == poses - 1


# -- 6. malformed recordings for train and evaluate ---------------------------------------------------
def _without(path: Path, keep) -> Path:
    with McapRecordWriter(path) as w:
        for m in iter_messages(REC):
            if keep(m.topic):
                w.write_raw(m.topic, m.schema, m.data, m.log_time)
        for name, values in read_metadata(REC):
            if keep("metadata"):
                w.add_metadata(name, values)
    return path


@pytest.mark.parametrize("command", ["train", "evaluate"])
@pytest.mark.parametrize("case", ["no-poses", "empty-folder", "no-labels"])
def test_malformed_recordings_for_train_and_evaluate_are_one_line(tmp_path, command, case):
    if case == "no-poses":
        rec, needle = _without(tmp_path / "np.mcap", lambda t: not t.endswith("/pose")), "no /pag/<robot>/pose"
    elif case == "empty-folder":
        (tmp_path / "empty").mkdir()
        rec, needle = tmp_path / "empty", "no recordings in this folder"
    else:
        rec = _without(tmp_path / "bare.mcap", lambda t: t.endswith("/pose"))
        needle = "has an outcome" if command == "train" else "no model could be evaluated"
    args = ["train", rec, REAL, "--task", "outcome", "-o", tmp_path / "m.pagmodel"]
    if command == "evaluate":
        args = ["evaluate", rec, "--model"]
    if case == "no-labels" and command == "train":
        args = ["train", rec, "--task", "outcome", "-o", tmp_path / "m.pagmodel"]
    one_error(pag(*args, timeout=120), str(rec), needle)
    assert not (tmp_path / "m.pagmodel").exists()
