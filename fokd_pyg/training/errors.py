"""Errors of a run that a person fixes by changing what they asked for.

``fokd`` prints any of them as one line (``fokd: error: ...``) and exits with status 2;
each message names the option, the file or the scene at fault.
"""

from __future__ import annotations

__all__ = ["CheckpointError", "NonFiniteLoss", "RunConflict", "UserError"]


class UserError(ValueError):
    """A request the library refuses: a bad option value, a conflicting run folder, ..."""


class RunConflict(UserError):
    """The run folder already holds a run, or another process trains into it, or the run
    would overwrite a checkpoint it reads."""


class CheckpointError(UserError):
    """A checkpoint cannot be read: missing, corrupt, not weights-only, or of another run."""


class NonFiniteLoss(UserError):
    """A training step produced a NaN or infinite loss (the last good checkpoint stays)."""
