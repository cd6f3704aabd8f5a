"""Exceptions and warnings raised by jamrheo.

Every error that a user can cause (bad input, a malformed file, a run that
cannot converge, a solver that fails) is a :class:`JamrheoError`; the CLI turns
it into one line on stderr and a non-zero exit status, without a traceback.
"""


class JamrheoError(Exception):
    """Base class of all errors jamrheo raises on purpose."""


class InputError(JamrheoError, ValueError):
    """A parameter, config value or file is malformed or non-physical."""


class PackingFileError(InputError):
    """A packing file cannot be read; the message names the file and the problem."""


class ConvergenceError(JamrheoError, RuntimeError):
    """An iterative method (FIRE, pressure control, Krylov, LOBPCG) did not converge."""


class UnjammedError(ConvergenceError):
    """The requested state is not jammed (no rigid backbone at this N and pressure)."""


class SolverError(JamrheoError, RuntimeError):
    """A linear-response solve failed (singular system, stagnation, out of memory)."""


class ConfigError(InputError):
    """A study config is malformed; the message names the file and the key."""


class AnalysisError(JamrheoError, ValueError):
    """An analysis cannot be done: too few points, missing variables or values."""


class CollapseError(AnalysisError):
    """The data do not collapse: the best collapse quality exceeds the threshold."""


class JamrheoWarning(UserWarning):
    """Warnings issued by jamrheo (turned into errors by the test suite)."""
