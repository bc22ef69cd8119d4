"""Synthetic robot tasks for tests: seeded, physically plausible pose streams as lists of ``Run``.

HIRO is one task (4 phases, 200 Hz, mm-scale); these are others, so that nothing in pagstream
quietly depends on HIRO's phase names, count, order, sample rate or scale:

| task | robot / frame | phases (per run) | rate | scale |
| --- | --- | --- | --- | --- |
| ``pick_and_place`` | picker / base_link | reach grasp lift carry place, 2-3 times | 100 Hz | 0.1-0.6 m moves |
| ``two_phase`` | pusher / table | push retract | 50 Hz | 0.1-0.3 m |
| ``one_phase`` | wiper / world | wipe | 100 Hz | 3-8 cm circles |
| ``fast_10hz`` | gantry / map | transit inspect return, one logger jump | 10 Hz | metres, up to 1 m/s |

How a run is made: each phase is a parametric path (line, hop, arc about the base, circles,
sweep) traversed with a minimum-jerk time law (``10s^3 - 15s^4 + 6s^5``) or a cruise law (smooth
ramps, constant speed between), sampled on the task's clock with ±3% timing jitter (strictly
increasing, int64 ns); the ideal path gets a smooth tracking error that grows with speed
(~0.1-0.3 mm, zero at rest) and 1 µm white noise, and is quantised to 1 µm like a logger. Phases
differ by what they do (direction, curvature, speed pattern); their durations overlap, and every
run draws its own start pose, scale (±20%), speed (±30%) and phase durations, so no phase is
told apart by duration alone. Run ``i`` of a task is the same for a given seed whatever ``n_runs``.

``fast_10hz`` moves up to 100 mm per sample (above pagstream's default ``max_jump`` of 10 mm) and
each run carries one logger jump: from one sample inside ``inspect`` on (in a slow part of the
scan), every position is offset by 5 cm in a random direction (metadata ``jump_index``, ``jump_offset_m``).

``write_task(runs, folder)`` writes one MCAP recording per run (``<run_id>.mcap``).
"""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path

import numpy as np

from pagstream.recorders.mcap_io import write_run
from pagstream.run import Run, quaternion_from_rpy

__all__ = ["pick_and_place", "two_phase", "one_phase", "fast_10hz", "write_task", "TASKS", "PHASES", "QUANTUM"]

QUANTUM = 1e-6  # m: positions are logged to 1 µm
UP = np.array([0.0, 0.0, 1.0])
Path3 = Callable[[np.ndarray], np.ndarray]  # s in [0, 1] (k,) -> offset from the phase's start (k, 3), 0 at s=0


def min_jerk(u: np.ndarray) -> np.ndarray:
    """Minimum-jerk progress 0 -> 1 for normalised time ``u`` in [0, 1] (rest to rest)."""
    return u**3 * (10 - 15 * u + 6 * u**2)


def cruise(u: np.ndarray, ramp: float = 0.15) -> np.ndarray:
    """Progress 0 -> 1 at constant speed, with minimum-jerk-smooth ramps over ``ramp`` of the time
    at each end (rest to rest, continuous speed)."""
    u = np.asarray(u, dtype=float)
    v = 1.0 / (1.0 - ramp)  # cruise speed in progress per unit time
    up = np.clip(u / ramp, 0, 1)
    down = np.clip((u - (1 - ramp)) / ramp, 0, 1)
    # speed v * min_jerk(x) on the way up, v * (1 - min_jerk(x)) on the way down; integrated:
    rise = ramp * v * (up**4 * (2.5 - 3 * up + up**2))
    mid = v * np.clip(u - ramp, 0, 1 - 2 * ramp)
    fall = ramp * v * (down - down**4 * (2.5 - 3 * down + down**2))
    return np.clip(rise + mid + fall, 0, 1)


# ---------------------------------------------------------------------------------------------
# Paths: offsets from the phase's start point, as functions of the progress s.


def line(d) -> Path3:
    d = np.asarray(d, dtype=float)
    return lambda s: s[:, None] * d


def hop(d, height: float) -> Path3:
    """A straight move ``d`` lifted by a parabola of ``height`` at mid-way (up, over, down)."""
    d = np.asarray(d, dtype=float)
    return lambda s: s[:, None] * d + (4 * height * s * (1 - s))[:, None] * UP


def swing(start, angle: float, d_radius: float, d_z: float = 0.0) -> Path3:
    """An arc about the vertical axis through the origin (a base joint turning): ``angle`` rad,
    with the horizontal radius changing by ``d_radius`` and the height by ``d_z`` on the way."""
    start = np.asarray(start, dtype=float)
    r0, a0 = float(np.hypot(start[0], start[1])), float(np.arctan2(start[1], start[0]))

    def f(s):
        r, a = r0 + d_radius * s, a0 + angle * s
        p = np.stack([r * np.cos(a), r * np.sin(a), start[2] + d_z * s], axis=1)
        return p - start

    return f


def loops(radius: float, turns: float, drift, ccw: bool, phase0: float) -> Path3:
    """``turns`` circles of ``radius`` in the horizontal plane, the centre drifting by ``drift``."""
    drift = np.asarray(drift, dtype=float)
    sign = 1.0 if ccw else -1.0

    def f(s):
        a = phase0 + sign * 2 * np.pi * turns * s
        c = np.stack([np.cos(a) - np.cos(phase0), np.sin(a) - np.sin(phase0), 0 * s], axis=1)
        return radius * c + s[:, None] * drift

    return f


def sweep(along, across, passes: int) -> Path3:
    """A lawn-mower scan: advance by ``along`` while going ``passes`` times across ``across``
    and back with rounded turns (a sinusoidal sweep)."""
    along, across = np.asarray(along, dtype=float), np.asarray(across, dtype=float)
    return lambda s: s[:, None] * along + (0.5 * (1 - np.cos(np.pi * passes * s)))[:, None] * across


def arc_back(back, rise: float) -> Path3:
    """Up first, then back: ``back`` (horizontal) with a quarter-sine rise of ``rise``."""
    back = np.asarray(back, dtype=float)
    return lambda s: s[:, None] * back + (rise * np.sin(np.pi / 2 * s))[:, None] * UP


def bend(d, side, depth: float) -> Path3:
    """A move ``d`` bowed sideways (towards unit ``side``) by ``depth`` at mid-way (a half sine)."""
    d, side = np.asarray(d, dtype=float), np.asarray(side, dtype=float)
    return lambda s: s[:, None] * d + (depth * np.sin(np.pi * s))[:, None] * side


# ---------------------------------------------------------------------------------------------
# A run builder: phases one after another on one clock.


class _RunBuilder:
    """Appends phases sample by sample; ``run()`` adds noise and quantisation and makes the Run."""

    def __init__(self, rng: np.random.Generator, start, rate_hz: float, t0_ns: int = 0):
        self.rng, self.dt = rng, 1.0 / rate_hz
        self.points = [np.asarray(start, dtype=float)[None, :]]
        self.starts: list[tuple[int, str]] = []  # (first sample, behavior)
        self.t0_ns = t0_ns

    @property
    def here(self) -> np.ndarray:
        return self.points[-1][-1]

    @property
    def n(self) -> int:
        return sum(len(p) for p in self.points)

    def phase(self, name: str) -> _RunBuilder:
        """Start behavior ``name`` at the next sample (the first phase at the start pose)."""
        self.starts.append((self.n if self.starts else 0, name))
        return self

    def move(self, path: Path3, duration_s: float, law=min_jerk) -> _RunBuilder:
        """Follow ``path`` from here in ``duration_s`` with the time law ``law``."""
        k = max(2, round(duration_s / self.dt))
        s = law(np.arange(1, k + 1) / k)
        self.points.append(self.here + path(s))
        return self

    def travel(self, path: Path3, mean_speed: float, law=min_jerk, min_s: float = 0.3) -> _RunBuilder:
        """Follow ``path`` at ``mean_speed`` m/s on average (min-jerk peak: 1.875 times that)."""
        return self.move(path, max(min_s, path_length(path) / mean_speed), law)

    def dwell(self, duration_s: float) -> _RunBuilder:
        k = max(1, round(duration_s / self.dt))
        self.points.append(np.repeat(self.here[None, :], k, axis=0))
        return self

    def positions(self, tracking_m: float) -> np.ndarray:
        """Ideal path + speed-scaled smooth tracking error + 1 µm noise, quantised to 1 µm."""
        xyz = np.concatenate(self.points)
        speed = np.linalg.norm(np.gradient(xyz, axis=0), axis=1)
        weight = speed / max(float(speed.max()), 1e-12)
        width = max(1, round(0.25 / self.dt))  # ~0.25 s correlation
        kernel = np.exp(-0.5 * (np.arange(-3 * width, 3 * width + 1) / width) ** 2)
        raw = self.rng.normal(size=(xyz.shape[0] + kernel.size - 1, 3))
        smooth = np.stack([np.convolve(raw[:, i], kernel, mode="valid") for i in range(3)], axis=1)
        smooth *= tracking_m / smooth.std()
        xyz = xyz + smooth * weight[:, None] + self.rng.normal(scale=QUANTUM, size=xyz.shape)
        return np.round(xyz / QUANTUM) * QUANTUM

    def times(self, n: int) -> np.ndarray:
        """Sample times in ns: the nominal clock with ±3% jitter, strictly increasing."""
        dt_ns = self.dt * 1e9
        jitter = self.rng.uniform(-0.03, 0.03, size=n) * dt_ns
        jitter[0] = 0.0
        return self.t0_ns + np.round(np.arange(n) * dt_ns + jitter).astype(np.int64)

    def run(
        self,
        *,
        robot: str,
        run_id: str,
        source: str,
        frame_id: str,
        tracking_m: float,
        metadata: dict[str, str],
        xyz: np.ndarray | None = None,
        turn_with_base: bool = False,
    ) -> Run:
        xyz = self.positions(tracking_m) if xyz is None else xyz
        t = self.times(xyz.shape[0])
        # the tool points down; on an arm it turns with the base joint
        yaw = np.unwrap(np.arctan2(xyz[:, 1], xyz[:, 0])) if turn_with_base else np.zeros(xyz.shape[0])
        quat = np.round(quaternion_from_rpy(np.pi, 0.0, yaw), 9)
        return Run(
            robot=robot,
            run_id=run_id,
            t=t,
            xyz=xyz,
            quat=quat,
            frame_id=frame_id,
            transitions=[(int(t[i]), b) for i, b in self.starts],
            outcome="success",
            source=source,
            metadata={"generator": f"tests/tasks.py:{source.removeprefix('synthetic_')}", **metadata},
        )


def path_length(path: Path3, k: int = 400) -> float:
    """Length (m) of a path from s = 0 to 1."""
    p = path(np.linspace(0.0, 1.0, k + 1))
    return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum())


def _rngs(seed: int, n_runs: int, salt: int) -> list[np.random.Generator]:
    """One generator per run, independent of ``n_runs`` (run i is the same for any n_runs)."""
    return [np.random.default_rng([salt, seed, i]) for i in range(n_runs)]


def _unit(v) -> np.ndarray:
    v = np.asarray(v, dtype=float)
    return v / np.linalg.norm(v)


def _horizontal(angle: float) -> np.ndarray:
    return np.array([np.cos(angle), np.sin(angle), 0.0])


def _meta(scale: float, speed: float, seed: int, **extra) -> dict[str, str]:
    return {
        "scale": f"{scale:.3f}",
        "speed": f"{speed:.3f}",
        "seed": str(seed),
        **{k: str(v) for k, v in extra.items()},
    }


# ---------------------------------------------------------------------------------------------
# The tasks.


def _pick_cycle(b: _RunBuilder, rng: np.random.Generator, scale: float, speed: float, first: bool) -> None:
    """One reach-grasp-lift-carry-place cycle from wherever the tool is (speeds in m/s, mean)."""
    hover = rng.uniform(0.04, 0.07) * scale  # pre-grasp height above the part
    pick = np.array([rng.uniform(0.40, 0.60) * scale, rng.uniform(0.05, 0.30) * scale, 0.02 + hover])
    arc = (rng.uniform(0.06, 0.12) if first else rng.uniform(0.10, 0.18)) * scale
    b.phase("reach").travel(hop(pick - b.here, arc), rng.uniform(0.12, 0.22) * speed)
    b.phase("grasp").travel(
        line([*rng.normal(scale=0.004, size=2), -hover + 0.005]), rng.uniform(0.02, 0.04) * speed, law=cruise
    )
    b.move(loops(0.002, 1.0, [0, 0, -0.005], bool(rng.integers(2)), 0.0), rng.uniform(0.4, 0.8) / speed, law=cruise)
    b.dwell(rng.uniform(0.3, 0.6))  # the gripper closes
    b.phase("lift").travel(
        line([*rng.normal(scale=0.01, size=2), rng.uniform(0.12, 0.20) * scale]), rng.uniform(0.10, 0.18) * speed
    )
    angle = -rng.uniform(0.7, 1.2)  # a base swing towards the place area (negative y)
    b.phase("carry").travel(
        swing(b.here, angle, rng.uniform(-0.15, -0.05) * scale, rng.uniform(-0.02, 0.02)),
        rng.uniform(0.15, 0.25) * speed,
    )
    drop = -rng.uniform(0.08, 0.14) * scale
    b.phase("place").travel(line([*rng.normal(scale=0.005, size=2), drop]), rng.uniform(0.05, 0.09) * speed)
    b.dwell(rng.uniform(0.2, 0.5))  # the gripper opens
    b.travel(line([0, 0, rng.uniform(0.02, 0.04)]), rng.uniform(0.04, 0.08) * speed)  # clear the part


def pick_and_place(n_runs: int = 10, seed: int = 0) -> list[Run]:
    """Pick-and-place, 100 Hz, tens of cm: ``reach grasp lift carry place`` repeated 2-3 times
    per run (the phase order is cyclic: ``place`` is followed by ``reach`` again).

    reach: a hop (up, over, down) to 4-7 cm above the next part; grasp: a slow straight descent,
    a small alignment circle, a pause; lift: straight up 12-20 cm; carry: a flat arc about the
    base (0.7-1.2 rad); place: a descent of 8-14 cm, a pause, a 2-4 cm retreat up.
    """
    runs = []
    for i, rng in enumerate(_rngs(seed, n_runs, 101)):
        scale, speed = rng.uniform(0.8, 1.2), rng.uniform(0.7, 1.3)
        start = np.array([0.35, 0.0, 0.30]) * scale + rng.normal(scale=0.03, size=3)
        b = _RunBuilder(rng, start, 100.0)
        cycles = int(rng.integers(2, 4))
        for c in range(cycles):
            _pick_cycle(b, rng, scale, speed, first=c == 0)
        runs.append(
            b.run(
                robot="picker",
                run_id=f"pick_and_place-s{seed}-{i:03d}",
                source="synthetic_pick_and_place",
                frame_id="base_link",
                tracking_m=2e-4,
                metadata=_meta(scale, speed, seed, cycles=cycles),
                turn_with_base=True,
            )
        )
    return runs


def two_phase(n_runs: int = 10, seed: int = 0) -> list[Run]:
    """Push then retract, 50 Hz: ``push`` is a slow straight push along the table (3-8 cm/s,
    10-25 cm) with stick-slip wobble across it; ``retract`` a fast (up to ~0.3 m/s) arc up and
    back towards the start."""
    runs = []
    for i, rng in enumerate(_rngs(seed, n_runs, 202)):
        scale, speed = rng.uniform(0.8, 1.2), rng.uniform(0.7, 1.3)
        start = np.array([0.45, 0.0, 0.05]) + rng.normal(scale=[0.05, 0.08, 0.005])
        heading = rng.uniform(-0.5, 0.5)
        d, across = _horizontal(heading), _horizontal(heading + np.pi / 2)
        length = rng.uniform(0.10, 0.25) * scale
        v = rng.uniform(0.03, 0.08) * speed
        wobble_hz, wobble = rng.uniform(1.0, 2.5), rng.uniform(0.001, 0.002)
        duration = length / v
        cycles = wobble_hz * duration

        def push(s, d=d, across=across, length=length, cycles=cycles, wobble=wobble):
            return s[:, None] * length * d + (wobble * np.sin(2 * np.pi * cycles * s))[:, None] * across

        b = _RunBuilder(rng, start, 50.0, t0_ns=1_700_000_000_000_000_000 + int(rng.integers(10**15)))
        b.phase("push").move(push, duration, law=cruise)
        back = -rng.uniform(0.5, 1.0) * length * d
        rise = rng.uniform(0.05, 0.10) * scale
        b.phase("retract").travel(arc_back(back, rise), rng.uniform(0.08, 0.15) * speed)
        b.dwell(rng.uniform(0.2, 0.6))
        runs.append(
            b.run(
                robot="pusher",
                run_id=f"two_phase-s{seed}-{i:03d}",
                source="synthetic_two_phase",
                frame_id="table",
                tracking_m=1e-4,
                metadata=_meta(scale, speed, seed),
            )
        )
    return runs


def one_phase(n_runs: int = 10, seed: int = 0) -> list[Run]:
    """Wiping, 100 Hz, one behavior ``wipe``: 2-5 circles of 3-8 cm radius on the table, clockwise
    or not, the centre drifting 5-15 cm, at 0.25-0.6 turn per second."""
    runs = []
    for i, rng in enumerate(_rngs(seed, n_runs, 303)):
        scale, speed = rng.uniform(0.8, 1.2), rng.uniform(0.7, 1.3)
        start = np.array([0.5, 0.1, 0.02]) + rng.normal(scale=[0.05, 0.1, 0.003])
        turns = float(rng.uniform(2, 5))
        drift = _horizontal(rng.uniform(0, 2 * np.pi)) * rng.uniform(0.05, 0.15) * scale
        path = loops(rng.uniform(0.03, 0.08) * scale, turns, drift, bool(rng.integers(2)), rng.uniform(0, 2 * np.pi))
        b = _RunBuilder(rng, start, 100.0)
        b.phase("wipe").move(path, turns / (rng.uniform(0.25, 0.6) * speed), law=lambda u: cruise(u, 0.1))
        runs.append(
            b.run(
                robot="wiper",
                run_id=f"one_phase-s{seed}-{i:03d}",
                source="synthetic_one_phase",
                frame_id="world",
                tracking_m=1e-4,
                metadata=_meta(scale, speed, seed, turns=f"{turns:.2f}"),
            )
        )
    return runs


FAST_JUMP_M = 0.05


def _jump_sample(rng: np.random.Generator, xyz: np.ndarray, lo: int, hi: int) -> int:
    """A sample in ``[lo, hi)`` where the scan is slow (a turn), so that the jump stands out."""
    step = np.linalg.norm(xyz[lo:hi] - xyz[lo - 1 : hi - 1], axis=1)
    slow = np.flatnonzero(step <= np.quantile(step, 0.3))
    return lo + int(rng.choice(slow))


def fast_10hz(n_runs: int = 10, seed: int = 0) -> list[Run]:
    """A gantry inspecting parts on a 10 Hz logger, metres at up to 1 m/s: ``transit`` (a 1.5-4.5 m
    move, slightly bowed, min-jerk, peak 0.3-1 m/s), ``inspect`` (down 0.15-0.3 m, a 3-5 pass
    lawn-mower scan 0.2-0.45 m wide at 0.07-0.3 m/s mean, back up), ``return`` (a wide arc back
    to the start, peak 0.3-1 m/s). Each run has one logger jump: a 5 cm offset from one slow
    sample of the scan on (metadata ``jump_index``, ``jump_offset_m``)."""
    runs = []
    for i, rng in enumerate(_rngs(seed, n_runs, 404)):
        scale, speed = rng.uniform(0.8, 1.2), rng.uniform(0.7, 1.3)
        start = np.array([0.0, 0.0, 1.2]) + rng.normal(scale=[0.3, 0.3, 0.05])
        heading = rng.uniform(0, 2 * np.pi)
        d = _horizontal(heading) * rng.uniform(1.5, 4.5) * scale
        b = _RunBuilder(rng, start, 10.0, t0_ns=1_650_000_000_000_000_000 + int(rng.integers(10**15)))
        side = _horizontal(heading + np.pi / 2) * (1 if rng.integers(2) else -1)
        peak = min(1.0, rng.uniform(0.4, 0.8) * speed)  # m/s; min-jerk peak = 1.875 x mean
        b.phase("transit").travel(bend(d + [0, 0, -0.1], side, rng.uniform(0.05, 0.25) * scale), peak / 1.875)
        b.dwell(rng.uniform(0.3, 1.0))
        along = _horizontal(heading) * rng.uniform(0.15, 0.4) * scale
        across = side * rng.uniform(0.2, 0.45) * scale
        passes = int(rng.integers(3, 6))
        drop = rng.uniform(0.15, 0.30)
        b.phase("inspect").move(line([0, 0, -drop]), rng.uniform(1.0, 2.0) / speed)
        first_scan = b.n
        b.travel(sweep(along, across, passes), rng.uniform(0.10, 0.24) * speed, law=cruise)
        last_scan = b.n
        b.move(line([0, 0, drop]), rng.uniform(1.0, 2.0) / speed)
        back = start - b.here
        peak = min(1.0, rng.uniform(0.4, 0.9) * speed)
        b.phase("return").travel(bend(back, -side, rng.uniform(0.3, 0.8) * scale), peak / 1.875)
        xyz = b.positions(tracking_m=3e-4)
        j = _jump_sample(
            rng, xyz, first_scan + (last_scan - first_scan) // 5, last_scan - (last_scan - first_scan) // 5
        )
        offset = _unit(rng.normal(size=3)) * FAST_JUMP_M
        xyz[j:] = np.round((xyz[j:] + offset) / QUANTUM) * QUANTUM
        meta = _meta(
            scale, speed, seed, passes=passes, jump_index=j, jump_offset_m=",".join(f"{v:.6f}" for v in offset)
        )
        runs.append(
            b.run(
                robot="gantry",
                run_id=f"fast_10hz-s{seed}-{i:03d}",
                source="synthetic_fast_10hz",
                frame_id="map",
                tracking_m=3e-4,
                metadata=meta,
                xyz=xyz,
            )
        )
    return runs


PHASES: dict[str, tuple[str, ...]] = {  # each task's behaviors, in order of first appearance
    "pick_and_place": ("reach", "grasp", "lift", "carry", "place"),
    "two_phase": ("push", "retract"),
    "one_phase": ("wipe",),
    "fast_10hz": ("transit", "inspect", "return"),
}


def drawers(n_runs: int = 12, seed: int = 0) -> list[Run]:
    """80 Hz, opening drawers: ``reach`` (a hop to the handle, 10-25 cm), ``grip`` (press in 1-2 cm,
    then a 0.2-0.6 s dwell), ``pull`` (15-30 cm out, a slight sag), ``let_go`` (back 1-2 cm, then up
    5-10 cm), 2-3 drawers per run; dwells of 0-0.7 s after half the reaches and pulls. Written as a
    held-out task after the defaults were set (docs/any-task.md); not in ``TASKS``."""
    runs = []
    for i, rng in enumerate(_rngs(seed, n_runs, 1313)):
        scale, speed = rng.uniform(0.75, 1.25), rng.uniform(0.7, 1.3)
        b = _RunBuilder(rng, np.array([0.3, 0.2, 0.5]) + rng.uniform(-0.05, 0.05, size=3), 80.0)
        face = _horizontal(rng.uniform(-0.4, 0.4))  # the cabinet's outward normal
        for _ in range(int(rng.integers(2, 4))):
            depth = rng.uniform(0.05, 0.12)
            target = (face * depth + np.array([0, rng.uniform(-0.1, 0.1), rng.uniform(-0.15, 0.1)])) * scale
            b.phase("reach").travel(hop(target, rng.uniform(0.01, 0.04)), rng.uniform(0.08, 0.15) * speed)
            if rng.random() < 0.5:
                b.dwell(rng.uniform(0.0, 0.7))
            b.phase("grip").travel(line(-face * rng.uniform(0.01, 0.02) * scale), rng.uniform(0.01, 0.02) * speed)
            b.dwell(rng.uniform(0.2, 0.6))
            out = bend(face * rng.uniform(0.15, 0.3) * scale, [0, 0, -1], 0.005 * scale)
            b.phase("pull").travel(out, rng.uniform(0.06, 0.12) * speed, law=cruise)
            if rng.random() < 0.5:
                b.dwell(rng.uniform(0.0, 0.7))
            b.phase("let_go").travel(line(face * rng.uniform(0.01, 0.02) * scale), rng.uniform(0.02, 0.04) * speed)
            b.travel(line([0, 0, rng.uniform(0.05, 0.1) * scale]), rng.uniform(0.05, 0.1) * speed)
        run_id = f"drawer-s{seed}-{i:03d}"
        meta = _meta(scale, speed, seed)
        runs.append(
            b.run(
                robot="opener",
                run_id=run_id,
                source="synthetic_drawers",
                frame_id="cabinet",
                tracking_m=2e-4,
                metadata=meta,
            )
        )
    return runs


def welding(n_runs: int = 12, seed: int = 0) -> list[Run]:
    """250 Hz, mm-cm scale: ``align`` (2-3 small slow corrections with dwells) and ``weld`` (a slow
    weaving seam, then a dwell) alternating, 1-3 seams, then ``retreat`` (up and away, never left).
    Not in ``TASKS``: the tracker's test of behaviors that alternate."""
    runs = []
    for i, rng in enumerate(_rngs(seed, n_runs, 606)):
        scale, speed = rng.uniform(0.8, 1.2), rng.uniform(0.7, 1.3)
        b = _RunBuilder(rng, np.array([0.5, 0.1, 0.05]) + rng.normal(scale=0.01, size=3), 250.0)
        for _ in range(int(rng.integers(1, 4))):
            b.phase("align")
            for _ in range(int(rng.integers(2, 4))):
                b.travel(line(rng.normal(scale=0.006 * scale, size=3)), rng.uniform(0.005, 0.01) * speed)
                b.dwell(rng.uniform(0.05, 0.4))
            h, length, weave = rng.uniform(0, 2 * np.pi), rng.uniform(0.03, 0.08) * scale, rng.uniform(0.001, 0.002)
            d, a, n = _horizontal(h), _horizontal(h + 1.57), length / 0.004

            def seam(u, d=d, a=a, length=length, weave=weave, n=n):
                return u[:, None] * length * d + (weave * np.sin(2 * np.pi * n * u))[:, None] * a

            b.phase("weld").move(seam, length / (rng.uniform(0.004, 0.008) * speed), law=cruise)
            b.dwell(rng.uniform(0.1, 0.8))
        b.phase("retreat").travel(bend([0.05, 0.05, 0.1], [1, 0, 0], 0.02), rng.uniform(0.05, 0.1) * speed)
        meta = _meta(scale, speed, seed)
        runs.append(
            b.run(
                robot="welder",
                run_id=f"welding-s{seed}-{i:03d}",
                source="synthetic_welding",
                frame_id="cell",
                tracking_m=5e-5,
                metadata=meta,
            )
        )
    return runs


TASKS: dict[str, Callable[..., list[Run]]] = {
    "pick_and_place": pick_and_place,
    "two_phase": two_phase,
    "one_phase": one_phase,
    "fast_10hz": fast_10hz,
}


def write_task(runs: list[Run], folder: str | os.PathLike) -> list[Path]:
    """Write each run as ``folder/<run_id>.mcap`` (the folder is created); returns the paths."""
    out = Path(folder)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for run in runs:
        path = out / f"{run.run_id}.mcap"
        write_run(run, path)
        paths.append(path)
    return paths
