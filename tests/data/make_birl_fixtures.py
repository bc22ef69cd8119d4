"""Make the BIRL test fixtures (tests/data/birl/) from the shared CSV exports, as a user would.

Reads ``../shared/data/birl`` (``rostopic echo -p`` style CSVs, BSD-3-Clause: see its LICENSE.txt)
and writes pagstream recordings with ``pagstream.recorders.mcap_io.write_run``:

- ``birl/iiwa-whole/``: the one KUKA iiwa run, all 3,012 rows, 13 behavior segments
  (tag 0 -> ``transfer``, tag k -> ``skill-k``; tag 0 recurs, so the phase order is cyclic);
- ``birl/iiwa-cycles/``: the same run cut into one run per skill cycle ``skill-k`` + the
  ``transfer`` after it, with the two behaviors ``skill`` / ``transfer`` in every run (cycle 1
  and the leading rest are left out: the arm does not move in them);
- ``birl/baxter/``: the 27 Baxter trials, one behavior per run (``skill-3`` or ``skill-7``:
  every file holds one tag only); poses only unless ``--baxter-wrench``.

Nothing is resampled, filtered or de-duplicated in the pose streams: every CSV row is one pose
at its message header stamp (duplicated stamps included; pagstream drops and counts them).
Wrench samples whose stamp repeats the previous one are left out (they repeat the same message).
The script also rewrites ``birl/README.md`` with the per-run numbers and copies ``LICENSE.txt``.

Run from the repository root: ``python tests/data/make_birl_fixtures.py [--src DIR] [--out DIR]``.
"""

from __future__ import annotations

import argparse
import csv
import re
import shutil
import sys
from pathlib import Path

import numpy as np

from pagstream.recorders.mcap_io import write_run
from pagstream.run import Run

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
DEFAULT_SRC = ROOT.parent / "shared" / "data" / "birl"
DEFAULT_OUT = HERE / "birl"
ORIGIN = "HongminWu/time_series_anomaly_detection_classification_clustering, folder HMM/"
LICENSE = "BSD-3-Clause (copyright 2016-2017 sklaw), see LICENSE.txt"
IIWA_CSV = "iiwa/01-tag_multimodal.csv"
AXES6 = ("force.x", "force.y", "force.z", "torque.x", "torque.y", "torque.z")


def read_csv(path: Path) -> dict[str, list[str]]:
    """Columns of a ``rostopic echo -p`` CSV by header name (values as strings)."""
    with open(path, newline="") as f:
        rows = csv.reader(f)
        header = next(rows)
        cols: list[list[str]] = [[] for _ in header]
        for row in rows:
            for c, v in zip(cols, row, strict=True):
                c.append(v)
    return dict(zip(header, cols, strict=True))


def stamps(cols: dict[str, list[str]], msg: str) -> np.ndarray:
    """A message's header stamps in int64 ns."""
    secs = np.array(cols[f"{msg}.header.stamp.secs"], dtype=np.int64)
    nsecs = np.array(cols[f"{msg}.header.stamp.nsecs"], dtype=np.int64)
    return secs * 1_000_000_000 + nsecs


def floats(cols: dict[str, list[str]], names: list[str]) -> np.ndarray:
    return np.stack([np.array(cols[n], dtype=float) for n in names], axis=1)


def pose_columns(cols: dict[str, list[str]], msg: str):
    """``(t ns, xyz m, quat xyzw, tag)`` of every row."""
    xyz = floats(cols, [f"{msg}.pose.position.{a}" for a in "xyz"])
    quat = floats(cols, [f"{msg}.pose.orientation.{a}" for a in "xyzw"])
    tag = np.array([int(float(v)) for v in cols[".tag"]], dtype=np.int64)
    return stamps(cols, msg), xyz, quat, tag


def wrench_columns(cols: dict[str, list[str]], msg: str, t: np.ndarray | None = None):
    """``(t ns, (m, 6) wrench)`` of a wrench message, rows with a repeated stamp left out."""
    wt = stamps(cols, msg) if t is None else t
    w = floats(cols, [f"{msg}.wrench.{a}" for a in AXES6])
    keep = np.r_[True, np.diff(wt) != 0]
    return wt[keep], w[keep]


def tag_segments(tag: np.ndarray) -> list[tuple[int, int, int]]:
    """``(first row, end row, tag)`` of every run of equal tags."""
    cuts = [0, *(np.flatnonzero(np.diff(tag) != 0) + 1).tolist(), tag.size]
    return [(a, b, int(tag[a])) for a, b in zip(cuts[:-1], cuts[1:], strict=True)]


def tag_name(tag: int) -> str:
    return "transfer" if tag == 0 else f"skill-{tag}"


def iiwa_runs(src: Path) -> tuple[Run, list[Run]]:
    """The whole iiwa run and its cut into skill cycles."""
    cols = read_csv(src / IIWA_CSV)
    t, xyz, quat, tag = pose_columns(cols, ".CartesianPose")
    wt, w = wrench_columns(cols, ".CartesianWrench")
    frame = cols[".CartesianPose.header.frame_id"][0]
    segs = tag_segments(tag)
    meta = {
        "dataset": "BIRL kitting, KUKA LBR iiwa 7 R800",
        "origin": ORIGIN,
        "license": LICENSE,
        "file": IIWA_CSV,
        "tags": " ".join(str(s[2]) for s in segs),
        "behaviors": "tag 0 = transfer, tag k = skill-k",
    }
    whole = Run(
        robot="iiwa",
        run_id="birl-iiwa-01",
        t=t,
        xyz=xyz,
        quat=quat,
        frame_id=frame,
        transitions=[(int(t[a]), tag_name(k)) for a, _, k in segs],
        wrench_t=wt,
        wrench=w,
        source="birl_iiwa",
        metadata=meta,
    )
    cycles = []
    for (a, _, k), (b, end, zero) in zip(segs[1::2], segs[2::2], strict=True):
        if zero != 0 or k == 0:
            raise ValueError(f"{IIWA_CSV}: tags do not alternate with 0")
        if np.linalg.norm(np.diff(xyz[a:end], axis=0), axis=1).sum() < 1e-3:
            continue  # the arm does not move in this cycle (skill 1): nothing to encode
        sel = (wt >= t[a]) & (wt <= t[end - 1])
        cmeta = dict(
            meta,
            tags=f"{k} 0",
            skill_tag=str(k),
            rows=f"{a}:{end}",
            behaviors="skill = tag k (away from the rest pose), transfer = the tag 0 after it (back)",
        )
        cycles.append(
            Run(
                robot="iiwa",
                run_id=f"birl-iiwa-01-cycle-{k}",
                t=t[a:end],
                xyz=xyz[a:end],
                quat=quat[a:end],
                frame_id=frame,
                transitions=[(int(t[a]), "skill"), (int(t[b]), "transfer")],
                wrench_t=wt[sel],
                wrench=w[sel],
                source="birl_iiwa",
                metadata=cmeta,
            )
        )
    return whole, cycles


BAXTER_NAME = re.compile(
    r"tag_(\d+)__no_(\d+)_successful_skill_from_experiment_at_(\d{4})y(\d\d)m(\d\d)d(\d\d)H(\d\d)M(\d\d)S"
)


def baxter_run(path: Path, wrench: bool = False) -> Run:
    """One Baxter trial: one skill, one behavior (``skill-<tag>``), outcome success (file name).

    ``wrench``: add ``.endpoint_state.wrench`` (off by default: it would add 1.3 MB to the fixtures)."""
    m = BAXTER_NAME.fullmatch(path.stem)
    if m is None:
        raise ValueError(f"{path.name}: not a BIRL Baxter trial name")
    skill, no, *stamp = m.groups()
    cols = read_csv(path)
    t, xyz, quat, tag = pose_columns(cols, ".endpoint_state")
    if set(tag.tolist()) != {int(skill)}:
        raise ValueError(f"{path.name}: tags {sorted(set(tag.tolist()))}, expected only {skill}")
    # .endpoint_state.wrench shares the pose stamps; .wrench_stamped (the Robotiq sensor) is on
    # another clock, 0.6-3 s off, so it is not used.
    wt, w = wrench_columns(cols, ".endpoint_state", t) if wrench else (None, None)
    experiment = "{}-{}-{}T{}:{}:{}".format(*stamp)
    meta = {
        "dataset": "BIRL kitting, Baxter right arm",
        "origin": ORIGIN,
        "license": LICENSE,
        "file": f"baxter/{path.name}",
        "skill_tag": skill,
        "skill_no": no,
        "experiment": experiment,
        "tags": skill,
        "behaviors": "one behavior per run: skill-<tag>",
    }
    run_id = "birl-baxter-skill{}-no{}-{}{}{}T{}{}{}".format(skill, no, *stamp)
    return Run(
        robot="baxter",
        run_id=run_id,
        t=t,
        xyz=xyz,
        quat=quat,
        frame_id="base",
        transitions=[(int(t[0]), f"skill-{skill}")],
        wrench_t=wt,
        wrench=w,
        outcome="success",
        source="birl_baxter",
        metadata=meta,
    )


def path_by_phase(run: Run) -> list[tuple[str, float]]:
    """Path length (m) of each behavior segment; the step out of a sample counts for its segment."""
    steps = np.r_[np.linalg.norm(np.diff(run.xyz, axis=0), axis=1), 0.0]
    starts = [t for t, _ in run.transitions] + [np.iinfo(np.int64).max]
    out = []
    for (t0, name), t1 in zip(run.transitions, starts[1:], strict=True):
        sel = (run.t >= t0) & (run.t < t1)
        out.append((name, float(steps[sel].sum())))
    return out


def summary_row(run: Run) -> str:
    dt = np.diff(run.t)
    dup = int((dt == 0).sum())
    steps = np.linalg.norm(np.diff(run.xyz, axis=0), axis=1)
    phases = ", ".join(f"{n} {p:.3f}" for n, p in path_by_phase(run))
    return (
        f"| {run.run_id} | {run.t.size} | {dup} | {np.median(dt[dt > 0]) / 1e6:.1f} | {dt.max() / 1e6:.0f} "
        f"| {steps.max() * 1e3:.1f} | {steps.sum():.3f} | {phases} |"
    )


def write_folder(runs: list[Run], folder: Path) -> None:
    if folder.exists():
        for old in folder.glob("*.mcap"):
            old.unlink()
    folder.mkdir(parents=True, exist_ok=True)
    for run in runs:
        write_run(run, folder / f"{run.run_id}.mcap")


README_HEAD = """\
# BIRL fixtures: a KUKA iiwa and a Baxter, other tasks than HIRO's

Made by `tests/data/make_birl_fixtures.py` (rerun it from the repository root to remake this
folder, README included) from `../shared/data/birl`: real robot data from the public repository
{origin},
BSD 3-clause licence (copyright 2016-2017 sklaw; `LICENSE.txt`, copied unchanged, must stay with
any copy). The CSVs are `rostopic echo -p` exports; each became a pagstream recording
with `pagstream.recorders.mcap_io.write_run`. Poses are every CSV row at its message header
stamp, nothing resampled, filtered or de-duplicated (duplicated stamps are kept: pagstream drops
and counts them); the wrench stream leaves out rows that repeat the previous stamp.

| folder | runs | robot, source | behaviors |
| --- | --- | --- | --- |
| `iiwa-whole/` | 1 | iiwa, `birl_iiwa` | `transfer skill-1 transfer skill-2 … transfer skill-6 transfer` (cyclic) |
| `iiwa-cycles/` | {n_cycles} | iiwa, `birl_iiwa` | `skill transfer` in every run (metadata `skill_tag`: which) |
| `baxter/` | {n_baxter} | baxter, `birl_baxter` | one per run: `skill-3` or `skill-7` ("which skill is this") |

Behavior names: tag 0 is `transfer`, tag k is `skill-k` (BIRL gives numbers only).

**iiwa** (`01-tag_multimodal.csv`, frame `iiwa_link_0`): pose `.CartesianPose.pose.*` at
`.CartesianPose.header.stamp`; wrench `.CartesianWrench.wrench.*` at its own stamp (same clock,
~7 ms before the pose). Rows come at 100 Hz, but the pose stamps step by 6-19 ms (median 8,
mean 10). A transition is at the stamp of the first row with a new tag. Each skill k >= 2 moves
the arm from the rest pose (0.5, -0.3, 0.5) to a target 0.22-0.54 m away, mostly in the y-z
plane (x varies by 9-71 mm; displacement/path 0.96-0.99), and the tag-0 segment after it brings
it back along almost the same path (same length to 0.1%). Skill 1 and the two tag-0 segments
around it do not move (15-26 µm of jitter). No outcome label (`outcome` absent).

*The cut* (`iiwa-cycles/`): one run per skill k = 2..6, rows from the first `skill-k` row to the
last row of the `transfer` after it, so runs do not overlap and each starts and ends at the rest
pose; behaviors are generic (`skill` = away from rest, `transfer` = back) so that every behavior
occurs in every run and a train/test split over runs is possible. Cycle 1 (no motion) and the
leading rest are left out (they are in `iiwa-whole/`). A `transfer → skill → transfer` cut would
share each transfer segment between two runs (leaking test data into training), hence
`skill → transfer`. Note that `transfer` retraces `skill` backwards: a hard, not a trivial, task.

**Baxter** (frame `base`; the CSV's frame_id is empty): pose `.endpoint_state.pose.*` at
`.endpoint_state.header.stamp`, no wrench stream (to keep the fixtures small; the script's
`--baxter-wrench` adds `.endpoint_state.wrench.*`, same message and stamp, +1.3 MB;
`.wrench_stamped` is the Robotiq sensor on another clock, 0.6-3 s off, never used). Every file
holds **one tag only** (the skill in its name), so a run has one behavior; `outcome` is
`success` (the file names say so). ~22% of rows repeat the previous row exactly (same header
seq, stamp and pose); gaps of 20-50 ms carry real moves of up to 15 mm. Trials cut from the same
experiment share the `experiment` metadata value (e.g. 2018-03-26T16:45:40 holds skill 3 no 24
and skill 7 no 15, 21, 27): group by it for a split that keeps an experiment on one side.

Note for the encoder: the largest real step per sample is 19 mm (iiwa, a 65 ms gap at 0.3 m/s)
and 15 mm (Baxter, 40 ms gaps), above pagstream's default `max_jump` of 10 mm: with the defaults,
`pagstream encode` counts 1 "jump" in the iiwa run and 1-3 in 8 of the 15 Baxter skill-7 trials,
all of them real motion.

## Per run

dup = rows whose stamp repeats the previous one; median dt over the other intervals; path =
sum of the distances between consecutive rows; per phase, the step from a segment's last row to
the next segment's first row counts for the segment it leaves.

| run | samples | dup | median dt (ms) | max dt (ms) | max step (mm) | path (m) | path per phase (m) |
| --- | --- | --- | --- | --- | --- | --- | --- |
"""


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--src", type=Path, default=DEFAULT_SRC, help="the BIRL folder (default: ../shared/data/birl)")
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT, help="output folder (default: tests/data/birl)")
    ap.add_argument("--baxter-wrench", action="store_true", help="add the Baxter wrench stream (+1.3 MB)")
    args = ap.parse_args(argv)
    whole, cycles = iiwa_runs(args.src)
    baxter = [baxter_run(p, args.baxter_wrench) for p in sorted((args.src / "baxter").glob("*.csv"))]
    args.out.mkdir(parents=True, exist_ok=True)
    write_folder([whole], args.out / "iiwa-whole")
    write_folder(cycles, args.out / "iiwa-cycles")
    write_folder(baxter, args.out / "baxter")
    shutil.copyfile(args.src / "LICENSE.txt", args.out / "LICENSE.txt")
    rows = [summary_row(r) for r in [whole, *cycles, *baxter]]
    text = README_HEAD.format(origin=ORIGIN, n_cycles=len(cycles), n_baxter=len(baxter)) + "\n".join(rows) + "\n"
    (args.out / "README.md").write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
