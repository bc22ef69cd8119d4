"""Importer for the HIRO snap-assembly trial folders (R_CartPos.dat, R_State.dat, R_Torques.dat).

Data: Rojas, Huang, Harada's HIRO trials, ODbL 1.0 (keep the attribution when redistributing).
A trial folder becomes one MCAP recording: poses (roll/pitch/yaw turned into quaternions),
transitions, wrench when R_Torques.dat exists, the outcome and, for simulated failures, the
failure kind encoded in the folder name.
"""

from __future__ import annotations

import logging
import os
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pagstream.errors import InputError
from pagstream.run import Run, quaternion_from_rpy

from .mcap_io import write_run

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


def read_dat(path: Path, columns: int | None) -> np.ndarray:
    """Whitespace-separated numbers, one row per line; InputError naming file and line on trouble."""
    try:
        text = path.read_text()
    except FileNotFoundError as err:
        raise InputError(f"{path}: missing") from err
    except (OSError, UnicodeDecodeError) as err:
        raise InputError(f"{path}: unreadable ({err})") from err
    rows = []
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
        if columns is None and len(vals) != 1:
            raise InputError(f"{path}:{lineno}: expected one number, found {len(vals)}")
    if not rows:
        raise InputError(f"{path}: empty file")
    return np.array(rows, dtype=float)


def failure_kind(folder_name: str) -> str:
    """The signed axes of a simulated failure's injected deviation, e.g. ``"+x-y+r"``; ``"none"`` if none."""
    found = {axis: sign for sign, axis, _ in _KIND_RE.findall(folder_name)}
    kind = "".join(f"{found[a]}{a}" for a in "xyzr" if a in found)
    return kind or "none"


def _seconds_to_ns(t: np.ndarray) -> np.ndarray:
    return np.round(t * 1e9).astype(np.int64)


def read_trial(
    folder: str | os.PathLike, outcome: str | None = None, source: str | None = None
) -> tuple[Run, list[str]]:
    """One trial folder as a Run, plus warnings (already-known quirks that were handled)."""
    folder = Path(folder)
    src = folder.parent.name if source is None else source
    warnings: list[str] = []
    pos = read_dat(folder / "R_CartPos.dat", 7)
    states = read_dat(folder / "R_State.dat", None)[:, 0]
    bad = ~np.isfinite(pos).all(axis=1)
    if bad.any():
        warnings.append(f"{folder}: {int(bad.sum())} R_CartPos.dat rows with non-numbers dropped")
        pos = pos[~bad]
        if pos.shape[0] == 0:
            raise InputError(f"{folder / 'R_CartPos.dat'}: no finite rows")
    t = _seconds_to_ns(pos[:, 0])
    end = t[-1]
    transitions, late = [], []
    for i, start in enumerate(states):
        name = BEHAVIORS[i] if i < len(BEHAVIORS) else f"behavior-{i + 1}"
        ns = int(round(start * 1e9))
        if not np.isfinite(start) or ns > end:
            late.append(f"{name} at {start:g} s")
            continue
        transitions.append((ns, name))
    if late:
        warnings.append(
            f"{folder / 'R_State.dat'}: {', '.join(late)} after the end of the file ({end / 1e9:g} s): "
            "never started, dropped"
        )
    wrench_t = wrench = None
    torques = folder / "R_Torques.dat"
    if torques.exists():
        w = read_dat(torques, 7)
        w = w[np.isfinite(w).all(axis=1)]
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
        metadata={"dataset": "HIRO snap assembly (Rojas, Huang, Harada)", "license": "ODbL-1.0"},
    )
    return run, warnings


def find_trials(paths: list[str | os.PathLike]) -> list[Path]:
    """Trial folders under each path: a folder with .dat files is a trial, else its subfolders are searched."""
    out: list[Path] = []
    for p in map(Path, paths):
        if not p.is_dir():
            out.append(p)  # reported as missing by read_trial
            continue
        if any(p.glob("R_*.dat")) or not any(c.is_dir() for c in p.iterdir()):
            out.append(p)
            continue
        out.extend(find_trials(sorted(c for c in p.iterdir() if c.is_dir())))
    return out


@dataclass
class ImportReport:
    written: list[Path] = field(default_factory=list)
    errors: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    by_source: dict[str, int] = field(default_factory=dict)
    samples: int = 0


def import_trials(
    paths: list[str | os.PathLike], out_dir: str | os.PathLike, outcome: str | None = None, progress: bool = True
) -> ImportReport:
    """Import every trial under ``paths`` into ``out_dir`` (one MCAP each); bad folders are reported, not fatal."""
    from tqdm import tqdm

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    report = ImportReport()
    used: set[str] = set()
    trials = find_trials(paths)
    for folder in tqdm(trials, desc="import", unit="trial", disable=None if progress else True):
        try:
            if not folder.is_dir():
                raise InputError(f"{folder}: not a folder")
            run, warns = read_trial(folder, outcome=outcome)
        except InputError as err:
            report.errors.append(str(err))
            continue
        report.warnings.extend(warns)
        name = run.run_id if run.run_id not in used else f"{run.source}-{run.run_id}"
        used.add(name)
        dest = out / f"{name}.mcap"
        write_run(run, dest)
        report.written.append(dest)
        report.by_source[run.source or "?"] = report.by_source.get(run.source or "?", 0) + 1
        report.samples += int(run.t.shape[0])
    return report
