"""Recordings on disk, whatever their format: one factory picks the reader for a file.

pagstream MCAP recordings are read by ``mcap_io``; ROS 2 MCAP bags and ROS 1 ``.bag`` files by
``ros`` (with ``RosOptions`` saying which topics hold the poses and transitions). Callers ask for
runs or for input messages and never need to know which it was.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Sequence
from pathlib import Path

from pagstream import records as rec
from pagstream.errors import DecodeError, InputError
from pagstream.run import Run, nonfinite_samples, run_records

from .mcap_io import iter_messages, read_pagstream_runs
from .ros import RosOptions, is_ros_bag, ros_run

log = logging.getLogger(__name__)

__all__ = ["recording_paths", "read_runs", "read_run", "input_messages"]


RECORDING_SUFFIXES = (".mcap", ".bag", ".db3")


def recording_paths(paths: Sequence[str | os.PathLike]) -> list[Path]:
    """Recordings named directly or found in named folders (``*.mcap``, ROS 1 ``*.bag``, ROS 2
    ``*.db3``), in name order; a rosbag2 folder (with ``metadata.yaml``) is one recording."""
    out: list[Path] = []
    for p in map(Path, paths):
        if p.is_dir() and (p / "metadata.yaml").is_file():
            out.append(p)
        elif p.is_dir():
            found = sorted(f for f in p.iterdir() if f.suffix in RECORDING_SUFFIXES and f.is_file())
            if not found:
                raise InputError(f"{p}: no recordings in this folder ({', '.join(RECORDING_SUFFIXES)})")
            out.extend(found)
        elif p.exists():
            out.append(p)
        else:
            raise InputError(f"{p}: no such file")
    return out


def read_runs(path: str | os.PathLike, ros: RosOptions | None = None) -> list[Run]:
    """Every robot's run in a recording, in name order (a ROS bag holds one)."""
    if is_ros_bag(path):
        return [ros_run(path, ros)]
    return read_pagstream_runs(path)


def read_run(path: str | os.PathLike, ros: RosOptions | None = None) -> Run:
    """The single run of a one-robot recording."""
    runs = read_runs(path, ros)
    if len(runs) != 1:
        raise InputError(
            f"{os.fspath(path)}: holds {len(runs)} robots ({', '.join(r.robot for r in runs)}); expected one"
        )
    return runs[0]


def input_messages(path: str | os.PathLike, ros: RosOptions | None = None) -> list[tuple[str, list]]:
    """``(robot, [(log time ns, stream, JSON bytes), ...])`` per robot of a recording: the robots'
    input streams as they would arrive live (a ROS bag is converted to the design's messages)."""
    name = os.fspath(path)
    if is_ros_bag(name):
        run = ros_run(name, ros)
        bad = nonfinite_samples(run)[0]
        if bad:
            log.warning("%s: %d pose(s) not finite left out", name, bad)
        return [(run.robot, [(t, r.STREAM, rec.dumps(r.to_json())) for t, _, r in run_records(run)])]
    by_robot: dict[str, list] = {}
    for m in iter_messages(name):
        try:
            robot, stream = rec.split_topic(m.topic)
        except DecodeError:
            continue
        if stream in rec.INPUT_STREAMS:
            by_robot.setdefault(robot, []).append((m.log_time, stream, m.data))
    if not by_robot:
        raise InputError(f"{name}: no pag/<robot>/pose, transition, wrench or outcome messages")
    return sorted(by_robot.items())
