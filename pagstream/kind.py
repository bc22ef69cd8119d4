"""Failure kind from where the part went: task-frame geometry, the grammar and the wrench, per signed axis.

The grammar is coordinate-free by design, so the *direction* of a deviation (+x, -y, +r ...) is
mostly not in it. The kind model therefore reads the run's pose in its task frame — position,
roll/pitch/yaw and the rotation vector relative to the run's first sample (roll/pitch/yaw are not
among a model's default columns: ``default_columns``), jumps of the logger bridged (as the encoder
bridges them), angles unwrapped — at three moments: first contact, the end, and between; per-axis
extremes, the direction of the last few millimetres of path, path lengths and durations per part,
the wrench when the run has one, and the grammar's phase profile.

*First contact* is the end of the run's first behavior segment: the second transition's time in a
recording, the first change of the rolling classifier's behavior online, and the end of the run if
neither happens (one behavior). It is task-agnostic: nothing here knows a behavior's name.

A kind is data. When every training kind is a set of signed axes (``+x-y+r``: ``[+-]`` and an axis
name, repeated; ``none`` is the empty set), ``KindClassifier`` fits one classifier per axis whose
answer is -, 0 or + and combines them into the kind; any other labels get one multi-class
classifier. ``KindTracker`` is the streaming form: poses (and wrench samples) in, the kind and a
score per signed axis out, from first contact on; any chunking gives the batch function's output.

Units: metres, radians, seconds, newtons, newton metres; times are int ns.
"""

from __future__ import annotations

import re
import struct
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numba
import numpy as np
from sklearn.base import BaseEstimator, ClassifierMixin, clone
from sklearn.ensemble import RandomForestClassifier
from sklearn.utils.validation import check_is_fitted, validate_data

from .encoders import DEFAULT_MAX_JUMP, DEFAULT_MAX_SPEED
from .records import POSE_ROW

__all__ = [
    "CHANNELS",
    "EULER",
    "NO_DEVIATION",
    "parse_kind",
    "parse_deviation",
    "signed_axes",
    "kind_label",
    "KindFeatures",
    "kind_features",
    "feature_names",
    "timing_columns",
    "KindClassifier",
    "KindSettings",
    "contact_time",
    "run_features",
    "default_forest",
    "TreeEnsemble",
    "load_forest_kernel",
    "default_columns",
    "kind_matrix",
    "KindTracker",
    "quat_to_rpy",
]

CHANNELS = ("x", "y", "z", "roll", "pitch", "yaw", "rx", "ry", "rz")
"""Pose channels of the task frame, relative to the first sample: position (m), roll/pitch/yaw
(rad, unwrapped) and the rotation since the first sample as a rotation vector in the world frame
(rad; roll/pitch/yaw alone are ill-conditioned near pitch +-90 degrees, where HIRO works, so a
model's default columns leave them out: ``default_columns``)."""
NO_DEVIATION = "none"
"""The kind label of a signed-axis set that is empty (no deviation)."""
TAIL_M = 0.003
"""Path (m) over which the direction of the end of the run is taken."""
WRENCH = ("fx", "fy", "fz", "mx", "my", "mz")
_KIND_RE = re.compile(r"([+-])([A-Za-z][A-Za-z0-9_]*)")


def parse_kind(kind: str) -> dict[str, int] | None:
    """``"+x-y+r"`` -> ``{"x": 1, "y": -1, "r": 1}``; ``"none"`` -> ``{}``; None if ``kind`` is not
    a signed-axis set (any other label, or an axis given twice)."""
    if kind == NO_DEVIATION:
        return {}
    parts = _KIND_RE.findall(kind)
    if not parts or "".join(s + a for s, a in parts) != kind:
        return None
    out = {a: 1 if s == "+" else -1 for s, a in parts}
    return out if len(out) == len(parts) else None


_DEVIATION_RE = re.compile(r"([+-])([A-Za-z][A-Za-z_]*)(\d+(?:\.\d*)?(?:[eE][+-]?\d+)?)")


def parse_deviation(text: str) -> dict[str, float] | None:
    """A run's signed deviation per axis (``pag.run`` metadata ``deviation``, e.g.
    ``"+x0.0075-y0.0085+r0.1745"``: metres or radians) -> ``{"x": 0.0075, "y": -0.0085, "r": 0.1745}``;
    None if ``text`` is not of that form."""
    parts = _DEVIATION_RE.findall(text or "")
    if not parts or "".join(s + a + v for s, a, v in parts) != text:
        return None
    return {a: float(v) * (1 if s == "+" else -1) for s, a, v in parts}


def signed_axes(kinds: Sequence[str]) -> list[str] | None:
    """The axes of a set of kinds, in the order the labels write them (by mean position in the
    labels, then first appearance: ``+x-y+r``, ``+x+r``, ``-y`` give x, y, r), or None unless every
    kind is a signed-axis set (and at least one names an axis)."""
    where: dict[str, list[int]] = {}
    for k in kinds:
        p = parse_kind(k)
        if p is None:
            return None
        for i, a in enumerate(p):
            where.setdefault(a, []).append(i)
    first = list(where)
    return sorted(first, key=lambda a: (float(np.mean(where[a])), first.index(a))) or None


def kind_label(signs: dict[str, int], axes: Sequence[str]) -> str:
    """The label of a signed-axis set, axes in ``axes`` order (``none`` when empty)."""
    return "".join(("+" if signs[a] > 0 else "-") + a for a in axes if signs.get(a, 0)) or NO_DEVIATION


def unit_quaternions(q: np.ndarray, last: np.ndarray | None = None) -> np.ndarray:
    """Rows of ``q`` (n, 4) scaled to unit length (no overflow for huge values, none lost for tiny
    ones); a row with no direction (all zero, or not finite) holds the orientation before it
    (``last``, the run's previous one; identity at the start), so a bad orientation never turns
    the kind features into NaN."""
    scale = np.abs(q).max(axis=1, keepdims=True)
    ok = np.isfinite(scale[:, 0]) & (scale[:, 0] > 0)
    with np.errstate(all="ignore"):
        u = q / scale
        u /= np.sqrt((u**2).sum(axis=1, keepdims=True))
    for i in np.flatnonzero(~ok).tolist():
        u[i] = u[i - 1] if i else (np.array([0.0, 0.0, 0.0, 1.0]) if last is None else last)
    return u


def quat_to_rpy(q: np.ndarray) -> np.ndarray:
    """Roll, pitch, yaw (rad; R = Rz(yaw) Ry(pitch) Rx(roll)) of unit quaternions (x, y, z, w), shape (n, 3)."""
    q = np.asarray(q, dtype=float).reshape(-1, 4)
    x, y, z, w = q.T
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return np.stack([roll, pitch, yaw], axis=1)


def feature_names(wrench: bool = True) -> list[str]:
    """Column names of ``KindFeatures.features`` (without the grammar profile, which follows them)."""
    names = [
        f"{part}_{c}"
        for part in ("contact", "end", "between", "min", "max", "after_min", "after_max")
        for c in CHANNELS
    ]
    names += ["tail_x", "tail_y", "tail_z", "path_approach_m", "path_after_m", "path_m"]
    names += ["duration_approach_s", "duration_after_s", "duration_s"]
    if wrench:
        names += [f"wrench_{s}_{w}" for s in ("mean", "min", "max", "end") for w in WRENCH]
    return names


def timing_columns(wrench: bool = True) -> list[int]:
    """Indices of the timing columns (durations, s) of ``feature_names(wrench)``: the ablation without them."""
    return [i for i, n in enumerate(feature_names(wrench)) if n.startswith("duration")]


# The state of KindFeatures is one float64 array, so a kernel call passes few arrays: pose
# channels and their running values, orientations, path, contact values, wrench sums; then
# int64 slots (read through an int64 view of the same memory).
_RAW, _REL, _MIN, _MAX, _AMIN, _AMAX = 0, 6, 15, 24, 33, 42  # 6 raw channels, then 9-channel rows
_Q, _QC, _PATH, _CREL, _CPATH = 51, 55, 59, 60, 69  # last unit orientation, correction, path (m), at contact
_W0, _WSUM, _WMIN, _WMAX, _WLAST = 70, 76, 82, 88, 94  # wrench: first sample, then relative to it
_F_SIZE = 100
_N, _T0, _TLAST, _TC, _CONTACT, _HEAD, _COUNT, _WN, _HELD = range(9)  # int64 slots, after the floats
_ST_SIZE = _F_SIZE + 9
_GEOMETRY = 7 * len(CHANNELS) + 9  # the pose, path and duration columns
_TAIL_ROWS = 64  # first capacity of the tail (rows of path and position), doubled when full


def _initial_state() -> np.ndarray:
    st = np.zeros(_ST_SIZE)
    st[_Q + 3] = st[_QC + 3] = 1.0
    for a, v in ((_AMIN, np.inf), (_AMAX, -np.inf)):
        st[a : a + 9] = v
    for a, v in ((_WMIN, np.inf), (_WMAX, -np.inf)):
        st[a : a + 6] = v
    return st


@numba.njit(cache=True, inline="always")
def _qmul(ax, ay, az, aw, bx, by, bz, bw):
    """The Hamilton product of quaternions (x, y, z, w)."""
    return (
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    )


@numba.njit(cache=True, inline="always")
def _unit(st, qx, qy, qz, qw, first):
    """``unit_quaternions`` of one orientation: scaled to unit length, or, with no direction (all
    zero or not finite), the run's previous one (identity at the start); and whether it had one."""
    scale = max(abs(qx), abs(qy), abs(qz), abs(qw))
    finite = np.isfinite(qx) and np.isfinite(qy) and np.isfinite(qz) and np.isfinite(qw)
    if not (finite and scale > 0):
        if first:
            return 0.0, 0.0, 0.0, 1.0, False
        return st[_Q], st[_Q + 1], st[_Q + 2], st[_Q + 3], False
    x, y, z, w = qx / scale, qy / scale, qz / scale, qw / scale
    norm = np.sqrt(x * x + y * y + z * z + w * w)
    return x / norm, y / norm, z / norm, w / norm, True


@numba.njit(cache=True, inline="always")
def _rpy(x, y, z, w):
    """``quat_to_rpy`` of one unit quaternion."""
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = np.arcsin(min(max(2 * (w * y - z * x), -1.0), 1.0))
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw


@numba.njit(cache=True, inline="always")
def _rotvec(x, y, z, w):
    """The rotation vector (rad) of a quaternion (x, y, z, w), the shorter way round."""
    if w < 0:
        x, y, z, w = -x, -y, -z, -w
    s = np.sqrt(x * x + y * y + z * z)
    scale = 2 * np.arctan2(s, w) / s if s > 1e-12 else 2.0
    return x * scale, y * scale, z * scale


@numba.njit(cache=True, inline="always")
def _extremes(st, lo, hi, c, v):
    """Running minimum and maximum of channel ``c`` (slots ``lo + c``, ``hi + c``); NaN sticks."""
    m = st[lo + c]
    if v < m or v != v:
        st[lo + c] = v
    m = st[hi + c]
    if v > m or v != v:
        st[hi + c] = v


@numba.njit(cache=True, inline="always")
def _turn(a, b):
    """The step from angle ``a`` to ``b`` (rad), wrapped to [-pi, pi)."""
    return (b - a + np.pi) % (2 * np.pi) - np.pi


@numba.njit(cache=True, inline="always")
def _step(st, iv, t, row, max_speed, max_jump):
    """One accepted pose (``row``: t bits, x y z, quaternion x y z w) into the state; the step
    (displacement, change of angles) is left out at a jump, as in ``KindFeatures``."""
    first = iv[_N] == 0
    ux, uy, uz, uw, usable = _unit(st, row[4], row[5], row[6], row[7], first)
    if not usable:
        iv[_HELD] += 1
    roll, pitch, yaw = _rpy(ux, uy, uz, uw)
    if first:
        iv[_T0] = t
        st[_RAW], st[_RAW + 1], st[_RAW + 2] = row[1], row[2], row[3]
        st[_RAW + 3], st[_RAW + 4], st[_RAW + 5] = roll, pitch, yaw
        st[_QC], st[_QC + 1], st[_QC + 2], st[_QC + 3] = -ux, -uy, -uz, uw
        st[_Q], st[_Q + 1], st[_Q + 2], st[_Q + 3] = ux, uy, uz, uw
    dx, dy, dz = row[1] - st[_RAW], row[2] - st[_RAW + 1], row[3] - st[_RAW + 2]
    dr, dp, dw = _turn(st[_RAW + 3], roll), _turn(st[_RAW + 4], pitch), _turn(st[_RAW + 5], yaw)
    st[_RAW], st[_RAW + 1], st[_RAW + 2] = row[1], row[2], row[3]
    st[_RAW + 3], st[_RAW + 4], st[_RAW + 5] = roll, pitch, yaw
    dist = np.sqrt(dx * dx + dy * dy + dz * dz)
    reach = max_jump
    if max_speed >= 0:
        reach = min(reach, max_speed * (t - (t if first else iv[_TLAST])) / 1e9)
    jump = not first and dist > reach
    if jump:
        dx = dy = dz = dr = dp = dw = dist = 0.0
    st[_REL] += dx
    st[_REL + 1] += dy
    st[_REL + 2] += dz
    st[_REL + 3] += dr
    st[_REL + 4] += dp
    st[_REL + 5] += dw
    cx, cy, cz, cw = st[_QC], st[_QC + 1], st[_QC + 2], st[_QC + 3]
    if jump:  # q_k * c' = q_{k-1} * c
        ax, ay, az, aw = _qmul(-ux, -uy, -uz, uw, st[_Q], st[_Q + 1], st[_Q + 2], st[_Q + 3])
        cx, cy, cz, cw = _qmul(ax, ay, az, aw, cx, cy, cz, cw)
        st[_QC], st[_QC + 1], st[_QC + 2], st[_QC + 3] = cx, cy, cz, cw
    rx, ry, rz, rw = _qmul(ux, uy, uz, uw, cx, cy, cz, cw)
    st[_REL + 6], st[_REL + 7], st[_REL + 8] = _rotvec(rx, ry, rz, rw)
    st[_Q], st[_Q + 1], st[_Q + 2], st[_Q + 3] = ux, uy, uz, uw
    st[_PATH] += dist
    after = iv[_CONTACT] != 0
    for c in range(9):
        _extremes(st, _MIN, _MAX, c, st[_REL + c])
        if after:
            _extremes(st, _AMIN, _AMAX, c, st[_REL + c])
    iv[_N] += 1
    iv[_TLAST] = t


@numba.njit(cache=True)  # keeps the GIL: calls of a few us, as the encoder's
def _pose_kernel(blk, start, st, tail, max_speed, max_jump) -> int:
    """Accepted poses ``blk[start:]`` (rows of 8 float64: the time's int64 bits in ns, x y z in m,
    quaternion x y z w) into the state ``st``, one at a time (any chunking does the same float
    operations in the same order); ``max_speed < 0``: no speed limit. The tail ``tail[head :
    head + count]`` holds (path, x, y, z) of the poses within ``TAIL_M`` of path of the latest one
    and the last one before them. Returns the index reached: ``blk.shape[0]``, less when the tail
    needs more rows (the caller grows it and calls again from there), -1 on inconsistent arrays
    (shapes and tail slots are checked before any write)."""
    if st.shape[0] != _ST_SIZE or blk.shape[1] != 8 or tail.shape[1] != 4 or start < 0:
        return -1
    iv = st[_F_SIZE:].view(np.int64)
    times = blk.view(np.int64)
    cap = tail.shape[0]
    head, count = iv[_HEAD], iv[_COUNT]
    if head < 0 or count < 0 or head + count > cap:
        return -1
    for k in range(start, blk.shape[0]):
        if head + count >= cap:
            if 2 * head < cap:
                iv[_HEAD], iv[_COUNT] = head, count
                return k
            tail[:count] = tail[head : head + count].copy()
            head = 0
        _step(st, iv, times[k, 0], blk[k], max_speed, max_jump)
        i = head + count
        tail[i, 0], tail[i, 1], tail[i, 2], tail[i, 3] = st[_PATH], st[_REL], st[_REL + 1], st[_REL + 2]
        count += 1
        limit = st[_PATH] - TAIL_M
        while count >= 2 and tail[head + 1, 0] <= limit:
            head += 1
            count -= 1
    iv[_HEAD], iv[_COUNT] = head, count
    return blk.shape[0]


@numba.njit(cache=True)  # keeps the GIL: calls of a few us, as the encoder's
def _wrench_kernel(w, st) -> int:
    """Wrench samples ``w`` (n, 6: N, N m) into the state, one at a time; rows with a value that is
    not finite are skipped. Returns the rows taken, -1 on bad shapes."""
    if st.shape[0] != _ST_SIZE or w.shape[1] != 6:
        return -1
    iv = st[_F_SIZE:].view(np.int64)
    taken = 0
    for k in range(w.shape[0]):
        finite = True
        for c in range(6):
            finite = finite and np.isfinite(w[k, c])
        if not finite:
            continue
        if iv[_WN] == 0:
            st[_W0 : _W0 + 6] = w[k]
        for c in range(6):
            v = w[k, c] - st[_W0 + c]
            st[_WSUM + c] += v
            st[_WMIN + c] = min(st[_WMIN + c], v)
            st[_WMAX + c] = max(st[_WMAX + c], v)
            st[_WLAST + c] = v
        iv[_WN] += 1
        taken += 1
    return taken


@numba.njit(cache=True)  # keeps the GIL: calls of a few us, as the encoder's
def _features_kernel(st, tail, out, wrench) -> int:
    """The pose, path, duration (and with ``wrench`` the wrench) columns of the state into
    ``out[:_GEOMETRY]`` (``[:_GEOMETRY + 24]``); 0, or -1 on bad shapes."""
    if st.shape[0] != _ST_SIZE or tail.shape[1] != 4 or out.shape[0] < _GEOMETRY + (24 if wrench else 0):
        return -1
    iv = st[_F_SIZE:].view(np.int64)
    head, count = iv[_HEAD], iv[_COUNT]
    if head < 0 or count < 0 or head + count > tail.shape[0]:
        return -1
    touched = iv[_CONTACT] != 0
    c0, lo, hi = (_CREL, _AMIN, _AMAX) if touched else (_REL, _REL, _REL)
    for c in range(9):
        rel, at = st[_REL + c], st[c0 + c]
        row = (at, rel, rel - at, st[_MIN + c], st[_MAX + c], st[lo + c] - at, st[hi + c] - at)
        for part in range(7):
            out[part * 9 + c] = row[part]
    tx = ty = tz = 0.0
    if count:
        a, b = head, head + count - 1
        tx, ty, tz = tail[b, 1] - tail[a, 1], tail[b, 2] - tail[a, 2], tail[b, 3] - tail[a, 3]
        norm = np.sqrt(tx * tx + ty * ty + tz * tz)
        norm = 1e-9 if 1e-9 > norm else norm
        tx, ty, tz = tx / norm, ty / norm, tz / norm
    path_c = st[_CPATH] if touched else st[_PATH]
    t_c = iv[_TC] if touched else iv[_TLAST]
    rest = (tx, ty, tz, path_c, st[_PATH] - path_c, st[_PATH],
            (t_c - iv[_T0]) / 1e9, (iv[_TLAST] - t_c) / 1e9, (iv[_TLAST] - iv[_T0]) / 1e9)  # fmt: skip
    for j in range(9):
        out[63 + j] = rest[j]
    if wrench:
        n = iv[_WN]
        for c in range(6):
            if n:
                out[_GEOMETRY + c] = st[_WSUM + c] / n
                out[_GEOMETRY + 6 + c] = st[_WMIN + c]
                out[_GEOMETRY + 12 + c] = st[_WMAX + c]
                out[_GEOMETRY + 18 + c] = st[_WLAST + c]
            else:
                for p in range(4):
                    out[_GEOMETRY + 6 * p + c] = np.nan
    return 0


class KindFeatures:
    """The kind features of one run, as its samples arrive (pure, O(1) memory per run but the tail).

    ``push(t, xyz, quat)`` adds accepted poses (int ns, m, quaternions x y z w); ``contact()``
    marks first contact at the latest pose; ``push_wrench(t, w)`` adds wrench samples (N, N m);
    ``push_symbols(s)`` adds grammar symbols; ``features()`` is the feature row of the run so far.
    Every update is a compiled sequential recurrence over the samples (running sums and extremes,
    one pose or wrench sample at a time), so any chunking gives the same bits, at a cost per
    sample that does not depend on the run's length; only the tail (the last ``TAIL_M`` of path)
    is kept.

    Parameters
    ----------
    max_speed, max_jump : float
        The jump rule of the encoder (m/s, m): a pose further than ``min(max_jump, max_speed * dt)``
        from the previous one is a change of reference; its displacement (and its change of
        angles) is left out, so the pose goes on from where it was.
    base : int
        Alphabet size of the grammar profile (0: no grammar columns).
    n_phases : int
        Equal parts of the path of the grammar profile.
    wrench : bool
        Whether the wrench columns are present (NaN while the run has no wrench sample).
    """

    def __init__(
        self,
        max_speed: float | None = DEFAULT_MAX_SPEED,
        max_jump: float = DEFAULT_MAX_JUMP,
        base: int = 19,
        n_phases: int = 4,
        wrench: bool = True,
    ):
        from .features import PhaseCounts

        self.max_speed, self.max_jump = max_speed, max_jump
        self.base, self.n_phases, self.wrench = base, n_phases, wrench
        self._phases = PhaseCounts(n_phases, base) if base else None
        self._speed = -1.0 if max_speed is None else float(max_speed)
        self._st = _initial_state()
        self._iv = self._st[_F_SIZE:].view(np.int64)
        self._tail = np.zeros((_TAIL_ROWS, 4))
        self._profile = n_phases * base if base else 0
        self.width = _GEOMETRY + (24 if wrench else 0) + self._profile
        """Columns of the feature row: ``feature_names(wrench)``, then the grammar profile."""

    @property
    def in_contact(self) -> bool:
        return bool(self._iv[_CONTACT])

    @property
    def n(self) -> int:
        """Poses pushed."""
        return int(self._iv[_N])

    @property
    def t_last(self) -> int:
        """Time of the latest pose (ns; 0 before any)."""
        return int(self._iv[_TLAST])

    @property
    def orientations_held(self) -> int:
        """Poses pushed with no usable orientation (all zero or not finite): the one before held."""
        return int(self._iv[_HELD])

    def push(self, t, xyz, quat) -> None:
        """Add accepted poses: times (int ns, increasing), positions (m), quaternions (x, y, z, w)."""
        t = np.asarray(t, dtype=np.int64).reshape(-1)
        if not t.size:
            return
        blk = np.empty((t.size, 8))
        blk.view(np.int64)[:, 0] = t
        blk[:, 1:4] = np.asarray(xyz, dtype=float).reshape(-1, 3)
        blk[:, 4:] = np.asarray(quat, dtype=float).reshape(-1, 4)
        self.push_block(blk)

    def push_block(self, blk: np.ndarray) -> None:
        """Add accepted poses as rows of 8 float64 (C order): the time's int64 bits (ns), x y z (m),
        quaternion x y z w; what ``push`` builds, and the live queue holds."""
        k = 0
        while k < blk.shape[0]:
            k = _pose_kernel(blk, k, self._st, self._tail, self._speed, float(self.max_jump))
            if k < 0:
                raise ValueError("kind features: inconsistent state or pose block")
            if k < blk.shape[0]:  # the tail is full: twice the rows, the held ones first
                head, count = int(self._iv[_HEAD]), int(self._iv[_COUNT])
                tail = np.zeros((2 * self._tail.shape[0], 4))
                tail[:count] = self._tail[head : head + count]
                self._tail, self._iv[_HEAD] = tail, 0

    def contact(self) -> None:
        """First contact is at the latest pose (only the first call counts)."""
        st, iv = self._st, self._iv
        if not iv[_CONTACT] and iv[_N]:
            st[_CREL : _CREL + 9] = st[_REL : _REL + 9]
            st[_CPATH] = st[_PATH]
            iv[_TC] = iv[_TLAST]
            st[_AMIN : _AMIN + 9] = st[_AMAX : _AMAX + 9] = st[_REL : _REL + 9]
            iv[_CONTACT] = 1

    def push_wrench(self, t, w) -> None:
        """Add wrench samples (Fx Fy Fz in N, Mx My Mz in N m), shape (n, 6)."""
        w = np.ascontiguousarray(np.asarray(w, dtype=float).reshape(-1, 6))
        if w.size and _wrench_kernel(w, self._st) < 0:
            raise ValueError("kind features: inconsistent state")

    def push_symbols(self, symbols) -> None:
        """Add grammar symbols (the run's, in order)."""
        if self._phases is not None:
            self._phases.push(np.asarray(symbols, dtype=np.int64).reshape(-1))

    def push_symbol(self, symbol: int) -> None:
        """``push_symbols`` of one int (the live path)."""
        if self._phases is not None:
            self._phases.push_one(symbol)

    def features(self) -> np.ndarray:
        """The feature row of the run so far, shape (width,); before first contact the contact is now."""
        out = np.empty(self.width)
        if _features_kernel(self._st, self._tail, out, self.wrench) < 0:
            raise ValueError("kind features: inconsistent state")
        if self._phases is not None:
            out[out.size - self._profile :] = self._phases.profile()
        return out


def kind_features(
    t,
    xyz,
    quat=None,
    *,
    contact_ns: int | None = None,
    wrench_t=None,
    wrench=None,
    symbols=None,
    max_speed: float | None = DEFAULT_MAX_SPEED,
    max_jump: float = DEFAULT_MAX_JUMP,
    base: int = 19,
    n_phases: int = 4,
    use_wrench: bool = True,
) -> np.ndarray:
    """The batch function: the kind feature row of a whole run (first contact at the last pose at
    or before ``contact_ns``; None: at the end), one push of every input."""
    t = np.asarray(t, dtype=np.int64).reshape(-1)
    quat = np.tile([0.0, 0.0, 0.0, 1.0], (t.size, 1)) if quat is None else np.asarray(quat, dtype=float)
    f = KindFeatures(max_speed, max_jump, base, n_phases, use_wrench)
    k = t.size if contact_ns is None else int(np.searchsorted(t, contact_ns, side="right"))
    f.push(t[:k], np.asarray(xyz)[:k], quat[:k])
    if contact_ns is not None:
        f.contact()
    f.push(t[k:], np.asarray(xyz)[k:], quat[k:])
    if wrench is not None and use_wrench:
        f.push_wrench(wrench_t, wrench)
    if symbols is not None:
        f.push_symbols(symbols)
    return f.features()


class TreeEnsemble:
    """A fitted forest of decision trees as a few flat arrays: the same ``predict_proba`` as the
    scikit-learn forest it came from, loaded from a model file in milliseconds (skops reads a
    forest tree by tree, ~15 ms each) and scored without per-call validation.

    Built with ``TreeEnsemble.from_forest(fitted_forest)``; ``classes_`` are the forest's.
    """

    def __init__(self, classes, left, right, feature, threshold, nan_left, value, roots, depth):
        self.classes_ = classes
        self.left, self.right, self.feature, self.threshold = left, right, feature, threshold
        self.nan_left, self.value, self.roots, self.depth = nan_left, value, roots, depth

    @classmethod
    def from_forest(cls, forest) -> TreeEnsemble:
        """From a fitted ``RandomForestClassifier`` / ``ExtraTreesClassifier`` (single output)."""
        parts, off, roots = [], 0, []
        for t in forest.estimators_:
            tr = t.tree_
            v = tr.value[:, 0, :]
            v = v / np.where(v.sum(axis=1, keepdims=True) > 0, v.sum(axis=1, keepdims=True), 1.0)
            leaf = tr.children_left < 0
            nan_left = getattr(tr, "missing_go_to_left", np.zeros(tr.node_count, np.uint8)).astype(bool)
            parts.append((np.where(leaf, -1, tr.children_left + off), np.where(leaf, -1, tr.children_right + off),
                          np.where(leaf, 0, tr.feature), tr.threshold, nan_left, v))  # fmt: skip
            roots.append(off)
            off += tr.node_count
        cat = [np.concatenate([p[i] for p in parts]) for i in range(6)]
        depth = max(t.tree_.max_depth for t in forest.estimators_)
        return cls(np.asarray(forest.classes_), cat[0].astype(np.int64), cat[1].astype(np.int64),
                   cat[2].astype(np.int64), cat[3].astype(np.float64), cat[4], cat[5], np.array(roots, np.int64),
                   int(depth))  # fmt: skip

    def predict_proba(self, X) -> np.ndarray:
        """Mean over trees of each tree's leaf class fractions, shape (n, classes). Features are
        compared in float32, as scikit-learn's trees do; NaN follows each split's learned side.
        Compiled (numba): every node and feature index is checked before it is read, and a walk
        stops after as many steps as the forest has nodes, so a corrupt model file gives a
        ``ValueError``, never a read outside the arrays."""
        X = np.ascontiguousarray(np.asarray(X, dtype=np.float32), dtype=np.float64)
        if X.ndim != 2:
            raise ValueError(f"kind forest: expected a 2-D feature array, got shape {X.shape}")
        nodes, value = self.table()
        out = np.zeros((X.shape[0], value.shape[1]))
        cols = np.arange(X.shape[1], dtype=np.int64)
        if _forest_kernel(X, cols, nodes, value, np.ascontiguousarray(self.roots, dtype=np.int64), out) != 0:
            raise ValueError("kind forest: the model's tree arrays are inconsistent (corrupt model file?)")
        return out / self.roots.size

    def table(self) -> tuple[np.ndarray, np.ndarray]:
        """The nodes as one table for the compiled walk, made once per object (never saved): rows of
        (threshold, left, right, 2 * feature + NaN-goes-left; left -1 at a leaf), and the leaf
        class fractions. One row is 32 bytes, so a walk touches one cache line per node."""
        cached = self.__dict__.get("_table")
        if cached is None:
            big = 2**40  # indices clipped to [-1, 2^40]: exact in float64, beyond any table, so still refused
            code = 2 * np.clip(np.asarray(self.feature, np.int64), -1, big) + np.asarray(self.nan_left, bool)
            kids = [np.clip(np.asarray(a, np.int64), -1, big) for a in (self.left, self.right)]
            nodes = np.c_[self.threshold, kids[0], kids[1], code].astype(np.float64)
            cached = self.__dict__["_table"] = (np.ascontiguousarray(nodes), np.ascontiguousarray(self.value, float))
        return cached

    def __getstate__(self):
        return {k: v for k, v in self.__dict__.items() if k != "_table"}


@numba.njit(cache=True, inline="always")
def _leaf(x, cols, nodes, root) -> int:
    """The leaf of the tree at ``root`` that row ``x`` reaches (feature f read as ``x[cols[f]]``,
    compared in float32 as scikit-learn's trees do; NaN follows the split's learned side), or -1
    on an inconsistent table: every index is checked before it is read, and a walk stops after
    as many steps as the table has nodes (a cyclic tree)."""
    m = nodes.shape[0]
    node, steps = root, 0
    while True:
        if node < 0 or node >= m or steps > m:
            return -1
        left = int(nodes[node, 1])
        if left < 0:
            return node
        code = int(nodes[node, 3])
        f = code // 2
        if f < 0 or f >= cols.shape[0] or cols[f] < 0 or cols[f] >= x.shape[0]:
            return -1
        v = x[cols[f]]
        go_left = code % 2 == 1 if np.isnan(v) else np.float64(np.float32(v)) <= nodes[node, 0]
        node = left if go_left else int(nodes[node, 2])
        steps += 1


@numba.njit(cache=True, nogil=True)
def _forest_kernel(X, cols, nodes, values, roots, out) -> int:
    """Sum over trees, in tree order, of the leaf class fractions of each row of ``X`` into ``out``
    (n, classes; ``TreeEnsemble.table``'s nodes and values); 0, or -1 on inconsistent arrays."""
    if nodes.shape[1] != 4 or values.shape[0] != nodes.shape[0] or out.shape[0] != X.shape[0]:
        return -1
    if out.shape[1] != values.shape[1]:
        return -1
    for i in range(X.shape[0]):
        for j in range(roots.shape[0]):
            node = _leaf(X[i], cols, nodes, roots[j])
            if node < 0:
                return -1
            for c in range(values.shape[1]):
                out[i, c] += values[node, c]
    return 0


@numba.njit(cache=True)  # keeps the GIL: calls of a few us, as the encoder's
def _axes_kernel(x, cols, nodes, values, roots, tree_axis, out) -> int:
    """Sum over trees, in tree order, of each tree's leaf values into ``out[tree_axis[tree]]``
    (``KindClassifier._packed``'s table, as ``TreeEnsemble.table``'s with the axes' trees in one);
    0, or -1 on inconsistent arrays."""
    if nodes.shape[1] != 4 or values.shape[0] != nodes.shape[0] or values.shape[1] != out.shape[1]:
        return -1
    if tree_axis.shape[0] != roots.shape[0]:
        return -1
    for j in range(roots.shape[0]):
        node = _leaf(x, cols, nodes, roots[j])
        a = tree_axis[j]
        if node < 0 or a < 0 or a >= out.shape[0]:
            return -1
        for c in range(out.shape[1]):
            out[a, c] += values[node, c]
    return 0


def load_forest_kernel() -> None:
    """Load the compiled kind kernels (the forests' and the features') now rather than at a
    robot's first symbol or contact (from numba's cache a few tenths of a second; the first
    compile on a new install a few seconds)."""
    leaf = np.full(1, -1, np.int64)
    one = TreeEnsemble(np.zeros(1), leaf, leaf, np.zeros(1, np.int64), np.zeros(1), np.zeros(1, bool),
                       np.ones((1, 1)), np.zeros(1, np.int64), 0)  # fmt: skip
    one.predict_proba(np.zeros((1, 1)))
    _axes_kernel(np.zeros(1), np.zeros(1, np.int64), np.zeros((1, 4)), np.zeros((1, 3)), np.zeros(0, np.int64),
                 np.zeros(0, np.int64), np.zeros((1, 3)))  # fmt: skip
    f = KindFeatures()
    f.push([0], [[0.0, 0.0, 0.0]], [[0.0, 0.0, 0.0, 1.0]])
    f.push_wrench([0], np.zeros((1, 6)))
    f.features()


def default_forest(random_state: int = 0) -> RandomForestClassifier:
    """The per-axis classifier: 200 trees, 30% of the features per split, fixed seed (deterministic).
    Chosen on HIRO dev CV (unbalanced weights and 30% features beat balanced weights and sqrt)."""
    return RandomForestClassifier(n_estimators=200, max_features=0.3, random_state=random_state)


def _compact(est):
    """A fitted tree forest as a ``TreeEnsemble`` (same predictions); any other estimator as is."""
    trees = getattr(est, "estimators_", None)
    if trees is not None and all(hasattr(t, "tree_") for t in trees) and getattr(est, "n_outputs_", 1) == 1:
        return TreeEnsemble.from_forest(est)
    return est


class KindClassifier(ClassifierMixin, BaseEstimator):
    """The kind of a failed run from its feature row: one classifier per signed axis, combined.

    When every training label is a signed-axis set (``parse_kind``), each axis gets a copy of
    ``estimator`` trained on that axis's sign (-1, 0, +1) and a run's score for a kind is the product
    of its axes' sign probabilities (``combine="known"``: the training kinds compete; ``"any"``:
    each axis's likeliest sign, so a combination never seen in training can be answered). Any
    other labels: one multi-class copy of ``estimator``.

    Parameters
    ----------
    estimator : classifier or None
        Per-axis (or multi-class) classifier; None: ``default_forest()``.
    columns : sequence of int or None
        Feature columns used (None: all), e.g. without the timing columns for the ablation.
    combine : {"known", "any"}
    """

    _CACHES = ("_col_index", "_packed_forests", "_known_kinds")  # made on use, never saved

    def __init__(self, estimator=None, columns: Sequence[int] | None = None, combine: str = "known"):
        self.estimator = estimator
        self.columns = columns
        self.combine = combine

    def __getstate__(self):
        state = super().__getstate__()
        return {k: v for k, v in state.items() if k not in self._CACHES}

    def _cols(self, X: np.ndarray) -> np.ndarray:
        if self.columns is None:
            return X
        cached = self.__dict__.get("_col_index")
        if cached is None or cached[0] is not self.columns:  # an index array, made once (~5 us a call)
            cached = self.__dict__["_col_index"] = (self.columns, np.asarray(list(self.columns), dtype=np.intp))
        return X[:, cached[1]]

    def fit(self, X, y):
        X, y = validate_data(self, X, y, ensure_all_finite="allow-nan")
        if self.combine not in ("known", "any"):
            raise ValueError(f"combine must be 'known' or 'any', not {self.combine!r}")
        y = np.asarray(y).astype(str)
        self.classes_ = np.unique(y)
        base = self.estimator if self.estimator is not None else default_forest()
        axes = signed_axes(self.classes_.tolist())
        self.axes_ = axes or []
        Xc = self._cols(X)
        if axes is None:
            self.estimators_ = [_compact(clone(base).fit(Xc, y))]
            return self
        signs = {k: parse_kind(k) for k in self.classes_.tolist()}
        self.signs_ = np.array([[signs[k].get(a, 0) for a in axes] for k in self.classes_.tolist()])
        lab = np.array([[signs[k].get(a, 0) for a in axes] for k in y.tolist()])
        self.estimators_ = []
        for j in range(len(axes)):
            est = clone(base)
            self.estimators_.append(_compact(est.fit(Xc, lab[:, j])) if len(set(lab[:, j])) > 1 else None)
        self._constant = lab[0]
        return self

    def axis_proba(self, X) -> np.ndarray:
        """P(sign) per axis, shape (n, axes, 3): columns -, 0, + (signed-axis kinds only)."""
        check_is_fitted(self)
        return self._axis_proba(validate_data(self, X, reset=False, ensure_all_finite="allow-nan"))

    def _axis_proba(self, X: np.ndarray) -> np.ndarray:
        """``axis_proba`` of an already validated float array (the live path: scikit-learn's
        validation costs ~0.3 ms a call, more than the forests)."""
        Xc = self._cols(X)
        out = np.zeros((X.shape[0], len(self.axes_), 3))
        for j, est in enumerate(self.estimators_ if self.axes_ else []):
            if est is None:
                out[:, j, int(self._constant[j]) + 1] = 1.0
                continue
            p = est.predict_proba(Xc)
            for col, c in enumerate(est.classes_.tolist()):
                out[:, j, int(c) + 1] = p[:, col]
        return out

    def _axis_proba_row(self, x: np.ndarray) -> np.ndarray:
        """``_axis_proba`` of one feature row (float64, the model's width), shape (axes, 3): every
        axis's compiled forest walked in one kernel call, reading the row's columns in place (the
        live evaluation: the same sums in the same order, so the same bits)."""
        packed = self._packed()
        if packed is None:
            return self._axis_proba(x[None, :])[0]
        cols, nodes, values, roots, tree_axis, n_trees = packed
        out = np.zeros((len(self.axes_), 3))
        if _axes_kernel(x, cols, nodes, values, roots, tree_axis, out) != 0:
            raise ValueError("kind forest: the model's tree arrays are inconsistent (corrupt model file?)")
        for j, n in enumerate(n_trees):
            if n:
                out[j] /= n
            else:
                out[j, int(self._constant[j]) + 1] = 1.0
        return out

    def _packed(self):
        """The per-axis forests as one node table (made once per fit; None unless every axis has a
        compiled forest or a constant): columns read, nodes (threshold, left, right, 2 * feature +
        NaN-goes-left; left -1 at a leaf), leaf values per sign (-, 0, +), tree roots, each tree's
        axis, trees per axis. One row of nodes is 32 bytes, so a walk touches one cache line per
        node instead of four arrays' (what a once-a-second evaluation mostly waits for)."""
        cached = self.__dict__.get("_packed_forests")
        if cached is not None and cached[0] is self.estimators_:
            return cached[1]
        ests = self.estimators_ if self.axes_ else []
        packed = None
        if ests and all(e is None or isinstance(e, TreeEnsemble) for e in ests):
            nodes, values, roots, axis, n_trees, off = [], [], [], [], [], 0
            for j, e in enumerate(ests):
                n_trees.append(0 if e is None else int(e.roots.size))
                if e is None:
                    continue
                table, value = e.table()
                table = table.copy()
                table[:, 1:3] = np.where(table[:, 1:3] < 0, -1, table[:, 1:3] + off)
                nodes.append(table)
                v = np.zeros((e.left.size, 3))
                v[:, [int(c) + 1 for c in e.classes_.tolist()]] = value
                values.append(v)
                roots.append(e.roots + off)
                axis.append(np.full(e.roots.size, j, np.int64))
                off += e.left.size
            cols = np.arange(self.n_features_in_) if self.columns is None else np.asarray(list(self.columns))
            packed = (cols.astype(np.int64), np.ascontiguousarray(np.concatenate(nodes), dtype=np.float64),
                      np.concatenate(values), np.concatenate(roots).astype(np.int64), np.concatenate(axis),
                      n_trees) if nodes else None  # fmt: skip
        self.__dict__["_packed_forests"] = (self.estimators_, packed)
        return packed

    def axis_scores(self, X) -> np.ndarray:
        """A signed score per axis, P(+) - P(-) in [-1, 1], shape (n, axes)."""
        p = self.axis_proba(X)
        return p[:, :, 2] - p[:, :, 0]

    def predict_proba(self, X) -> np.ndarray:
        """Scores of the training kinds (``classes_``), rows summing to 1."""
        check_is_fitted(self)
        if not self.axes_:
            X = validate_data(self, X, reset=False, ensure_all_finite="allow-nan")
            return self.estimators_[0].predict_proba(self._cols(X))
        return self._kind_proba(self.axis_proba(X))

    def predict(self, X) -> np.ndarray:
        if self.axes_:
            return self.predict_from_axes(self.axis_proba(X))
        return self.classes_[np.argmax(self.predict_proba(X), axis=1)]

    def _kind_proba(self, p: np.ndarray) -> np.ndarray:
        """Scores of the training kinds from ``axis_proba``'s output, rows summing to 1."""
        idx = self.signs_ + 1  # (kinds, axes)
        score = np.prod(p[:, np.arange(len(self.axes_))[None, :], idx], axis=2)  # (n, kinds)
        total = score.sum(axis=1, keepdims=True)
        return np.where(total > 0, score / np.where(total > 0, total, 1.0), 1.0 / len(self.classes_))

    def _known(self) -> dict:
        """The training kinds by their signs per axis (made once per fit: the live path asks often)."""
        cached = self.__dict__.get("_known_kinds")
        if cached is None or cached[0] is not self.classes_:
            known = {tuple(row): k for row, k in zip(self.signs_.tolist(), self.classes_.tolist(), strict=True)}
            cached = self.__dict__["_known_kinds"] = (self.classes_, known)
        return cached[1]

    def predict_from_axes(self, p: np.ndarray) -> np.ndarray:
        """The kinds from ``axis_proba``'s output (signed-axis kinds), so one forest pass gives
        both the kind and the per-axis scores."""
        if self.combine == "any":
            known = self._known()
            signs = (p.argmax(axis=2) - 1).tolist()
            return np.array(
                [known.get(tuple(r)) or kind_label(dict(zip(self.axes_, r, strict=True)), self.axes_) for r in signs]
            )
        return self.classes_[np.argmax(self._kind_proba(p), axis=1)]


def contact_time(transitions: Sequence[tuple[int, str]]) -> int | None:
    """First contact of a recorded run: the start of its second behavior segment (ns), None if
    it has one behavior (then contact is the end of the run)."""
    return int(transitions[1][0]) if len(transitions) > 1 else None


@dataclass
class KindSettings:
    """How the kind features of a model are computed (stored with the model)."""

    max_speed: float | None = DEFAULT_MAX_SPEED
    max_jump: float = DEFAULT_MAX_JUMP
    base: int = 19
    n_phases: int = 4

    def features(self) -> KindFeatures:
        return KindFeatures(self.max_speed, self.max_jump, self.base, self.n_phases, wrench=True)


def run_features(
    run, symbols, settings: KindSettings, *, end_ns: int | None = None, contact: bool = True
) -> np.ndarray:
    """The kind feature row of a recorded ``Run`` (with its grammar ``symbols``, whose times are
    ``symbols.time``), cut at ``end_ns`` when given (the run so far), first contact from its
    transitions (``contact=False``: none)."""
    t = run.t if end_ns is None else run.t[run.t <= end_ns]
    n = t.size
    c = contact_time(run.transitions) if contact else None
    if c is not None and end_ns is not None and c > end_ns:
        c = None
    wt, w = run.wrench_t, run.wrench
    if wt is not None and end_ns is not None:
        w, wt = w[wt <= end_ns], wt[wt <= end_ns]
    s = symbols.symbol if end_ns is None else symbols.symbol[symbols.time <= end_ns]
    return kind_features(
        t, run.xyz[:n], run.quat[:n], contact_ns=c, wrench_t=wt, wrench=w, symbols=s,
        max_speed=settings.max_speed, max_jump=settings.max_jump, base=settings.base, n_phases=settings.n_phases,
    )  # fmt: skip


_WRENCH_ROW = struct.Struct("<6d")
MAX_WRENCH_QUEUED = 256
"""Wrench samples a tracker holds before it integrates them (they are needed only at an evaluation)."""
MAX_POSES_QUEUED = 256
"""Poses a tracker holds before it integrates those its annotations reached (they too are needed only at an
evaluation, at first contact and at the run's end; integrating them in larger blocks gives the same state)."""


class KindTracker:
    """The kind online, from first contact on: poses in, the kind and a score per axis out.

    The pipeline pushes the run's accepted poses (``push``, ``push_one``) and wrench samples
    (``push_wrench``) as they come and hands over each batch of annotations with the sample that
    completed each symbol (``annotate``). A pose is queued as one packed row (no array per pose)
    and integrated up to each annotation's sample (at contact, at an evaluation, and at the end
    of every ``annotate`` call), so any chunking of the poses gives the same output and the queue
    holds only the poses after the last annotated one. First contact is the first annotation
    whose behavior differs from the run's first annotated behavior (the rolling classifier's view
    of the end of the first behavior segment); without a behavior tracker the kind comes only with
    the final annotation. From contact on the kind is re-evaluated every ``every_s`` seconds of
    the run's own clock and carried on every annotation in between; ``flush`` gives it to the
    final annotation. Wrench samples count from the moment they are pushed (live, a wrench that
    arrives after the poses of its time enters the next evaluation).

    Scores: for signed-axis kinds, P(+) - P(-) per axis in [-1, 1]; otherwise P(kind) per kind.
    """

    def __init__(self, model: KindClassifier, settings: KindSettings, every_s: float = 1.0):
        self.model = model
        self.settings = settings
        self.every_s = every_s
        self.orientations_held = 0  # the last finished run's poses with no usable orientation
        self._reset()

    @classmethod
    def from_models(cls, models: dict, **kwargs) -> KindTracker | None:
        """From fitted task models by name (``"kind"``, as ``load_models``/``fit_task`` give
        them); None without a kind model."""
        m = models.get("kind")
        if m is None or not isinstance(m.estimator, KindClassifier) or m.kind_settings is None:
            return None
        return cls(m.estimator, m.kind_settings, **kwargs)

    def _reset(self) -> None:
        self._feats = self.settings.features()
        self._queue = bytearray()  # poses not integrated yet (POSE_ROW each), from run sample _feats.n on
        self._wrenches = bytearray()  # wrench samples not integrated yet (_WRENCH_ROW each)
        self._first: str | None = None
        self._touched = False
        self._next: int | None = None
        self.kind, self.scores = "", {}

    def push(self, t, xyz, quat) -> None:
        """Queue accepted poses (int ns, m, quaternions x y z w); integrated at the next annotation."""
        t = np.asarray(t, dtype=np.int64).reshape(-1)
        if t.size:
            blk = np.empty((t.size, 8))
            blk.view(np.int64)[:, 0] = t
            blk[:, 1:4] = np.asarray(xyz, dtype=float).reshape(-1, 3)
            blk[:, 4:] = np.asarray(quat, dtype=float).reshape(-1, 4)
            self._queue += blk.data

    def push_one(self, t: int, xyz, quat) -> None:
        """Queue one accepted pose (int ns, m, quaternion x y z w) as one packed row: the pipeline's
        per-pose path; the same as ``push([t], [xyz], [quat])``."""
        try:
            self._queue += POSE_ROW.pack(t, *xyz, *quat)
        except (struct.error, TypeError):  # not plain numbers: the array path converts or refuses them
            self.push([t], [xyz], [quat])

    def push_rows(self, rows: bytes | bytearray) -> None:
        """Queue accepted poses already packed as ``POSE_ROW`` rows (t ns, x y z m, quaternion x y
        z w each): the pipeline's path for a burst of poses; the same as ``push`` of their values."""
        self._queue += rows

    def settle(self) -> None:
        """No symbol waits for its annotation, so every later one completes at a later pose: the
        queued poses are integrated once ``MAX_POSES_QUEUED`` wait (the same state), and a robot
        at rest, whose poses complete no symbol, holds a bounded queue."""
        if len(self._queue) >= MAX_POSES_QUEUED * POSE_ROW.size:
            self._integrate(None)

    def push_wrench(self, t, w) -> None:
        """Wrench samples (N, N m), shape (n, 6)."""
        try:
            one = _WRENCH_ROW.pack(*w[0]) if len(w) == 1 else None
        except (struct.error, TypeError):
            one = None
        if one is not None:
            self._wrenches += one
        else:
            self._wrenches += np.ascontiguousarray(np.asarray(w, dtype=float).reshape(-1, 6)).data
        if len(self._wrenches) >= MAX_WRENCH_QUEUED * _WRENCH_ROW.size:
            self._integrate_wrench()

    def _integrate_wrench(self) -> None:
        if self._wrenches:
            buf, self._wrenches = self._wrenches, bytearray()
            self._feats.push_wrench(None, np.frombuffer(buf, np.float64).reshape(-1, 6))

    def _integrate(self, upto: int | None) -> None:
        """Integrate queued poses with run sample index <= ``upto`` (all when None)."""
        size = POSE_ROW.size
        have = len(self._queue) // size
        k = have if upto is None else min(upto + 1 - self._feats.n, have)
        if k <= 0:
            return
        blk = np.frombuffer(self._queue, np.float64, 8 * k).reshape(k, 8).copy()  # no view left on the queue
        del self._queue[: k * size]
        self._feats.push_block(blk)

    def _evaluate(self) -> None:
        self._integrate_wrench()
        x = self._feats.features()
        X = x[None, :]
        m = self.model
        if m.axes_ and x.shape[0] == m.n_features_in_:
            p = m._axis_proba_row(x)
            self.kind = str(m.predict_from_axes(p[None])[0])
            self.scores = {a: float(v) for a, v in zip(m.axes_, (p[:, 2] - p[:, 0]).tolist(), strict=True)}
        else:
            self.kind = str(m.predict(X)[0])
            self.scores = {str(c): float(v) for c, v in zip(m.classes_, m.predict_proba(X)[0].tolist(), strict=True)}

    def annotate(self, annotations: Sequence, samples: Sequence[int], symbols: Sequence[int]) -> list:
        """The annotations with the kind set from first contact on (``samples``: the run sample
        that completed each annotation's symbol; ``symbols``: those symbols)."""
        out = []
        upto = None
        for a, sample, sym in zip(annotations, samples, symbols, strict=True):
            upto = int(sample)
            self._feats.push_symbol(int(sym))
            if self._first is None:
                self._first = a.behavior
            elif not self._touched and a.behavior != self._first:
                self._integrate(upto)
                self._feats.contact()
                self._touched = self._feats.in_contact
            if self._touched:
                t = self._time_at(upto)
                if self._next is None or t >= self._next:
                    self._integrate(upto)
                    self._evaluate()
                    self._next = t + int(self.every_s * 1e9)
            out.append(replace(a, kind=self.kind, kind_scores=dict(self.scores)) if self.kind else a)
        if upto is not None and len(self._queue) >= MAX_POSES_QUEUED * POSE_ROW.size:
            self._integrate(upto)
        return out

    def _time_at(self, sample: int) -> int:
        """Time (ns) of the run's pose ``sample`` (integrated or queued)."""
        at = (sample - self._feats.n) * POSE_ROW.size
        if 0 <= at < len(self._queue):
            return int.from_bytes(self._queue[at : at + 8], "little", signed=True)
        return self._feats.t_last

    def flush(self, final=None):
        """End the run: ``final`` (the final annotation, or None) with the kind of the whole run;
        the state is reset for the next run."""
        self._integrate(None)
        self.orientations_held = self._feats.orientations_held  # the run's, for the pipeline's count
        out = None
        if final is not None and self._feats.n:
            self._evaluate()
            out = replace(final, kind=self.kind, kind_scores=dict(self.scores))
        self._reset()
        return out if out is not None else final


EULER = ("roll", "pitch", "yaw")
"""The roll/pitch/yaw channels: computed, but not among a model's default columns (``euler=False``)."""


def default_columns(
    wrench: bool = False,
    timing: bool = True,
    grammar: bool = True,
    settings: KindSettings | None = None,
    euler: bool = False,
) -> list[int]:
    """Feature columns of a model: geometry, then optionally timing, wrench and the grammar profile.

    The geometry's rotation is the world-frame rotation vector (``rx``, ``ry``, ``rz``); roll,
    pitch and yaw only with ``euler``: near pitch +-90 degrees (HIRO works at -83) roll and yaw
    share one rotation and swap it between them from run to run, so a forest splitting on them
    learns noise (HIRO dev CV, 5 repeats, accuracy / balanced: 91.0% / 86.3% with them, 91.7% /
    89.6% without; over forest seeds 0-2, 91.0% / 87.6% and 91.3% / 89.2%)."""
    names = feature_names(True)
    skip = ("wrench", "duration")
    cols = [i for i, n in enumerate(names) if not n.startswith(skip) and (euler or n.rsplit("_", 1)[-1] not in EULER)]
    if timing:
        cols += timing_columns(True)
    if wrench:
        cols += [i for i, n in enumerate(names) if n.startswith("wrench")]
    if grammar:
        s = settings or KindSettings()
        cols += list(range(len(names), len(names) + s.n_phases * s.base))
    return sorted(cols)


def kind_matrix(
    runs: Sequence, settings: KindSettings, end_ns: Sequence[int | None] | None = None, contact: bool = True
):
    """``(X, y, groups)`` of the failed runs with a kind among ``runs`` (``LabelledRun``s); row i is
    cut at ``end_ns[i]`` when given (ns of that run's clock)."""
    chosen = [lr for lr in runs if lr.run.outcome == "failure" and lr.run.kind]
    ends = [None] * len(chosen) if end_ns is None else list(end_ns)
    X = np.array(
        [
            run_features(lr.run, lr.grammar, settings, end_ns=e, contact=contact)
            for lr, e in zip(chosen, ends, strict=True)
        ]
    )
    y = np.array([lr.run.kind for lr in chosen], dtype=str)
    groups = np.array([lr.run.run_id for lr in chosen], dtype=str)
    return X.reshape(len(chosen), settings.features().width), y, groups
