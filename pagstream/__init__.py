"""pagstream: position-based action grammar for robot contact tasks, as the samples arrive.

The core (this package's own modules) is pure computation, numpy in and numpy out: DCC bases,
Frenet-frame encoders, stream records, the per-robot pipeline, features and classifiers. The
adapters live in ``pagstream.recorders`` (sources and sinks of records: MCAP, zenoh, ROS, HIRO)
and ``pagstream.analyzers`` (what drives the pipeline: live analysis, review, evaluation, bench);
nothing here imports them, nor zenoh, mcap or rerun.
"""

import importlib as _importlib

__version__ = "0.1.0"

_EXPORTS: dict[str, str] = {
    "alpha": "dcc",
    "base_size": "dcc",
    "dcc_base": "dcc",
    "dcc_names": "dcc",
    "DEFAULT_MAX_JUMP": "encoders",
    "DEFAULT_STEP": "encoders",
    "AffEncoder": "encoders",
    "FfEncoder": "encoders",
    "Grammar": "encoders",
    "encode": "encoders",
    "frenet_frames": "encoders",
    "make_encoder": "encoders",
    "DecodeError": "errors",
    "EncodingError": "errors",
    "InputError": "errors",
    "ModelError": "errors",
    "OutputError": "errors",
    "PagstreamError": "errors",
    "UsageError": "errors",
    "Event": "pipeline",
    "Fault": "pipeline",
    "RobotPipeline": "pipeline",
    "Annotation": "records",
    "Outcome": "records",
    "Pose": "records",
    "PoseBatch": "records",
    "Symbol": "records",
    "Transition": "records",
    "Wrench": "records",
    "Run": "run",
    "behavior_at": "run",
    "quaternion_from_rpy": "run",
    "segment_grammar": "run",
}
"""Public name -> the module of this package that defines it, imported on first use: ``import
pagstream.cli`` (the executable) loads no numpy, so a Ctrl-C while it starts is handled as one."""

__all__ = ["__version__", *_EXPORTS]


def __getattr__(name: str) -> object:
    """A public name's value, or a submodule (``pagstream.dcc``), imported on first use."""
    module = _EXPORTS.get(name)
    if module is None:
        try:
            return _importlib.import_module(f".{name}", __name__)
        except ModuleNotFoundError as err:
            if err.name != f"{__name__}.{name}":
                raise
            raise AttributeError(f"module {__name__!r} has no attribute {name!r}") from None
    value = getattr(_importlib.import_module(f".{module}", __name__), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *_EXPORTS})
