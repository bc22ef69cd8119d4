"""Importer for the HIRO snap-assembly trial folders (R_CartPos.dat, R_State.dat, R_Torques.dat).

Data: Rojas, Huang, Harada's HIRO trials, ODbL 1.0 (keep the attribution when redistributing).
A trial folder becomes one MCAP recording: poses (roll/pitch/yaw turned into quaternions),
transitions, wrench when R_Torques.dat exists, the outcome and, for simulated failures, the
failure kind encoded in the folder name.
"""

from __future__ import annotations

import bisect
import logging
import math
import os
import re
import struct
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pagstream.errors import InputError, OutputError, PagstreamError
from pagstream.run import Run, quaternion_from_rpy

from .mcap_io import write_run
from .outputs import check_folder

__all__ = [
    "BEHAVIORS",
    "SETS",
    "read_dat",
    "failure_kind",
    "read_trial",
    "find_trials",
    "ImportReport",
    "import_trials",
]

log = logging.getLogger(__name__)

BEHAVIORS = ("approach", "rotation", "insertion", "mating")
"""HIRO's behaviors, in the order of the rows of R_State.dat (the only place pagstream names them)."""
SETS = {"real_success": "success", "real_failure": "failure", "sim_failure": "failure"}
ROBOT = "hiro"
_KIND_RE = re.compile(r"([+-])([xyzr])(\d+(?:\.\d*)?)")


def _read_rows(path: Path, columns: int | None) -> tuple[np.ndarray, np.ndarray]:
    """The numbers of ``read_dat`` and the line number of each row."""
    try:
        text = path.read_text()
    except FileNotFoundError as err:
        raise InputError(f"{path}: missing") from err
    except (OSError, UnicodeDecodeError) as err:
        raise InputError(f"{path}: unreadable ({err})") from err
    rows, lines = [], []
    for lineno, line in enumerate(text.splitlines(), 1):
        parts = line.split()
        if not parts:
            continue
        try:
            vals = [float(p) for p in parts]
        except ValueError:
            raise InputError(f"{path}:{lineno}: not a number in {line.strip()[:60]!r}") from None
        if columns is not None and len(vals) != columns:
            raise InputError(f"{path}:{lineno}: expected {columns} numbers, found {len(vals)}")
        rows.append(vals if columns is not None else vals[:1])
        lines.append(lineno)
        if columns is None and len(vals) != 1:
            raise InputError(f"{path}:{lineno}: expected one number, found {len(vals)}")
    if not rows:
        raise InputError(f"{path}: empty file")
    return np.array(rows, dtype=float), np.array(lines)


def read_dat(path: Path, columns: int | None) -> np.ndarray:
    """Whitespace-separated numbers, one row per line; InputError naming file and line on trouble."""
    return _read_rows(path, columns)[0]


def failure_kind(folder_name: str) -> str:
    """The signed axes of a simulated failure's injected deviation, e.g. ``"+x-y+r"``; ``"none"`` if none."""
    found = {axis: sign for sign, axis, _ in _KIND_RE.findall(folder_name)}
    kind = "".join(f"{found[a]}{a}" for a in "xyzr" if a in found)
    return kind or "none"


MAX_TIME_S = 2**62 / 1e9
"""Latest time accepted (s, ~146 years): nanoseconds stay far inside int64. HIRO clocks start at 0."""
MAX_VALUE = 1e5
"""Largest magnitude accepted for a coordinate (m), an angle (rad), a force (N) or a torque (N m):
no arm pose or wrist wrench comes near it (pagstream's encoder refuses coordinates beyond it too)."""


def _seconds_to_ns(t: np.ndarray) -> np.ndarray:
    return np.round(t * 1e9).astype(np.int64)


def _increasing(t: np.ndarray) -> np.ndarray:
    """Mask of a longest strictly increasing subsequence of ``t``: the fewest rows to drop so that the
    times increase (one row far in the future costs that row, not every row after it)."""
    if t.size < 2 or (np.diff(t) > 0).all():
        return np.ones(t.size, dtype=bool)
    tails: list[float] = []  # tails[k]: smallest last time of an increasing run of k + 1 rows
    tail_row: list[int] = []
    prev = np.full(t.size, -1)
    for i, v in enumerate(t.tolist()):
        k = bisect.bisect_left(tails, v)
        if k == len(tails):
            tails.append(v)
            tail_row.append(i)
        else:
            tails[k], tail_row[k] = v, i
        prev[i] = tail_row[k - 1] if k else -1
    keep = np.zeros(t.size, dtype=bool)
    i = tail_row[-1]
    while i >= 0:
        keep[i] = True
        i = prev[i]
    return keep


def _usable_rows(path: Path, columns: int, what: str, warnings: list[str]) -> np.ndarray:
    """The rows of a ``time v1 v2 ...`` file that can be imported, in file order: finite numbers, a
    time in 0..MAX_TIME_S, values within MAX_VALUE, and times that increase (the fewest rows out of
    order are dropped). Every other row is dropped and counted in one warning per reason (with its
    first line); InputError saying why when none is left."""
    a, lines = _read_rows(path, columns)
    keep = np.ones(len(a), dtype=bool)
    dropped = []
    with np.errstate(invalid="ignore"):
        for reason, bad in (
            ("with non-numbers (nan/inf)", ~np.isfinite(a).all(axis=1)),
            (f"with a time outside 0..{MAX_TIME_S:.3g} s", (a[:, 0] < 0) | (a[:, 0] > MAX_TIME_S)),
            (f"with {what} beyond +-{MAX_VALUE:g}", np.abs(a[:, 1:]).max(axis=1) > MAX_VALUE),
        ):
            bad &= keep
            if bad.any():
                dropped.append((reason, bad))
                keep &= ~bad
    idx = np.flatnonzero(keep)
    ordered = _increasing(a[idx, 0])
    if not ordered.all():
        bad = np.zeros(len(a), dtype=bool)
        bad[idx[~ordered]] = True
        dropped.append(("with a time out of order (repeated, or going backwards)", bad))
        keep &= ~bad
    said = [f"{int(bad.sum())} rows {reason} (first at line {int(lines[np.argmax(bad)])})" for reason, bad in dropped]
    if not keep.any():
        raise InputError(f"{path}: no usable rows: {'; '.join(said)}")
    warnings.extend(f"{path}: {what} dropped" for what in said)
    return a[keep]


def read_trial(
    folder: str | os.PathLike, outcome: str | None = None, source: str | None = None
) -> tuple[Run, list[str]]:
    """One trial folder as a Run, plus warnings (known quirks, and rows or values dropped, counted)."""
    folder = Path(folder)
    src = folder.parent.name if source is None else source
    warnings: list[str] = []
    pos = _usable_rows(folder / "R_CartPos.dat", 7, "coordinates or angles", warnings)
    states, state_lines = _read_rows(folder / "R_State.dat", None)
    t = _seconds_to_ns(pos[:, 0])
    end = t[-1]
    transitions, late, unusable = [], [], []
    for i, (start, line) in enumerate(zip(states[:, 0].tolist(), state_lines.tolist(), strict=True)):
        name = BEHAVIORS[i] if i < len(BEHAVIORS) else f"behavior-{i + 1}"
        if not (math.isfinite(start) and 0 <= start <= MAX_TIME_S):
            unusable.append(f"{name} at {start:g} s (line {line}): not a time in 0..{MAX_TIME_S:.3g} s")
            continue
        ns = int(round(start * 1e9))
        if ns > end:
            late.append(f"{name} at {start:g} s")
        elif transitions and ns < transitions[-1][0]:
            unusable.append(f"{name} at {start:g} s (line {line}): before the start of {transitions[-1][1]}")
        else:
            transitions.append((ns, name))
    if unusable:
        warnings.append(f"{folder / 'R_State.dat'}: {len(unusable)} starts dropped: {'; '.join(unusable)}")
    if late:
        warnings.append(
            f"{folder / 'R_State.dat'}: {', '.join(late)} after the end of the file ({end / 1e9:g} s): "
            "never started, dropped"
        )
    wrench_t = wrench = None
    torques = folder / "R_Torques.dat"
    if torques.exists():
        w = _usable_rows(torques, 7, "forces or torques", warnings)
        wrench_t, wrench = _seconds_to_ns(w[:, 0]), w[:, 1:7]
    if outcome is None:
        outcome = SETS.get(src)
    kind = failure_kind(folder.name) if src == "sim_failure" else None
    run = Run(
        robot=ROBOT,
        run_id=folder.name,
        t=t,
        xyz=pos[:, 1:4],
        quat=np.round(quaternion_from_rpy(pos[:, 4], pos[:, 5], pos[:, 6]), 9),  # input RPY has 6 digits
        frame_id="world",
        transitions=transitions,
        wrench_t=wrench_t,
        wrench=wrench,
        outcome=outcome,
        kind=kind if outcome == "failure" else None,
        source=src,
        metadata={"dataset": "HIRO snap assembly (Rojas, Huang, Harada)", "license": "ODbL-1.0"}
        | ({"deviation": "".join(f"{s}{a}{v}" for s, a, v in _KIND_RE.findall(folder.name))} if kind else {}),
    )
    return run, warnings


def find_trials(paths: list[str | os.PathLike]) -> list[Path]:
    """Trial folders under each path (absolute: a trial's set and outcome come from its parent
    folder's name, and ``.`` has none), each once: a folder with .dat files is a trial, else its
    subfolders are searched."""
    out: list[Path] = []
    for p in (Path(p).resolve() for p in paths):
        if not p.is_dir():
            out.append(p)  # reported as missing by read_trial
            continue
        if any(p.glob("R_*.dat")) or not any(c.is_dir() for c in p.iterdir()):
            out.append(p)
            continue
        out.extend(find_trials(sorted(c for c in p.iterdir() if c.is_dir())))
    return list(dict.fromkeys(out))


@dataclass
class ImportReport:
    written: list[Path] = field(default_factory=list)
    errors: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    by_source: dict[str, int] = field(default_factory=dict)
    samples: int = 0
    stopped: str | None = None  # why the import stopped early (the output cannot be written), if it did
    not_tried: int = 0  # trial folders left when it stopped


def import_trials(
    paths: list[str | os.PathLike], out_dir: str | os.PathLike, outcome: str | None = None, progress: bool = True
) -> ImportReport:
    """Import every trial under ``paths`` into ``out_dir`` (one MCAP each); bad folders are reported, not
    fatal. Each file appears only once complete. An output that cannot be written (a full disk) stops the
    import (``report.stopped``); the files written before it are complete."""
    from tqdm import tqdm

    out = check_folder(out_dir)
    report = ImportReport()
    used: set[str] = set()
    trials = find_trials(paths)
    for i, folder in enumerate(tqdm(trials, desc="import", unit="trial", disable=None if progress else True)):
        try:
            if not folder.is_dir():
                raise InputError(f"{folder}: not a folder")
            run, warns = read_trial(folder, outcome=outcome)
            name = run.run_id if run.run_id not in used else f"{run.source}-{run.run_id}"
            dest = out / f"{name}.mcap"
            write_run(run, dest, replace=True)
        except OutputError as err:
            report.stopped, report.not_tried = str(err), len(trials) - i
            break
        except (PagstreamError, ValueError, OverflowError, struct.error) as err:  # never stops the other folders
            report.errors.append(str(err) if isinstance(err, PagstreamError) else f"{folder}: cannot import ({err})")
            continue
        used.add(name)
        report.warnings.extend(warns)
        report.written.append(dest)
        report.by_source[run.source or "?"] = report.by_source.get(run.source or "?", 0) + 1
        report.samples += int(run.t.shape[0])
    return report
