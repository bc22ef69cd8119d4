"""The HIRO importer against the raw .dat files, and its handling of bad folders."""

import shutil
from pathlib import Path

import numpy as np
import pytest

from pagstream import quaternion_from_rpy
from pagstream.cli import main
from pagstream.recorders.hiro import failure_kind, read_trial
from pagstream.recorders.mcap_io import read_metadata
from pagstream.recorders.sources import read_run

from .conftest import HIRO_FIXTURES

REAL_FAIL = HIRO_FIXTURES / "real_failure" / "20160930-HIRO_ERROR-06"
SIM_LATE = HIRO_FIXTURES / "sim_failure" / "XX+r0.4338"


def dat(path: Path) -> np.ndarray:
    return np.loadtxt(path, ndmin=2)


def test_round_trip_positions_transitions_wrench_outcome(tmp_path):
    assert main(["import", "hiro", str(REAL_FAIL), "-o", str(tmp_path), "-q"]) == 0
    out = tmp_path / "20160930-HIRO_ERROR-06.mcap"
    run = read_run(out)
    raw = dat(REAL_FAIL / "R_CartPos.dat")
    assert np.array_equal(run.xyz, raw[:, 1:4])  # exact: JSON floats round-trip
    assert np.array_equal(run.t, np.round(raw[:, 0] * 1e9).astype(np.int64))
    states = dat(REAL_FAIL / "R_State.dat")[:, 0]
    assert run.transitions == [
        (int(round(s * 1e9)), b) for s, b in zip(states, ["approach", "rotation", "insertion", "mating"], strict=True)
    ]
    torques = dat(REAL_FAIL / "R_Torques.dat")
    assert np.array_equal(run.wrench, torques[:, 1:7]) and run.wrench_t.shape == (torques.shape[0],)
    assert run.outcome == "failure" and run.kind is None and run.source == "real_failure"
    meta = dict(read_metadata(out))["pag.run"]
    assert meta["robot"] == "hiro" and meta["run"] == "20160930-HIRO_ERROR-06" and meta["source"] == "real_failure"
    assert meta["outcome"] == "failure"
    # orientation: the quaternion turns back into the file's roll/pitch/yaw rotation
    q = run.quat[100]
    x, y, z, w = q
    rot = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )
    r, p, yw = raw[100, 4:7]
    rx = np.array([[1, 0, 0], [0, np.cos(r), -np.sin(r)], [0, np.sin(r), np.cos(r)]])
    ry = np.array([[np.cos(p), 0, np.sin(p)], [0, 1, 0], [-np.sin(p), 0, np.cos(p)]])
    rz = np.array([[np.cos(yw), -np.sin(yw), 0], [np.sin(yw), np.cos(yw), 0], [0, 0, 1]])
    assert np.allclose(rot, rz @ ry @ rx, atol=1e-8)


def test_late_start_is_dropped_with_one_warning_and_the_kind_is_kept(tmp_path, caplog):
    run, warns = read_trial(SIM_LATE)
    assert [b for _, b in run.transitions] == ["approach"]  # rotation "starts" at 101.78 s of 4.47
    assert len(warns) == 1 and "101.78" in warns[0] and "rotation" in warns[0]
    assert run.outcome == "failure" and run.kind == "+r" and run.source == "sim_failure"
    assert main(["import", "hiro", str(SIM_LATE), "-o", str(tmp_path), "-q"]) == 0
    assert sum("never started" in r.message for r in caplog.records) == 1
    assert read_run(tmp_path / "XX+r0.4338.mcap").kind == "+r"


def test_outcome_option_overrides_the_set(tmp_path):
    assert main(["import", "hiro", str(REAL_FAIL), "-o", str(tmp_path), "--outcome", "success", "-q"]) == 0
    assert read_run(tmp_path / "20160930-HIRO_ERROR-06.mcap").outcome == "success"


@pytest.mark.parametrize(
    "name,expected",
    [("XX", "none"), ("XX+x0.0075-y0.0085+r0.1745", "+x-y+r"), ("XX-r0.08725", "-r"), ("XX+y0.0094+r0.1901", "+y+r")],
)
def test_failure_kind_from_folder_name(name, expected):
    assert failure_kind(name) == expected


def _copy(tmp_path: Path, name: str) -> Path:
    dest = tmp_path / "in" / "sim_failure" / name
    shutil.copytree(SIM_LATE, dest)
    return dest


@pytest.mark.parametrize(
    "damage,needle",
    [
        (lambda d: (d / "R_CartPos.dat").unlink(), "R_CartPos.dat: missing"),
        (lambda d: (d / "R_State.dat").unlink(), "R_State.dat: missing"),
        (lambda d: (d / "R_State.dat").write_text(""), "R_State.dat: empty file"),
        (lambda d: (d / "R_CartPos.dat").write_text(""), "R_CartPos.dat: empty file"),
        (
            lambda d: (d / "R_CartPos.dat").write_text(
                "\n".join((d / "R_CartPos.dat").read_text().splitlines()[:4] + ["0.02\t0.3\tbad\t0.5\t0\t0\t0"])
            ),
            "R_CartPos.dat:5: not a number",
        ),
        (lambda d: (d / "R_Torques.dat").write_text("0 1 2\n"), "R_Torques.dat:1: expected 7 numbers, found 3"),
    ],
)
def test_bad_folder_is_one_line_error_exit_2_and_others_still_import(tmp_path, capsys, damage, needle):
    bad = _copy(tmp_path, "XX+broken")
    good = _copy(tmp_path, "XX+r0.5")
    damage(bad)
    out = tmp_path / "out"
    assert main(["import", "hiro", str(tmp_path / "in"), "-o", str(out), "-q"]) == 2
    err = [line for line in capsys.readouterr().err.splitlines() if line.startswith("pagstream: error:")]
    assert len(err) == 1 and needle in err[0] and "XX+broken" in err[0]
    assert (out / f"{good.name}.mcap").exists() and not (out / "XX+broken.mcap").exists()
    assert read_run(out / f"{good.name}.mcap").xyz.shape[0] == dat(SIM_LATE / "R_CartPos.dat").shape[0]


def test_quaternions_are_unit():
    rng = np.random.default_rng(0)
    q = quaternion_from_rpy(*rng.uniform(-np.pi, np.pi, (3, 100)))
    assert np.allclose(np.linalg.norm(q, axis=1), 1.0)


def test_a_relative_or_repeated_trial_path_imports_once_with_its_set(tmp_path, monkeypatch):
    src = tmp_path / "real_failure" / REAL_FAIL.name
    shutil.copytree(REAL_FAIL, src)
    monkeypatch.chdir(src)  # "." has no set name of its own: the resolved path has
    assert main(["import", "hiro", ".", str(src), str(src) + "/", "-o", str(tmp_path / "out"), "-q"]) == 0
    files = sorted(p.name for p in (tmp_path / "out").iterdir())
    assert files == [f"{REAL_FAIL.name}.mcap"]
    run = read_run(tmp_path / "out" / files[0])
    assert (run.source, run.outcome, run.run_id) == ("real_failure", "failure", REAL_FAIL.name)
