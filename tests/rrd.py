"""Reading written .rrd files back for assertions (rerun.chunk.RrdReader + datafusion)."""

from __future__ import annotations

import warnings
from pathlib import Path

import pyarrow as pa
from rerun.chunk import RrdReader


def file_sink(path: Path, recording_id: str):
    """A ``RerunSink`` writing a recording to the .rrd file ``path`` (close it before reading back)."""
    import rerun as rr

    from pagstream.analyzers.rerun_sink import RerunSink

    stream = rr.RecordingStream("pagstream", recording_id=recording_id)
    stream.save(path)
    return RerunSink(stream)


def store(path: Path):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # files without footer (killed proxies) warn
        return RrdReader(path).stream().collect()


def rows(s, entity: str, index: str = "sample") -> pa.Table:
    return s.reader(index=index, contents=entity).to_arrow_table().sort_by(index)


def ns(table: pa.Table, column: str = "time") -> list[int]:
    return table.column(column).cast(pa.int64()).to_pylist()
