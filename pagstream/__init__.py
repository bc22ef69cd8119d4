"""pagstream: position-based action grammar for robot contact tasks, as the samples arrive.

The core (this package's own modules) is pure computation, numpy in and numpy out: DCC bases,
Frenet-frame encoders, stream records, the per-robot pipeline, features and classifiers. The
adapters live in ``pagstream.recorders`` (sources and sinks of records: MCAP, zenoh, ROS, HIRO)
and ``pagstream.analyzers`` (what drives the pipeline: live analysis, review, evaluation, bench);
nothing here imports them, nor zenoh, mcap or rerun.
"""

from .dcc import alpha as alpha
from .dcc import base_size as base_size
from .dcc import dcc_base as dcc_base
from .dcc import dcc_names as dcc_names
from .encoders import DEFAULT_MAX_JUMP as DEFAULT_MAX_JUMP
from .encoders import DEFAULT_STEP as DEFAULT_STEP
from .encoders import AffEncoder as AffEncoder
from .encoders import FfEncoder as FfEncoder
from .encoders import Grammar as Grammar
from .encoders import encode as encode
from .encoders import frenet_frames as frenet_frames
from .encoders import make_encoder as make_encoder
from .errors import DecodeError as DecodeError
from .errors import EncodingError as EncodingError
from .errors import InputError as InputError
from .errors import ModelError as ModelError
from .errors import OutputError as OutputError
from .errors import PagstreamError as PagstreamError
from .errors import UsageError as UsageError
from .pipeline import Event as Event
from .pipeline import Fault as Fault
from .pipeline import RobotPipeline as RobotPipeline
from .records import Annotation as Annotation
from .records import Outcome as Outcome
from .records import Pose as Pose
from .records import PoseBatch as PoseBatch
from .records import Symbol as Symbol
from .records import Transition as Transition
from .records import Wrench as Wrench
from .run import Run as Run
from .run import behavior_at as behavior_at
from .run import quaternion_from_rpy as quaternion_from_rpy
from .run import segment_grammar as segment_grammar

__version__ = "0.1.0"
