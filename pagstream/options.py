"""Command-line options shared by several commands, declared once: the encoding, models, ROS bag
topics, zenoh sessions and Rerun outputs. Only argparse here: the adapters read the values."""

from __future__ import annotations

import argparse
import logging
import math
import sys
from typing import NamedTuple

from .encoders import DEFAULT_MAX_SPEED, DEFAULT_STEP, JUMP_HORIZON_S, SPEED_RANGE, STEP_RANGE
from .errors import UsageError

log = logging.getLogger(__name__)

__all__ = [
    "recordings",
    "encoder",
    "models",
    "ros",
    "zenoh",
    "rerun",
    "deprecated",
    "encoding",
    "Encoding",
    "step_text",
]


def recordings(p: argparse.ArgumentParser, *, required: bool = True) -> None:
    """Positional recordings (``.mcap`` files, ROS bags or folders of them)."""
    p.add_argument(
        "recordings",
        nargs="+" if required else "*",
        metavar="REC",
        help=".mcap recordings, ROS bags or folders of them" + ("" if required else " (default: the bundled ones)"),
    )


class _Given(argparse.Action):
    """Store the value and note that it was given (``<dest>_given``): a model's encoder and base are
    its own, so only an explicit, different one is an error."""

    def __call__(self, parser, namespace, values, option_string=None) -> None:
        setattr(namespace, self.dest, values)
        setattr(namespace, f"{self.dest}_given", True)


def _positive(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        v = float("nan")
    if not (v > 0 and math.isfinite(v)):
        raise argparse.ArgumentTypeError(f"expected a positive number, not {text!r}")
    return v


_LENGTH_UNITS = ((1e3, 1e3, "km"), (1.0, 1.0, "m"), (1e-4, 1e-3, "mm"), (0.0, 1e-6, "µm"))
"""``(from, metres per unit, unit)``: km from 1 km, m from 1 m, mm from 0.1 mm, µm below."""


def step_text(metres: float) -> str:
    """A unit step (m) as people read it, at every scale ``--step`` accepts: ``0.5 µm``, ``1 mm``,
    ``2.5 m``, ``100 km`` (never ``1e+08 mm``); the one format of every command's encoding line."""
    for floor, scale, unit in _LENGTH_UNITS:
        if abs(metres) >= floor:
            return f"{metres / scale:.6g} {unit}"
    return f"{metres:g} m"  # NaN


def _within(text: str, bounds: tuple[float, float], what: str, unit: str) -> float:
    """``text`` as a positive number within ``bounds`` (in ``unit``); ``what`` names it in the error."""
    v = _positive(text)
    lo, hi = bounds
    if not lo <= v <= hi:
        raise argparse.ArgumentTypeError(f"expected {what} of {lo:g} to {hi:g} {unit}, not {text!r}")
    return v


def _step(text: str) -> float:
    return _within(text, STEP_RANGE, "a unit step", "m")


def _speed(text: str) -> float:
    return _within(text, SPEED_RANGE, "a jump speed", "m/s")


def encoder(p: argparse.ArgumentParser, *, policy: bool = True, training: bool = False) -> None:
    """``--encoder``, ``--base``, ``--step``, ``--max-speed``: the encoding. A model's own step and
    jump threshold are used unless ``--step``/``--max-speed`` are given; training chooses them
    from the recordings."""
    if policy:
        p.add_argument(
            "--encoder", choices=["aff", "ff"], default="aff", action=_Given, help="frame policy (default: aff)"
        )
    p.add_argument(
        "--base", type=int, choices=[7, 19, 91], default=19, action=_Given, help="DCC alphabet size (default: 19)"
    )
    where = "chosen from the recordings" if training else f"the model's, else {DEFAULT_STEP:g} = 1 mm"
    p.add_argument("--step", type=_step, metavar="M", help=f"unit step of arc length in metres (default: {where})")
    where = "chosen from the recordings" if training else f"the model's, else {DEFAULT_MAX_SPEED:g} m/s"
    p.add_argument(
        "--max-speed",
        type=_speed,
        metavar="M/S",
        help=f"a sample moving faster than this from the one before is a jump, bridged, and so is one moving "
        f"further than this speed covers in {JUMP_HORIZON_S:g} s (at least 0.5 m) (default: {where})",
    )


def models(p: argparse.ArgumentParser, *, bundled_by_default: bool) -> None:
    """``--model [M ...]``: model files or folders; no value means the bundled models. ``--strict``
    turns a model that does not fit the recordings into an error."""
    default = "the bundled models" if bundled_by_default else "no classifier"
    p.add_argument(
        "--model",
        nargs="*",
        metavar="MODEL",
        help=f"model files (.pagmodel) or folders of them; no value: the bundled models (default: {default}); "
        "the models' encoder, base, step and jump threshold are used",
    )
    p.add_argument(
        "--strict",
        action="store_true",
        help="refuse (exit 2) models that do not fit the recordings (unknown behaviors, another scale or rate) "
        "instead of warning",
    )


def ros(p: argparse.ArgumentParser) -> None:
    """Which topics of a ROS bag hold the poses and the transitions."""
    g = p.add_argument_group("ROS bags (read directly)")
    g.add_argument(
        "--pose-topic",
        metavar="T",
        help="PoseStamped, PoseWithCovarianceStamped, Odometry, TransformStamped or TFMessage topic, with or "
        "without its leading slash (default: the only one; with --frame, the only TF topic)",
    )
    g.add_argument("--frame", metavar="F", help="child frame to follow on a TF topic (the tool frame of a chain)")
    g.add_argument(
        "--base-frame",
        metavar="B",
        help="follow the TF chain from B to --frame through the TF topic and /tf_static: one pose at every stamp "
        "of a moving link, with the latest transform of every other link",
    )
    g.add_argument(
        "--transition-topic",
        metavar="T",
        help="std_msgs/msg/String topic: the behavior that starts (log times moved onto the poses' header clock)",
    )


def ros2(p: argparse.ArgumentParser, what: str) -> None:
    """``--ros2`` (ROS 2 topics on rmw_zenoh's keys) and ``--domain`` (``ROS_DOMAIN_ID``)."""
    g = p.add_argument_group("ROS 2 over rmw_zenoh")
    g.add_argument(
        "--ros2",
        action="store_true",
        help=f"{what}; without --connect/--listen/--zenoh-config, connect like rmw_zenoh: $ZENOH_SESSION_CONFIG_URI "
        "or tcp/localhost:7447 (ros2 run rmw_zenoh_cpp rmw_zenohd), as a peer with gossip scouting",
    )
    g.add_argument("--domain", type=int, default=0, metavar="ID", help="ROS_DOMAIN_ID (default 0)")


def zenoh(p: argparse.ArgumentParser) -> None:
    """How to open the zenoh session (see ``pagstream.recorders.zenoh_io.open_session``)."""
    g = p.add_argument_group("zenoh")
    g.add_argument("--zenoh-config", metavar="FILE.json5", help="zenoh configuration file, used as it is")
    g.add_argument("--mode", choices=["peer", "client", "router"], help="session mode (default: zenoh's, peer)")
    g.add_argument(
        "--connect",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="endpoint to connect to, e.g. tcp/127.0.0.1:7447",
    )
    g.add_argument("--listen", action="append", default=[], metavar="ENDPOINT", help="endpoint to listen on")


def rerun(p: argparse.ArgumentParser, *, live: bool) -> None:
    """``--rerun SPEC`` (repeatable), the one Rerun output syntax of every command that logs to Rerun."""
    forms = "save:FILE.rrd, connect[:URL], spawn" + ("" if live else " or serve-web:PORT (127.0.0.1 only)")
    p.add_argument(
        "--rerun",
        action="append",
        default=[],
        metavar="SPEC",
        help=f"log to Rerun: {forms}; repeat for several (connect's default URL: rerun+http://127.0.0.1:9876/proxy)",
    )


class _Deprecated(argparse.Action):
    """An old spelling that still works for one release: it warns and appends ``--rerun`` specs."""

    def __init__(self, *args, spec: str, **kwargs):
        self.spec = spec
        super().__init__(*args, **kwargs)

    def __call__(self, parser, namespace, values, option_string=None):
        spec = self.spec.format(values)
        print(f"pagstream: warning: {option_string} is deprecated; use --rerun {spec}", file=sys.stderr)
        namespace.rerun = [*(namespace.rerun or []), spec]


def deprecated(p: argparse.ArgumentParser, flag: str, spec: str, *, takes_value: bool = True) -> None:
    """Keep ``flag`` working as ``--rerun spec`` (``{}`` is replaced by the flag's value)."""
    p.add_argument(
        flag,
        action=_Deprecated,
        spec=spec,
        nargs=None if takes_value else 0,
        metavar="VALUE" if takes_value else None,
        help=f"deprecated: use --rerun {spec.format('...')}",
    )


class Encoding(NamedTuple):
    """How to encode: encoder name, DCC base, unit step (m), jump threshold (m/s)."""

    encoder: str
    base: int
    step: float
    max_speed: float


def encoding(args: argparse.Namespace | None, loaded: dict | None) -> Encoding:
    """The models' own encoding when models are loaded, else the options' (defaults: 1 mm, 2 m/s);
    ``--step`` and ``--max-speed`` override either."""
    step = getattr(args, "step", None)
    speed = getattr(args, "max_speed", None)
    if loaded:
        m = next(iter(loaded.values()))
        task = m.robot_task
        for name, own in (("encoder", m.encoder.lower()), ("base", m.base)):
            if getattr(args, f"{name}_given", False) and getattr(args, name) != own:
                raise UsageError(
                    f"--{name} {getattr(args, name)}: the models read {m.encoder.upper()} DCC{m.base} grammars, "
                    f"the only ones they were trained on; drop --{name} (or train models with it)"
                )
        own_speed = task.max_speed if task is not None else DEFAULT_MAX_SPEED
        for flag, given, own, unit in (("--step", step, m.step, "m"), ("--max-speed", speed, own_speed, "m/s")):
            if given and given != own:
                log.warning(
                    "%s %g %s instead of the models' own %g %s (they were trained with it)",
                    flag,
                    given,
                    unit,
                    own,
                    unit,
                )
        return Encoding(m.encoder.lower(), m.base, step or m.step, speed or own_speed)
    return Encoding(getattr(args, "encoder", "aff"), args.base, step or DEFAULT_STEP, speed or DEFAULT_MAX_SPEED)
