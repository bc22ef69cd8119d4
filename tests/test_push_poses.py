"""``RobotPipeline.push_poses``, the live intake's path for one robot's poses of a burst (one
encoder call and one packed block for the kind tracker per burst, the one-sample paths for one
pose): whatever the bursts, the events of pushing the poses one at a time, faults included, and the
kind's features bit for bit (the annotations' kind scores are equal floats); a burst's accepted
poses come before the symbols they complete."""

import numpy as np
import pytest

from pagstream import records as rec
from pagstream.analyzers.model_files import load_models
from pagstream.classifiers import RollingClassifier
from pagstream.kind import KindTracker
from pagstream.pipeline import Fault, RobotPipeline
from pagstream.recorders.sources import read_run

from .conftest import RECORDINGS


@pytest.fixture(scope="module")
def models():
    return load_models()


def _poses() -> list[rec.Pose]:
    """A run with contact (the kind is set from first contact on), with refused and held poses."""
    run = read_run(RECORDINGS / "20160930-HIRO_ERROR-06.mcap")
    poses = [
        rec.Pose(t, tuple(x), tuple(q))
        for t, x, q in zip(run.t.tolist(), run.xyz.tolist(), run.quat.tolist(), strict=True)
    ]
    nan, far = poses[40], poses[200]
    poses[40] = rec.Pose(nan.t_ns, (float("nan"), 0.0, 0.0), nan.quat)  # nonfinite
    poses[90] = rec.Pose(poses[89].t_ns, poses[90].xyz, poses[90].quat)  # duplicate
    poses[120] = rec.Pose(poses[110].t_ns, poses[120].xyz, poses[120].quat)  # backwards
    poses[200] = rec.Pose(far.t_ns + 10**17, far.xyz, far.quat)  # far future: held, then refused
    poses[300] = rec.Pose(poses[300].t_ns, (1e6, 0.0, 0.0), poses[300].quat)  # out of range
    return poses


def _events(models, poses, sizes, received_ns):
    """The events of ``poses`` pushed in bursts of ``sizes`` (0: all of them as one ``PoseBatch``,
    which the faults send pose by pose through the pipeline's checking path: the reference)."""
    p = RobotPipeline("aff", 19, classifier=RollingClassifier.from_models(models), kind=KindTracker.from_models(models))
    if sizes == 0:
        t = np.array([q.t_ns for q in poses], np.int64)
        batch = rec.PoseBatch(t, np.array([q.xyz for q in poses]), np.array([q.quat for q in poses]))
        out = p.push(batch, received_ns)
    else:
        out, i = [], 0
        for n in sizes:
            chunk = poses[i : i + n]
            out += p.push(chunk[0], received_ns) if n == 1 else p.push_poses(chunk, received_ns)
            i += n
            if i >= len(poses):
                break
    out += p.flush()
    # a burst's accepted poses come as its first events, before their symbols: order by sample, poses first
    return sorted(out, key=lambda e: (e.sample, type(e.record) is not rec.Pose)), p.stats()


@pytest.mark.parametrize("clock", [False, True])
def test_bursts_of_poses_give_the_events_of_one_pose_at_a_time(models, clock):
    poses = _poses()
    received_ns = poses[0].t_ns if clock else None  # with a receive clock the far future is refused at once
    one, stats = _events(models, poses, 0, received_ns)
    kinds = [e.record for e in one if type(e.record) is rec.Annotation and e.record.kind]
    assert len(kinds) > 10 and kinds[-1].final and kinds[-1].kind_scores  # the kind is set, to the end
    faults = {e.record.kind for e in one if type(e.record) is Fault}
    assert faults - {"jump"} == {"nonfinite", "duplicate", "backwards", "out_of_range", "future"}
    rng = np.random.default_rng(7)
    for sizes in ([1] * len(poses), [2] * len(poses), [13] * len(poses), rng.integers(1, 40, len(poses)).tolist()):
        assert _events(models, poses, sizes, received_ns) == (one, stats)
