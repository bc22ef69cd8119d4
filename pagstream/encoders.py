"""Frenet-frame Direct Curve Coding of a position stream: FF and AFF encoders.

The curve is the polyline of accepted samples. Points are placed every ``step`` metres of arc
length; the chord between two consecutive points is a *unit step* with tangent ``t_j``. The frame
of step ``j`` is the discrete Frenet frame of the paper's Eq. 1 and of the authors' code
(birlrobotics/trajStateEstimation, ``load_data.py``): ``t_j``, ``b_j = t_{j-1} x t_j / |.|`` (the turn
axis), ``n_j = b_j x t_j`` (pointing into the turn), so a planar turn is ``n`` / ``t+n``. Each step
after the first gives one symbol: the row of the DCC base closest to ``t_j`` expressed in the
reference frame (symbol order: ``dcc`` module docstring). FF uses the frame of the previous step;
AFF holds a frame while the tangent still quantises to ``t`` in it, and when it no longer does it
emits that symbol and realigns to the Frenet frame of that step.

Batch and streaming share one kernel, a sequential loop over samples compiled with numba
(``cache=True``: compiled once per install, then loaded in a few tenths of a second). Any chunking
of the same samples runs the same float operations in the same order, so streaming equals batch
bit for bit, and a push costs one call whatever its size.

Decisions:

* **Rest emits nothing.** A symbol is a unit of path, not of time: a robot that does not move
  completes no step. The null symbol (row 0) is never emitted; it keeps a row so that every base
  starts like the one below (the paper lists it last; the ``dcc`` module docstring maps the orders).
* **Coordinate-free.** No world axis enters: until the first defined turn every step is parallel to
  the first, so its symbol is ``t`` or ``-t`` in any frame, and the frames before the first defined
  binormal take it (as the authors' code does). A rigid rotation and translation of the whole curve
  changes no symbol (up to rounding: the parallel test below scales with the coordinates).
* **AFF realigns on the symbol, not on the angle.** The paper realigns once the tangent has turned
  more than ``alpha_p = pi / 2**(p+1)`` from the held one and emits its symbol. In the plane of the
  turn that is exactly where the symbol stops being ``t``; out of it ``t``'s cell reaches further
  (DCC19: up to 30.4 deg), so 2.2% of DCC19 realignments on HIRO emitted ``t`` and the turn was lost
  (on a helix nearly all of them). Here a realignment is the first step whose symbol is not ``t``:
  it never emits ``t``, a turn inside ``t``'s cell is held until it shows, and in the plane nothing
  changes. The new frame is that step's Frenet frame (Eq. 1), as in the authors' code.
* **Non-finite samples** (NaN/inf in time or position) are dropped and counted in ``stats``.
* **Out-of-range samples**: a position with ``|x|``, ``|y|`` or ``|z|`` above ``max_coordinate``
  metres (default 10^5, ``DEFAULT_MAX_COORDINATE``) is no pose of a robot arm. It is dropped and
  counted (``out_of_range``) like a non-finite one: it never becomes the reference point.
* **Duplicate or backwards timestamps** (not later than the last accepted sample) are dropped and
  counted; the first sample with a time is kept.
* **Jumps** are judged by speed, with the actual time between samples, so the rule holds at any
  sample rate: a sample whose raw displacement from the previous accepted sample exceeds
  ``min(max_jump, max_speed * dt * time_unit)`` metres, ``dt`` being the time between the two, is a
  change of reference, not motion. ``max_speed`` (default 2 m/s) is faster than an arm moves its end
  effector; ``time_unit`` (default 1e-9) is the seconds per unit of the times given (int ns in
  pagstream streams; pass 1.0 for float seconds). ``max_jump`` is a hard cap per sample whatever
  the gap, and what bounds the output (below); by default it is the jump speed over
  ``JUMP_HORIZON_S`` (a quarter second), never below 0.5 m: 0.5 m at the default 2 m/s, 17 m for a
  10 Hz robot whose training runs chose 70 m/s (its real moves reach 0.7 m per sample, which a fixed
  0.5 m cap bridged), so a faster robot's jump speed raises its cap with it. A threshold per *sample* would
  depend on the rate: the old 10 mm per sample is 2 m/s at HIRO's 200 Hz but 0.1 m/s at 10 Hz,
  which threw real motion away (11,442 of 12,765 samples of a 10 Hz TF bag, 304 m of path encoded
  as 6.3 m) and Baxter's 15 mm moves in 40 ms (0.375 m/s). The HIRO logger jumps ~56 mm in one
  5 ms sample at the start of the rotation (11 m/s); the fastest real motion in the data is 0.35 mm
  per sample (0.07 m/s); at 200 Hz the speed rule is exactly the old 10 mm, so HIRO grammars do not
  change. ``max_speed=None`` turns the speed rule off (distance only: ``max_jump`` per sample, whose
  default is then the old 10 mm, ``DEFAULT_MAX_JUMP_DISTANCE_ONLY``). Without times (``encode`` or
  ``frenet_frames`` with ``t=None``: samples are indices, the rate is unknown) only that distance
  rule applies. ``dt`` is computed so that no int64 difference overflows; a sample after a gap
  (dropped or missing samples) may move further, up to ``max_jump``.
  A jump is counted and bridged: the curve is built from raw displacements, ``bridged_i =
  bridged_{i-1} + (x_i - x_{i-1})``, and a jump's displacement is left out, so it adds no path and
  the curve goes on from where it was. Only differences of consecutive raw samples enter the curve,
  never a running offset, so no rounding of large coordinates can turn into path.
* **Straight lines**: where ``t_{j-1}`` and ``t_j`` are parallel the binormal is undefined; the last
  defined binormal is kept (re-orthogonalised to ``t_j``). "Parallel" is ``|t_{j-1} x t_j|`` below
  ``16 * 2**-52 * m / |chord|``, ``m`` the largest coordinate magnitude of the sample: the most that
  rounding of the coordinates can turn a straight chord (1e-12 for HIRO's 0.3 m and 1 mm), so a
  translation cannot turn a straight line into a turn about a random axis.

Output bound. Compiled code does not check indices, so what one sample can write is bounded, and
the bound is checked as well. A sample completes the unit steps ``j`` with
``s_prev < j * step <= s_prev + chord``, at most ``floor(chord / step) + 1`` of them. An accepted
sample is a jump (no chord) or moves the bridged point by its raw displacement ``d``, and its chord
length is the very ``|d|`` the jump test compared with ``min(max_jump, max_speed * dt * time_unit)``,
so it is at most ``max_jump`` exactly, however large the coordinates and whatever the times (the
speed rule only ever lowers the threshold). The only rounding left is in the arc length ``s`` and
in ``j * step``, under one step in all while ``s`` stays below ``step * 2**50`` (10^12 m of path
for a 1 mm step). Hence
one sample completes at most ``room = floor(max_jump / step) + 2`` symbols (``+1`` as its chord
need not start on a step boundary, ``+1`` for rounding), and ``push`` reserves that much.

Memory safety does not rest on this argument: before a sample touches any state the kernel checks
that the output left can hold every step it could complete (one comparison, ``j * step`` being
monotone in ``j``), else it stops *before* the sample and ``push`` grows the buffers and resumes,
so no sample is ever half processed and streaming still equals batch. Every write is also guarded
by its own index check, and the write position is checked against the block on entry. The state
and the block are one int64 buffer (``_Encoder._carve`` gives its layout); the push kernels cut it
into the kernel's arrays by slicing (which never reaches past the buffer) after checking that its
length is that of its directions' layout, and refuse any other buffer before reading it.

Output blocks. The kernel writes into a block of ``_BLOCK`` (4096) slots from a write position it
advances, and ``push`` returns views of the slots it filled: no copy, no allocation per push (the
cost that dominated small pushes). Later pushes write further on, never into returned slots; when
the block is full the kernel stops before the sample that might not fit (above) and the push
copies out what it wrote, starts a fresh block and resumes; a push much larger than the room left
starts a fresh block first, and a push larger than a block gets a block of its own, copied out and
dropped. A Grammar kept from a push keeps its block (96 KB) alive: copy it to keep a few symbols
of many runs.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numba
import numpy as np

from .dcc import BASE_SIZES, dcc_base, p_from_size
from .errors import EncodingError

__all__ = [
    "DEFAULT_STEP",
    "DEFAULT_MAX_JUMP",
    "JUMP_HORIZON_S",
    "default_max_jump",
    "STEP_RANGE",
    "SPEED_RANGE",
    "DEFAULT_MAX_JUMP_DISTANCE_ONLY",
    "DEFAULT_MAX_SPEED",
    "DEFAULT_TIME_UNIT",
    "DEFAULT_MAX_COORDINATE",
    "Grammar",
    "FfEncoder",
    "AffEncoder",
    "make_encoder",
    "encode",
    "frenet_frames",
    "load_kernels",
]

DEFAULT_STEP = 1e-3
"""Default unit step, metres. HIRO positions are quantised to 1 um and move 10-300 um per 5 ms
sample; a 1 mm step keeps quantisation angles near 1 mrad, far below the pi/8 DCC19 threshold,
while a 30-50 mm simulated trial still gives 30-50 symbols and a real trial 150-300."""

DEFAULT_MAX_JUMP = 0.5
"""Least default hard cap on the displacement of one sample, metres, when the speed rule applies
(times given): a sample moving further is a jump whatever the time since the last one. The default
cap is ``default_max_jump(max_speed)``, this at the 2 m/s ``DEFAULT_MAX_SPEED``: it leaves a 10 Hz
robot at 2 m/s (0.2 m per sample) uncapped, while after a dropout a displacement of half a metre is
a change of reference, not motion. The cap also bounds the output: one sample completes at most
``floor(max_jump / step) + 2`` symbols (501 for a 1 mm step, as 0.5 / 0.001 is 499.99... in floats)."""

JUMP_HORIZON_S = 0.25
"""Seconds of motion at the jump speed that one sample may cover at most, by default (the cap after a
dropout): ``default_max_jump``. 0.25 s keeps the 0.5 m cap at the default 2 m/s."""

DEFAULT_MAX_JUMP_DISTANCE_ONLY = 1e-2
"""Default jump threshold, metres per sample, when only the distance rule applies (no times, or
``max_speed=None``): 10 mm, the rule before the speed rule, which is 2 m/s at HIRO's 200 Hz."""

DEFAULT_MAX_SPEED = 2.0
"""Default jump speed, metres per second: a sample whose displacement from the previous accepted
one is faster than this is a jump. Faster than an arm moves its end effector (the fastest real HIRO
motion is 0.07 m/s, the HIRO logger's frame change is 11 m/s), and at HIRO's 200 Hz it is exactly
the old 10 mm per sample (``2.0 * 1e-9 * 5e6 == 0.01`` in floats too), so HIRO grammars do not
change."""

DEFAULT_TIME_UNIT = 1e-9
"""Default seconds per unit of the times given: pagstream streams carry int nanoseconds. Float
seconds need ``time_unit=1.0``."""

DEFAULT_MAX_COORDINATE = 1e5
"""Default workspace bound, metres per coordinate: a sample with ``|x|``, ``|y|`` or ``|z|`` above it
is rejected (``out_of_range``). No end effector is 100 km from its frame's origin, so such a value
is a corrupt or hostile sample. Float64 spacing at 10^5 m is 1.5e-11 m (2**-36), far below any
unit step, so differences of in-range samples, and the curve built from them, stay exact to well
under a nanometre. An encoder refuses a bound whose float spacing exceeds a hundredth of its step."""

STEP_RANGE = (DEFAULT_MAX_JUMP / 1e6, DEFAULT_MAX_COORDINATE)
"""Unit steps (m) the commands and model files accept: at most 10^6 steps in the default jump bound of
one sample, and none longer than the workspace bound (100 km)."""

SPEED_RANGE = (1e-6, 1e4)
"""Jump speeds (m/s) the commands and model files accept: from a micrometre a second to 10 km/s,
faster than anything a robot's end effector does (the fastest task here chose 70 m/s)."""


def default_max_jump(max_speed: float | None, step: float | None = None) -> float:
    """The default hard cap of one sample (m): ``max_speed`` (m/s) over ``JUMP_HORIZON_S``, at most
    10^6 unit steps of ``step`` m (the output bound an encoder accepts) and never below
    ``DEFAULT_MAX_JUMP``; ``DEFAULT_MAX_JUMP_DISTANCE_ONLY`` without the speed rule (None). A jump
    speed chosen from a robot's data (``pagstream.task``: ten times its fastest motion) so sets its
    cap too: real moves of up to 2.5 s at that fastest motion are never capped, whatever the rate."""
    if max_speed is None:
        return DEFAULT_MAX_JUMP_DISTANCE_ONLY
    most = math.inf if step is None else 1e6 * float(step)
    return max(DEFAULT_MAX_JUMP, min(float(max_speed) * JUMP_HORIZON_S, most))


class Grammar(NamedTuple):
    """Symbols with the input sample that completed each one.

    Attributes
    ----------
    symbol : ndarray of int64
        Row indices into ``dcc_base(p)``.
    sample : ndarray of int64
        Index, among all samples given to the encoder, of the sample that completed the symbol.
    time : ndarray
        The time of that sample, in the units it was given (int ns for streams).
    """

    symbol: np.ndarray
    sample: np.ndarray
    time: np.ndarray

    @classmethod
    def empty(cls, time_dtype: np.dtype | type = np.int64) -> Grammar:
        return cls(np.empty(0, np.int64), np.empty(0, np.int64), np.empty(0, time_dtype))

    @classmethod
    def concat(cls, parts: list[Grammar]) -> Grammar:
        """Join chunks in order (the outputs of successive ``push`` calls)."""
        if not parts:
            return cls.empty()
        return cls(*(np.concatenate([getattr(p, f) for p in parts]) for f in cls._fields))


_PAR_ULPS = 16 * 2.0**-52  # a turn below this many roundings of the coordinates is no turn (see _encode_kernel)
_MIN_CHORD = 1e-9  # metres; a chord this short has no direction

# Slots of the encoder state arrays shared with the kernel.
_F_RAW, _F_X, _F_P, _F_T, _F_B, _F_BD, _F_FT, _F_FB, _F_FN, _F_S = 0, 3, 6, 9, 12, 15, 18, 21, 24, 27
_F_STEP, _F_MAX_JUMP, _F_MAX_COORD, _F_SPEED = 28, 29, 30, 31  # parameters
_F_DIRS = 32  # then (3,) per direction
_MAX_DIRS = max(BASE_SIZES.values()) - 1  # directions of the largest base (its null row excepted)
# _F_T: previous unit step's tangent; _F_B: its frame's binormal; _F_BD: the last defined binormal;
# _F_FT/_F_FB/_F_FN: the AFF reference frame; _F_SPEED: max_speed * time_unit, metres per unit of
# time (inf when the speed rule is off)
_I_SAMPLES, _I_ACCEPTED, _I_NONFINITE, _I_BACKWARDS, _I_JUMPS, _I_OUT_OF_RANGE = 0, 1, 2, 3, 4, 5
_I_HAS_T, _I_HAS_X, _I_HAS_TAN, _I_NEXT_J, _I_N_IN = 6, 7, 8, 9, 10
_I_ADAPTIVE, _I_N_DIRS, _I_USED, _I_FRAMES, _I_STOPS = 11, 12, 13, 14, 15
_I_HAS_B, _I_POS = 16, 17  # a binormal has been defined; first free output slot
_I_SIZE = 18
_STAT_NAMES = ("samples", "accepted", "nonfinite", "backwards", "jumps", "out_of_range")
_ERR_SHAPES, _ERR_STATE, _ERR_BOUND = -1, -2, -3  # kernel return codes
_STOPPED = -16  # kernel return at or below: stopped before a sample, _STOPPED - k symbols written


@numba.njit(cache=True, nogil=True, inline="always")  # inlined into _push_kernel: no nested call
def _encode_kernel(t, xyz, f, st, tbuf, out, frames):
    """Run samples ``xyz[i]`` (metres) at times ``t[i]`` through the encoder state ``f``/``st``/``tbuf[0]``.

    Sequential by construction, so any chunking of the same samples does the same float operations
    in the same order. A sample is a jump when its raw displacement from the last accepted sample
    exceeds ``min(max_jump, speed * dt)`` (``speed = f[_F_SPEED]``, metres per unit of ``t``; ``dt``
    since the last accepted sample, always > 0 as later times only are accepted). Writes symbols and
    sample indices to ``out[0]``/``out[1]`` and their times to ``tbuf[1:]``, from slot
    ``pos = st[_I_POS]`` on (``out[:, pos + k]``, ``tbuf[pos + k + 1]``), and advances ``st[_I_POS]``;
    when ``frames`` has rows, each unit step's frame (t, n, b; n and b zero while undefined) goes to
    ``frames``.

    Frames (the paper's Eq. 1): ``b_j = t_{j-1} x t_j / |.|``, ``n_j = b_j x t_j``. Where
    ``t_{j-1}`` and ``t_j`` are parallel — ``|t_{j-1} x t_j|`` below ``_PAR_ULPS * m / |chord|``,
    ``m`` the largest coordinate magnitude around: what rounding the coordinates can turn — the last
    defined binormal is kept, re-orthogonalised to ``t_j``. Before any binormal is defined every step
    is parallel to the first, so its symbol is ``t`` or ``-t`` whatever the frame: the first defined
    binormal serves for the frames before it, and no world axis is ever used (coordinate-free).

    Memory safety (numba does not check indices): the shapes of every array are checked on entry,
    and before a sample changes any state the kernel checks that the output slots left (in ``out``,
    ``tbuf`` and ``frames``) can hold every unit step it can complete; a sample completes the steps
    ``j >= next_j`` with ``j * step <= s1``, one write at most each, and ``j * step`` is monotone in
    ``j``, so "more than ``left``" is the single test ``lim <= s1`` with ``lim = (next_j + left) *
    step`` (``next_j`` and ``left`` change only when steps are completed; ``lim`` is recomputed
    then). If it does not fit the kernel stops *before* the sample (nothing of it processed,
    ``st[_I_STOPS]`` counts the stop) and the caller grows the buffers and resumes. The module docstring
    shows why one sample completes at most ``floor(max_jump / step) + 2`` steps, the room ``push``
    reserves; the check does not depend on that proof. Each write is guarded as well: if a guard ever
    failed (it cannot after the check) the kernel returns ``_ERR_BOUND`` instead of writing.

    Returns the number of symbols written when every sample was consumed, ``_STOPPED - k`` when it
    stopped before a sample after writing ``k``, or ``_ERR_SHAPES`` when ``t``/``xyz`` do not match,
    ``_ERR_STATE`` when the state or output arrays are malformed, ``_ERR_BOUND`` as above. Samples
    consumed and frames written go to ``st``.
    """
    n = xyz.shape[0]
    if t.shape[0] != n or xyz.shape[1] != 3:
        return _ERR_SHAPES
    if st.shape[0] < _I_SIZE or out.shape[0] < 2 or tbuf.shape[0] < 1:
        return _ERR_STATE
    n_dirs = st[_I_N_DIRS]
    if n_dirs < 1 or f.shape[0] < _F_DIRS + 3 * n_dirs or (frames.shape[0] > 0 and frames.shape[1] < 9):
        return _ERR_STATE
    pos = st[_I_POS]
    total = min(out.shape[1], tbuf.shape[0] - 1)  # symbol k goes to out[:, pos + k] and tbuf[pos + k + 1]
    if pos < 0 or pos > total:
        return _ERR_STATE
    step, max_jump, max_c, speed = f[_F_STEP], f[_F_MAX_JUMP], f[_F_MAX_COORD], f[_F_SPEED]
    adaptive = st[_I_ADAPTIVE] != 0
    first = st[_I_N_IN]
    cap = total - pos
    want_frames = frames.shape[0] > 0
    fcap = frames.shape[0]
    n_out = 0
    n_fr = 0
    # a sample reaching s1 >= lim would complete more unit steps than the output left can hold;
    # lim only changes when steps are completed, so it is recomputed then
    left = min(cap, fcap) if want_frames else cap
    lim = (st[_I_NEXT_J] + left) * step
    i = 0
    while i < n:
        x, y, z = xyz[i, 0], xyz[i, 1], xyz[i, 2]
        tv = t[i]
        if not (abs(x) <= max_c and abs(y) <= max_c and abs(z) <= max_c) or tv - tv != 0:  # also NaN/inf
            st[_I_SAMPLES] += 1
            if math.isfinite(x) and math.isfinite(y) and math.isfinite(z) and tv - tv == 0:
                st[_I_OUT_OF_RANGE] += 1
            else:
                st[_I_NONFINITE] += 1
            i += 1
            continue
        if st[_I_HAS_T] and not tv > tbuf[0]:
            st[_I_SAMPLES] += 1
            st[_I_BACKWARDS] += 1
            i += 1
            continue
        if not st[_I_HAS_X]:  # the first position: the curve starts here
            st[_I_SAMPLES] += 1
            st[_I_ACCEPTED] += 1
            tbuf[0] = tv
            st[_I_HAS_T] = 1
            st[_I_HAS_X] = 1
            f[_F_RAW], f[_F_RAW + 1], f[_F_RAW + 2] = x, y, z
            f[_F_X], f[_F_X + 1], f[_F_X + 2] = x, y, z
            f[_F_P], f[_F_P + 1], f[_F_P + 2] = x, y, z
            i += 1
            continue
        e0, e1, e2 = x - f[_F_RAW], y - f[_F_RAW + 1], z - f[_F_RAW + 2]  # the raw displacement
        chord = math.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
        tp = tbuf[0]
        if tp >= 0 or tv < 0:  # tv > tp, same sign: the difference cannot overflow an int64
            dt = float(tv - tp)
        else:
            dt = float(tv) - float(tp)
        reach = speed * dt  # how far the speed rule lets it move (inf when off: dt > 0)
        if not reach < max_jump:  # the hard cap (also when reach is inf or NaN)
            reach = max_jump
        if not chord <= reach:  # a jump: new reference, no path
            st[_I_SAMPLES] += 1
            st[_I_ACCEPTED] += 1
            st[_I_JUMPS] += 1
            tbuf[0] = tv
            f[_F_RAW], f[_F_RAW + 1], f[_F_RAW + 2] = x, y, z
            i += 1
            continue
        # the bridged curve moves by the raw displacement: segment x0 + frac * e, frac in [0, 1]
        x0, x1, x2 = f[_F_X], f[_F_X + 1], f[_F_X + 2]
        s0 = f[_F_S]
        s1 = s0 + chord  # chord <= reach <= max_jump exactly (the output bound)
        if lim <= s1:  # it could complete more steps than there are slots left: stop before it
            st[_I_STOPS] += 1
            break
        j = st[_I_NEXT_J]
        st[_I_SAMPLES] += 1
        st[_I_ACCEPTED] += 1
        tbuf[0] = tv
        f[_F_RAW], f[_F_RAW + 1], f[_F_RAW + 2] = x, y, z
        i += 1
        mag = max(abs(x), abs(y), abs(z), abs(x0), abs(x1), abs(x2))  # what rounding scales with
        while j * step <= s1:
            frac = (j * step - s0) / (s1 - s0)
            j += 1
            q0, q1, q2 = x0 + frac * e0, x1 + frac * e1, x2 + frac * e2
            c0, c1, c2 = q0 - f[_F_P], q1 - f[_F_P + 1], q2 - f[_F_P + 2]
            f[_F_P], f[_F_P + 1], f[_F_P + 2] = q0, q1, q2
            length = math.sqrt(c0 * c0 + c1 * c1 + c2 * c2)
            if not length > _MIN_CHORD:
                continue
            v0, v1, v2 = c0 / length, c1 / length, c2 / length
            if not st[_I_HAS_TAN]:  # the first unit step: no symbol, its frame is not defined yet
                st[_I_HAS_TAN] = 1
                f[_F_T], f[_F_T + 1], f[_F_T + 2] = v0, v1, v2
                f[_F_FT], f[_F_FT + 1], f[_F_FT + 2] = v0, v1, v2
                if want_frames:
                    if n_fr >= fcap:
                        return _ERR_BOUND
                    frames[n_fr, 0], frames[n_fr, 1], frames[n_fr, 2] = v0, v1, v2
                    for k in range(3, 9):
                        frames[n_fr, k] = 0.0
                    n_fr += 1
                continue
            p0, p1, p2 = f[_F_T], f[_F_T + 1], f[_F_T + 2]
            r0, r1, r2 = p1 * v2 - p2 * v1, p2 * v0 - p0 * v2, p0 * v1 - p1 * v0  # t_{j-1} x t_j
            rl = math.sqrt(r0 * r0 + r1 * r1 + r2 * r2)
            newly = False
            has_b = st[_I_HAS_B] != 0
            b0 = b1 = b2 = 0.0
            if rl > _PAR_ULPS * mag / length:
                b0, b1, b2 = r0 / rl, r1 / rl, r2 / rl
                f[_F_BD], f[_F_BD + 1], f[_F_BD + 2] = b0, b1, b2
                if not has_b:
                    newly = has_b = True
                    st[_I_HAS_B] = 1
            elif has_b:  # straight on: the last defined binormal, orthogonal to t_j
                m0, m1, m2 = f[_F_BD], f[_F_BD + 1], f[_F_BD + 2]
                dd = m0 * v0 + m1 * v1 + m2 * v2
                w0, w1, w2 = m0 - dd * v0, m1 - dd * v1, m2 - dd * v2
                lw = math.sqrt(w0 * w0 + w1 * w1 + w2 * w2)
                if lw > 0.5:
                    b0, b1, b2 = w0 / lw, w1 / lw, w2 / lw
                else:  # cannot happen (t_j is within rounding of a tangent b was orthogonal to)
                    b0, b1, b2 = f[_F_B], f[_F_B + 1], f[_F_B + 2]
            if adaptive:
                if newly:  # the reference frame gets the first defined binormal (it is parallel to t_{j-1})
                    g0, g1, g2 = f[_F_FT], f[_F_FT + 1], f[_F_FT + 2]
                    f[_F_FB], f[_F_FB + 1], f[_F_FB + 2] = b0, b1, b2
                    f[_F_FN], f[_F_FN + 1], f[_F_FN + 2] = b1 * g2 - b2 * g1, b2 * g0 - b0 * g2, b0 * g1 - b1 * g0
                ct = v0 * f[_F_FT] + v1 * f[_F_FT + 1] + v2 * f[_F_FT + 2]
                cn = v0 * f[_F_FN] + v1 * f[_F_FN + 1] + v2 * f[_F_FN + 2]
                cb = v0 * f[_F_FB] + v1 * f[_F_FB + 1] + v2 * f[_F_FB + 2]
            else:
                if newly:  # frame j-1 gets the first defined binormal
                    f[_F_B], f[_F_B + 1], f[_F_B + 2] = b0, b1, b2
                a0, a1, a2 = f[_F_B], f[_F_B + 1], f[_F_B + 2]  # b_{j-1}; n_{j-1} = b_{j-1} x t_{j-1}
                ct = v0 * p0 + v1 * p1 + v2 * p2
                cn = v0 * (a1 * p2 - a2 * p1) + v1 * (a2 * p0 - a0 * p2) + v2 * (a0 * p1 - a1 * p0)
                cb = v0 * a0 + v1 * a1 + v2 * a2
                if want_frames:
                    if n_fr >= fcap:
                        return _ERR_BOUND
                    frames[n_fr, 0], frames[n_fr, 1], frames[n_fr, 2] = v0, v1, v2
                    frames[n_fr, 3] = b1 * v2 - b2 * v1
                    frames[n_fr, 4] = b2 * v0 - b0 * v2
                    frames[n_fr, 5] = b0 * v1 - b1 * v0
                    frames[n_fr, 6], frames[n_fr, 7], frames[n_fr, 8] = b0, b1, b2
                    n_fr += 1
            if not has_b:  # every step so far is parallel to the first: only t matters, exactly
                cn = cb = 0.0
            best = -math.inf
            arg = 0
            for k in range(n_dirs):
                o = _F_DIRS + 3 * k
                score = ct * f[o] + cn * f[o + 1] + cb * f[o + 2]
                if score > best:
                    best = score
                    arg = k
            f[_F_T], f[_F_T + 1], f[_F_T + 2] = v0, v1, v2
            f[_F_B], f[_F_B + 1], f[_F_B + 2] = b0, b1, b2
            if adaptive and arg != 0:  # no longer "straight on": realign to this step's Frenet frame
                f[_F_FT], f[_F_FT + 1], f[_F_FT + 2] = v0, v1, v2
                f[_F_FB], f[_F_FB + 1], f[_F_FB + 2] = b0, b1, b2
                f[_F_FN], f[_F_FN + 1], f[_F_FN + 2] = b1 * v2 - b2 * v1, b2 * v0 - b0 * v2, b0 * v1 - b1 * v0
            if n_out >= cap:
                return _ERR_BOUND
            out[0, pos + n_out] = arg + 1
            out[1, pos + n_out] = first + i - 1
            n_out += 1
            tbuf[pos + n_out] = tv
        if j != st[_I_NEXT_J]:
            st[_I_NEXT_J] = j
            left = cap - n_out
            if want_frames and fcap - n_fr < left:
                left = fcap - n_fr
            lim = (j + left) * step
        f[_F_X], f[_F_X + 1], f[_F_X + 2] = x0 + e0, x1 + e1, x2 + e2
        f[_F_S] = s1
    st[_I_N_IN] += i
    st[_I_USED] = i
    st[_I_FRAMES] = n_fr
    st[_I_POS] = pos + n_out
    return n_out if i == n else _STOPPED - n_out


@numba.njit(cache=True, inline="always")
def _block_views(buf):
    """The encoder state and output block inside one int64 buffer (see ``_Encoder._carve``):
    ``(st, f, tbuf, out)``, ``f`` the float64 view of its slots; ``out`` empty when malformed."""
    n_dirs = buf[_I_N_DIRS] if buf.shape[0] >= _I_SIZE else 0
    h = _I_SIZE + _F_DIRS + 3 * n_dirs
    rest = buf.shape[0] - h - 1
    if n_dirs < 1 or n_dirs > _MAX_DIRS or rest < 0 or rest % 3 != 0:
        return buf[:0], buf[:0].view(np.float64), buf[:0], buf[:0].reshape((0, 0))  # the kernel refuses these
    size = rest // 3
    return buf[:_I_SIZE], buf[_I_SIZE:h].view(np.float64), buf[h : h + size + 1], buf[h + size + 1 :].reshape((2, size))


@numba.njit(cache=True)
def _push_kernel_i(t, xyz, buf):
    """``_encode_kernel`` on the state and block in ``buf`` with int64 times, without frames
    (``xyz[:0]``: no rows, nothing written): the call ``push`` makes, three arrays to pass."""
    st, f, tbuf, out = _block_views(buf)
    return _encode_kernel(t, xyz, f, st, tbuf, out, xyz[:0])


@numba.njit(cache=True)
def _push_kernel_f(t, xyz, buf):
    """``_push_kernel_i`` for float64 times: the time slots are read as float64."""
    st, f, tbuf, out = _block_views(buf)
    return _encode_kernel(t, xyz, f, st, tbuf.view(np.float64), out, xyz[:0])


_PUSH_ENTRY: dict = {}  # times dtype -> the compiled push kernel's entry point (see _Encoder.push)


def _push_entry_points() -> dict:
    """The compiled push kernels for int64 and float64 times, called without numba's dispatcher.

    A push of 64 samples is ~1 us of kernel work, and every step of the call costs a share of
    it: numba's dispatcher resolves the argument types on every call (~0.2 us); the entry point
    of a compiled signature skips that but does not check types, so ``push`` calls it only after
    checking them itself (float64 ``(n, 3)``, int64 or float64 ``(n,)`` matching the time slots; any
    strides) and sends anything else through the dispatcher. Each array passed costs ~50 ns to
    unbox, hence one buffer for the state and the block; and the kernel keeps the GIL (releasing
    and taking it back cost ~80 ns, and waiting for it again is what a busy thread pays most).
    """
    if not _PUSH_ENTRY:
        ty = numba.types
        for dt, nt, kernel in ((_I64, ty.int64, _push_kernel_i), (_F64, ty.float64, _push_kernel_f)):
            _PUSH_ENTRY[dt] = kernel.compile((nt[:], ty.float64[:, :], ty.int64[::1]))
    return _PUSH_ENTRY


_ND = np.ndarray
_INTS = (int, np.int64, np.int32)
_FLOATS = (float, np.float64)
_F64 = np.dtype(np.float64)
_I64 = np.dtype(np.int64)
_NO_FRAMES = np.empty((0, 9))
_BLOCK = 4096  # output slots per block: pushes return views of it, so a push copies nothing
_new_grammar = tuple.__new__  # Grammar(...) without NamedTuple's Python-level __new__


def _frozen_empty(dtype) -> Grammar:
    g = Grammar(np.empty(0, np.int64), np.empty(0, np.int64), np.empty(0, dtype))
    for a in g:
        a.setflags(write=False)
    return g


_EMPTY = {_I64: _frozen_empty(np.int64), _F64: _frozen_empty(np.float64)}


def _is_number(x) -> bool:
    return type(x) is float or (isinstance(x, (int, float, np.integer, np.floating)) and not isinstance(x, bool))


def _speed_per_unit(max_speed: float | None, time_unit: float) -> float:
    """``max_speed * time_unit`` (metres per unit of the times given), ``inf`` when the rule is off;
    refuses values that are not positive and finite."""
    if not (_is_number(time_unit) and 0 < time_unit < math.inf):
        raise EncodingError(f"time_unit must be a positive number of seconds per unit of time, not {time_unit!r}")
    if max_speed is None:
        return math.inf
    if not (_is_number(max_speed) and 0 < max_speed < math.inf):
        raise EncodingError(
            f"max_speed must be a positive finite number of metres per second (None: no speed rule), not {max_speed!r}"
        )
    k = float(max_speed) * float(time_unit)
    if not 0 < k < math.inf:
        raise EncodingError(f"max_speed * time_unit = {k!r} metres per unit of time is not positive and finite")
    return k


class _Encoder:
    """Shared state machine: cleaning, arc-length resampling, tangents. Subclasses choose the frame.

    The state lives in two small arrays that the compiled kernel updates in place, so a push of
    n samples is one kernel call whatever n is.

    Parameters
    ----------
    base : int
        DCC base size (7, 19 or 91 ...).
    step : float
        Unit step, metres of arc length.
    max_jump : float or None
        Hard cap on one sample's displacement, metres: further is a jump. ``None``:
        ``default_max_jump(max_speed, step)``, the jump speed over 0.25 s and at least 0.5 m with the
        speed rule, 10 mm (``DEFAULT_MAX_JUMP_DISTANCE_ONLY``) without it. Bounds the output: one
        sample completes at most ``max_jump / step + 2`` symbols.
    max_speed : float or None
        Jump speed, metres per second (default 2.0): a sample further than ``max_speed * dt *
        time_unit`` from the previous accepted one, ``dt`` the time between them, is a jump.
        ``None`` turns the speed rule off (only ``max_jump``). Positive and finite otherwise.
    time_unit : float
        Seconds per unit of the times pushed (default 1e-9: int ns; 1.0 for float seconds).
    max_coordinate : float
        Workspace bound, metres per coordinate; samples beyond are dropped (``out_of_range``).
    """

    name = ""
    _adaptive = False

    def __init__(
        self,
        base: int = 19,
        step: float = DEFAULT_STEP,
        max_jump: float | None = None,
        *,
        max_speed: float | None = DEFAULT_MAX_SPEED,
        time_unit: float = DEFAULT_TIME_UNIT,
        max_coordinate: float = DEFAULT_MAX_COORDINATE,
    ):
        speed = _speed_per_unit(max_speed, time_unit)
        if max_jump is None:
            max_jump = default_max_jump(max_speed, step)
        self.base = base
        self.step = step
        self.max_jump = max_jump
        self.max_speed = max_speed
        self.time_unit = time_unit
        self.max_coordinate = max_coordinate
        p = p_from_size(int(base))
        if not (step > 0 and math.isfinite(step)):
            raise EncodingError(f"step must be a positive number of metres, not {step!r}")
        if not (max_jump > 0 and math.isfinite(max_jump)):
            raise EncodingError(f"max_jump must be a positive number of metres per sample, not {max_jump!r}")
        if max_jump / step > 1e6:
            raise EncodingError(
                f"a unit step of {step:.3g} m is too small: a sample may move up to {max_jump:.3g} m (max_jump), "
                f"more than 10^6 steps; use a step of at least {max_jump / 1e6:.3g} m"
            )
        if not (max_coordinate > 0 and math.isfinite(max_coordinate)):
            raise EncodingError(f"max_coordinate must be a positive number of metres, not {max_coordinate!r}")
        if math.ulp(max_coordinate) > step / 100:
            raise EncodingError(
                f"max_coordinate = {max_coordinate:.3g} m: float spacing there ({math.ulp(max_coordinate):.2g} m)"
                f" is more than a hundredth of the {step:.3g} m step"
            )
        self._p = p
        dirs = dcc_base(p)[1:]
        self._params = np.concatenate([[float(step), float(max_jump), float(max_coordinate), speed], dirs.ravel()])
        # most symbols one sample can complete (module docstring, "Output bound"): its chord is at
        # most max_jump (longer ones are bridged, whatever the speed rule says), so
        # floor(max_jump / step) + 1, + 1 for rounding
        self._room = int(max_jump // step) + 2
        self._n_dirs = dirs.shape[0]
        self._header = _I_SIZE + _F_DIRS + 3 * self._n_dirs
        self._frames: list[np.ndarray] | None = None
        self._t1 = {_I64: np.empty(1, np.int64), _F64: np.empty(1, np.float64)}  # one-sample inputs
        self._x1 = np.empty((1, 3))
        self._reset()

    def _reset(self) -> None:
        self.run_stats: dict[str, int] = {}
        self._carve(np.zeros(self._header + 1, np.int64), _I64)  # no output block until the first push
        self._f[_F_STEP:] = self._params
        self._st[_I_NEXT_J] = 1  # next resample target is next_j * step
        self._st[_I_ADAPTIVE] = self._adaptive
        self._st[_I_N_DIRS] = self._n_dirs
        self._set_fast(False)

    def _carve(self, buf: np.ndarray, dtype: np.dtype) -> None:
        """Take ``buf`` (int64, ``header + 3 * size + 1`` slots) as the state and output block, the way
        the push kernels read it (``_block_views``): ``st`` (``_I_SIZE`` counters and flags), ``f``
        (the float64 view of ``_F_DIRS + 3 * n_dirs`` slots: geometry, parameters, directions), then
        ``tbuf`` (``size + 1``: the last accepted time, then the times of the block's symbols, read
        as ``dtype``) and ``out`` (``2 * size``: symbols, sample indices). The write position is 0."""
        h = self._header
        size = (buf.shape[0] - h - 1) // 3
        self._buf, self._size, self._pos = buf, size, 0
        self._st, self._f = buf[:_I_SIZE], buf[_I_SIZE:h].view(np.float64)
        self._tbuf = buf[h : h + size + 1] if dtype == _I64 else buf[h : h + size + 1].view(np.float64)
        self._out = buf[h + size + 1 :].reshape(2, size)
        self._sym, self._smp = self._out  # row views: 1-d slices are the cheapest to hand out
        self._tim = self._tbuf[1:]  # symbol k's time, at the slot of its symbol
        self._st[_I_POS] = 0

    @property
    def stats(self) -> dict[str, int]:
        """Counters of this run: samples given, accepted, dropped (``nonfinite``, ``backwards``,
        ``out_of_range``: beyond ``max_coordinate``) and ``jumps`` bridged (accepted, no path)."""
        return dict(zip(_STAT_NAMES, self._st[: len(_STAT_NAMES)].tolist(), strict=True))

    # -- public API -------------------------------------------------------------------------
    def push(self, t, xyz) -> Grammar:
        """Feed one sample (``t`` scalar, ``xyz`` shape (3,)) or a chunk (shapes (n,), (n, 3)).

        Returns the symbols completed by this input. Positions in metres; ``t`` in units of
        ``time_unit`` seconds (int ns in pagstream streams by default; float seconds need
        ``time_unit=1.0``): the jump speed rule divides displacements by the time between samples,
        so sample indices are not times here (pass ``max_speed=None`` to push indices). Times come
        back as int64 or float64.
        """
        if type(xyz) is _ND and type(t) is _ND:
            entry, buf, tdt, sym, smp, tim = self._fast
            if t.dtype is tdt and xyz.dtype is _F64 and xyz.ndim == 2 and t.ndim == 1:
                # the fast path: types checked here, so the compiled kernel is called directly; it
                # checks the shapes, and stops before a sample that might not fit the block left
                pos = self._pos
                k = entry(t, xyz, buf)
                if k > 0:
                    q = self._pos = pos + k
                    return _new_grammar(Grammar, (sym[pos:q], smp[pos:q], tim[pos:q]))
                if k == 0:
                    return _EMPTY[tdt]
                return self._run_slow(t, xyz, k)
        kind = type(t)
        if kind in _INTS or kind in _FLOATS:
            ts = self._t1[_I64 if kind in _INTS else _F64]
            ts[0] = t
            x1 = self._x1
            try:
                if len(xyz) != 3:
                    raise ValueError
                x1[0] = xyz
            except (TypeError, ValueError):
                raise EncodingError(f"push expects t (n,) and xyz (n, 3); got () and {np.shape(xyz)}") from None
            return self.push(ts, x1)
        ts = np.asarray(t)
        xyz = np.asarray(xyz, dtype=np.float64)
        if xyz.ndim == 1 and ts.ndim == 0:
            xyz, ts = xyz.reshape(1, -1), ts.reshape(1)
        if xyz.ndim != 2 or xyz.shape[1] != 3 or ts.shape != (xyz.shape[0],):
            raise EncodingError(f"push expects t (n,) and xyz (n, 3); got {ts.shape} and {xyz.shape}")
        if ts.dtype.kind in "iub":
            ts = ts.astype(np.int64, copy=False)
        elif ts.dtype.kind == "f":
            ts = ts.astype(np.float64, copy=False)
        else:
            raise EncodingError(f"push expects numeric times, not {ts.dtype}")
        return self._run(ts, xyz)

    def _run(self, ts: np.ndarray, xyz: np.ndarray) -> Grammar:
        """A push of ``ts`` (n,) int64 or float64 and ``xyz`` (n, 3) float64 (any strides) that the
        fast path of ``push`` did not take: a fresh block if this one might not hold it (or holds
        the other time type), then the compiled call if it applies now, else the slow path."""
        n = xyz.shape[0]
        if self._size - self._pos <= (n >> 2) + self._room or self._tbuf.dtype != ts.dtype:
            self._new_block((n >> 2) + self._room + 1, ts.dtype)
        entry, buf, tdt, sym, smp, tim = self._fast
        if entry is None:
            return self._run_slow(ts, xyz, None)
        pos = self._pos
        k = entry(ts, xyz, buf)  # safe: dtypes and dimensions are as compiled
        if k > 0:
            q = self._pos = pos + k
            return _new_grammar(Grammar, (sym[pos:q], smp[pos:q], tim[pos:q]))
        return _EMPTY[tdt] if k == 0 else self._run_slow(ts, xyz, k)

    def _new_block(self, need: int, dtype: np.dtype) -> None:
        """Start a fresh output block of at least ``need`` slots (times of ``dtype``); the state and
        the last accepted time carry over (converted). Arrays returned earlier are views of the old
        block and keep it."""
        self._move(max(_BLOCK, need), dtype)

    def _drop_block(self) -> None:
        self._move(0, self._tbuf.dtype)

    def _move(self, size: int, dtype: np.dtype) -> None:
        h, last = self._header, self._tbuf[0]
        buf = np.empty(h + 3 * size + 1, np.int64)
        buf[:h] = self._buf[:h]
        self._carve(buf, _I64 if dtype == _I64 else _F64)  # the canonical dtype: push tests `is`
        self._tbuf[0] = last
        self._set_fast(size == _BLOCK and self._frames is None)

    def _set_fast(self, on: bool) -> None:
        """What the fast path of ``push`` needs, in one tuple (one attribute load): it applies to a
        regular block with no frames wanted (else its time dtype is None, which no array has)."""
        dt = self._tbuf.dtype
        entry = (_PUSH_ENTRY or _push_entry_points())[dt] if on else None
        self._fast = (entry, self._buf, dt if on else None, self._sym, self._smp, self._tim)

    def _run_slow(self, ts: np.ndarray, xyz: np.ndarray, k: int | None) -> Grammar:
        """The rest of a push that the fast path did not finish (``k`` is what its kernel call
        returned; ``None``: not called yet): frames wanted (``frenet_frames``), a kernel error, or a
        stop before a sample that might not fit the block left (then a fresh block and resume, so no
        sample is ever half processed). Its symbols are copied out, and a block bigger than
        ``_BLOCK`` (a push larger than a block) is dropped afterwards."""
        ts, xyz = np.ascontiguousarray(ts), np.ascontiguousarray(xyz)  # the layouts the dispatcher compiled
        n = xyz.shape[0]
        parts: list[Grammar] = []
        while True:
            pos, st = self._pos, self._st  # the state moves with each fresh block
            if k is None:
                frames = _NO_FRAMES if self._frames is None else np.empty((self._size - pos + 1, 9))
                k = _encode_kernel(ts, xyz, self._f, st, self._tbuf, self._out, frames)
                if self._frames is not None and k != _ERR_SHAPES and k != _ERR_STATE and st[_I_FRAMES]:
                    self._frames.append(frames[: st[_I_FRAMES]].copy())
            if _STOPPED < k < 0:
                if k == _ERR_SHAPES:
                    raise EncodingError(f"push expects t (n,) and xyz (n, 3); got {ts.shape} and {xyz.shape}")
                self._reset()  # cannot happen; the state may be part-updated, so the run is ended
                raise EncodingError(f"encoder kernel refused its buffers (code {k}); the run was reset")
            n_out = k if k >= 0 else _STOPPED - k
            q = self._pos = pos + n_out
            tbuf = self._tbuf
            parts.append(Grammar(self._sym[pos:q].copy(), self._smp[pos:q].copy(), tbuf[pos + 1 : q + 1].copy()))
            if k >= 0:
                if self._size > _BLOCK:
                    self._drop_block()
                return parts[0] if len(parts) == 1 else Grammar.concat(parts)
            used = int(st[_I_USED])
            # The kernel stopped before sample `used`: it did not fit in the block left. By the
            # output bound a sample needs at most room slots and a fresh block always has more, so
            # a sample that does not fit an empty block of 4 * room means the bound is broken:
            # refuse it (it is unprocessed, the state is intact) rather than grow forever.
            if used == 0 and n_out == 0 and pos == 0 and self._size > 4 * self._room + 64:
                raise EncodingError(
                    f"sample {int(st[_I_N_IN])} would complete more than {self._size} unit steps"
                    f" (the bound is {self._room}); it was not encoded"
                )
            ts, xyz, n = ts[used:], xyz[used:], n - used
            self._new_block(max(2 * (self._size - pos), (n >> 2) + self._room + 1), ts.dtype)
            k = None

    def flush(self) -> Grammar:
        """End the run: a last partial step is not a symbol, so nothing is returned.

        The state is reset for the next run; the finished run's counters stay in ``run_stats``.
        """
        finished = self.stats
        self._reset()
        self.run_stats = finished
        return Grammar.empty()

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(base={self.base}, step={self.step}, max_jump={self.max_jump},"
            f" max_speed={self.max_speed}, time_unit={self.time_unit}, max_coordinate={self.max_coordinate})"
        )


class FfEncoder(_Encoder):
    """Frenet Frame encoder: each step is expressed in the frame of the step before.

    >>> import numpy as np
    >>> line = np.c_[np.linspace(0, 0.01, 101), np.zeros(101), np.zeros(101)]
    >>> enc = FfEncoder(base=19, step=0.001)
    >>> g = enc.push(np.arange(101) * 5_000_000, line)  # int ns, 5 ms apart
    >>> g.symbol.tolist() == [1] * 9  # 10 unit steps, 9 symbols, all "t" (straight on)
    True
    """

    name = "FF"
    _adaptive = False


class AffEncoder(_Encoder):
    """Adaptive Frenet Frame encoder: the frame is held until the tangent turns past ``alpha_p``.

    Holding the frame keeps a slow, steady turn from being lost step by step: the change
    accumulates until the tangent no longer quantises to ``t`` in the held frame (``alpha_p`` in the
    plane of the turn), then that turn symbol is emitted and the frame realigns to the Frenet frame
    of the step (Eq. 1). A realignment never emits ``t``, so no turn is lost out of the plane.

    >>> import numpy as np
    >>> line = np.c_[np.zeros(101), np.linspace(0, 0.01, 101), np.zeros(101)]
    >>> AffEncoder(base=19, step=0.001).push(np.arange(101) * 5_000_000, line).symbol.tolist() == [1] * 9
    True
    """

    name = "AFF"
    _adaptive = True


_ENCODERS = {"ff": FfEncoder, "aff": AffEncoder}


def make_encoder(
    encoder: str = "aff",
    base: int = 19,
    step: float = DEFAULT_STEP,
    max_jump: float | None = None,
    *,
    max_speed: float | None = DEFAULT_MAX_SPEED,
    time_unit: float = DEFAULT_TIME_UNIT,
    max_coordinate: float = DEFAULT_MAX_COORDINATE,
) -> FfEncoder | AffEncoder:
    """A fresh streaming encoder by name (``"ff"`` or ``"aff"``, any case); parameters as in ``FfEncoder``.

    It expects times in units of ``time_unit`` seconds (int ns by default) for the jump speed rule.
    """
    cls = _ENCODERS.get(str(encoder).lower())
    if cls is None:
        raise EncodingError(f"encoder must be 'ff' or 'aff', not {encoder!r}")
    return cls(
        base=base, step=step, max_jump=max_jump, max_speed=max_speed, time_unit=time_unit, max_coordinate=max_coordinate
    )


def encode(
    xyz,
    encoder: str = "aff",
    base: int = 19,
    step: float = DEFAULT_STEP,
    *,
    t=None,
    max_jump: float | None = None,
    max_speed: float | None = DEFAULT_MAX_SPEED,
    time_unit: float = DEFAULT_TIME_UNIT,
    max_coordinate: float = DEFAULT_MAX_COORDINATE,
    stats: dict[str, int] | None = None,
) -> Grammar:
    """Encode a whole position curve (metres, shape (n, 3)) into its action grammar.

    This is, by definition, one streaming ``push`` of every sample followed by ``flush``; any
    chunking of the same samples gives the same symbols. ``t`` (shape (n,), in units of
    ``time_unit`` seconds: int ns by default, ``time_unit=1.0`` for float seconds) enables the
    duplicate/backwards-time filter, fills ``Grammar.time`` and the jump speed rule: a sample
    further than ``min(max_jump, max_speed * dt * time_unit)`` metres from the previous accepted one
    is a jump (bridged, no path), ``max_jump`` defaulting to ``default_max_jump(max_speed)`` (0.5 m
    at the default 2 m/s).

    Without ``t`` times are sample indices and the rate is unknown, so the speed rule cannot apply:
    only ``max_jump`` does, a distance per sample, defaulting to 10 mm
    (``DEFAULT_MAX_JUMP_DISTANCE_ONLY``, 2 m/s at 200 Hz but only 0.1 m/s at 10 Hz: pass ``t``, or
    a ``max_jump`` fitting the rate). ``max_speed`` and ``time_unit`` are then checked but unused;
    ``max_speed=None`` gives the same distance-only rule with times.
    Samples with a coordinate beyond ``max_coordinate`` metres are dropped (``out_of_range``).
    ``stats``, when given, receives the run's counters (samples, accepted, and each kind of sample
    refused or bridged: ``nonfinite``, ``backwards``, ``jumps``, ``out_of_range``).
    """
    xyz = np.asarray(xyz, dtype=float)
    if xyz.ndim != 2 or xyz.shape[1] != 3:
        raise EncodingError(f"xyz must have shape (n, 3), not {xyz.shape}")
    if t is None:
        _speed_per_unit(max_speed, time_unit)  # unused, but bad values are refused all the same
    enc = make_encoder(
        encoder,
        base,
        step,
        max_jump,
        max_speed=None if t is None else max_speed,
        time_unit=time_unit,
        max_coordinate=max_coordinate,
    )
    times = np.arange(xyz.shape[0], dtype=np.int64) if t is None else np.asarray(t)
    grammar = Grammar.concat([enc.push(times, xyz), enc.flush()])
    if stats is not None:
        stats.update(enc.run_stats)
    return grammar


def load_kernels() -> None:
    """Load the compiled kernels now rather than on the first sample (from numba's cache this takes
    a few tenths of a second; the first compile on a new install a few seconds): the push kernel
    and the full one, which a push needs when a block fills up."""
    for t in (np.zeros(2, np.int64), np.zeros(2)):
        enc = FfEncoder()
        enc.push(t, np.zeros((2, 3)))
        _encode_kernel(t[:0], np.zeros((0, 3)), enc._f, enc._st, enc._tbuf, enc._out, _NO_FRAMES)


def frenet_frames(
    xyz,
    step: float = DEFAULT_STEP,
    *,
    t=None,
    max_jump: float | None = None,
    max_speed: float | None = DEFAULT_MAX_SPEED,
    time_unit: float = DEFAULT_TIME_UNIT,
    max_coordinate: float = DEFAULT_MAX_COORDINATE,
):
    """Discrete Frenet frames of a curve (metres) resampled every ``step`` metres of arc length.

    Returns ``(t, n, b)``, each of shape (m, 3): one orthonormal frame per unit step (Eq. 1:
    ``b_j = t_{j-1} x t_j / |.|``, ``n_j = b_j x t_j``), computed by the same kernel the FF encoder
    uses (so these are the frames its symbols refer to). Steps before the first turn take the first
    defined binormal; a curve with no turn at all has NaN ``n`` and ``b``. Jumps and
    the times ``t`` (keyword, sample times) as in ``encode``: without ``t`` only ``max_jump``
    applies (default 10 mm per sample), with it the speed rule too (``max_jump`` as in ``encode``).
    """
    xyz = np.asarray(xyz, dtype=float)
    if t is None:
        _speed_per_unit(max_speed, time_unit)  # unused, but bad values are refused all the same
    enc = FfEncoder(
        base=19,
        step=step,
        max_jump=max_jump,
        max_speed=None if t is None else max_speed,
        time_unit=time_unit,
        max_coordinate=max_coordinate,
    )
    enc._frames = []
    enc.push(np.arange(xyz.shape[0], dtype=np.int64) if t is None else np.asarray(t), xyz)
    frames = np.concatenate(enc._frames) if enc._frames else np.empty((0, 9))
    return _cover_undefined(frames[:, 0:3], frames[:, 3:6], frames[:, 6:9])


def _cover_undefined(t: np.ndarray, n: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Give the frames before the first defined binormal (the kernel leaves them zero) the first
    defined one: those steps are all parallel to the step before it. With no turn at all, n and b
    are NaN: a straight line has no Frenet frame, and a world axis would not be coordinate-free."""
    defined = np.flatnonzero(np.any(b != 0, axis=1))
    k = defined[0] if defined.size else b.shape[0]
    b[:k] = b[k] if defined.size else np.nan
    n[:k] = np.cross(b[:k], t[:k])
    return t, n, b
