"""One error hierarchy for pagstream: every error a user can cause is a ``PagstreamError``, and the
CLI turns any of them into one line (``pagstream: error: ...``) and exit code 2.

Each area has its own subclass; those about values are also ``ValueError``s, so code written
against the standard exceptions (scikit-learn's checks, callers' ``except ValueError``) still works.
"""

from __future__ import annotations

__all__ = ["PagstreamError", "DecodeError", "EncodingError", "InputError", "ModelError", "UsageError", "OutputError"]


class PagstreamError(Exception):
    """Root of every error pagstream raises on purpose."""


class DecodeError(PagstreamError, ValueError):
    """A message could not be understood (bad JSON, missing field, wrong type, value out of range)."""


class EncodingError(PagstreamError, ValueError):
    """Encoder parameters or input arrays are not usable (unknown encoder, bad base, wrong shape)."""


class InputError(PagstreamError):
    """A user-supplied file, folder or data set is missing, empty or malformed; the message names it."""


class ModelError(PagstreamError):
    """A model file is incompatible, tampered with, or does not fit the data."""


class UsageError(PagstreamError, ValueError):
    """A command-line value is not usable (e.g. ``--shard 5/2``); the message says what is expected."""


class OutputError(PagstreamError):
    """An output (file, folder, viewer) cannot be written to; the message names it."""
