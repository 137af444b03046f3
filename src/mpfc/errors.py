"""Exceptions raised by mpfc.

Every error subclasses :class:`MPFCError` and a built-in exception, so callers can catch
either ``mpfc.ConfigurationError`` or plain ``ValueError``.
"""

from __future__ import annotations

import warnings

__all__ = ["MPFCError", "ConfigurationError", "PathError", "TimingLawError", "SolverError", "MPFCWarning", "PathWarning"]


class MPFCError(Exception):
    """Base class of all mpfc errors."""


class ConfigurationError(MPFCError, ValueError):
    """An argument has the wrong type, size or value.

    The message names the argument, what was expected and what was given.
    """


class PathError(ConfigurationError):
    """A path violates a requirement (regularity, state bounds, ...) at a named theta."""


class TimingLawError(ConfigurationError):
    """A timing law violates assumption A7 (g(theta, v) > 0 before the path end)."""


class MPFCWarning(UserWarning):
    """A problem that can be solved, but not everywhere: e.g. a timing law that cannot stop at the end."""


class PathWarning(MPFCWarning):
    """A path check that the caller asked to warn rather than raise (e.g. ``check_curvature(warn=True)``)."""


def warn(message: str) -> None:
    """Emit an :class:`MPFCWarning` attributed to the user's call site."""
    warnings.warn(message, MPFCWarning, stacklevel=3)


class SolverError(MPFCError, RuntimeError):
    """A solve failed in ``strict`` mode, or a closed loop could not continue.

    Attributes
    ----------
    partial_result
        When raised from :func:`mpfc.simulate`, the :class:`~mpfc.SimulationResult` of the
        steps completed before the failure (so no data of the run is lost), else ``None``.
    """

    def __init__(self, message: str, partial_result: object | None = None) -> None:
        super().__init__(message)
        self.partial_result = partial_result
