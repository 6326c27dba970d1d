"""The one root of user errors.

Anything raised as an :class:`OccbenchError` is the user's to fix (a bad scene key, a tampered
dataset, a mistyped solver) and its ``str()`` is the one line the CLI prints before exiting 2.
Every other exception is a bug in occbench: the CLI says so and exits 1.  The stage classes also
derive from ``ValueError`` so that code catching the old base keeps working.
"""
from __future__ import annotations


class OccbenchError(Exception):
    """A user error; ``str()`` is the one line to show."""


class SceneError(OccbenchError, ValueError):
    """A user error in a scene file; ``str()`` is the one line to show."""


class DatasetError(OccbenchError, ValueError):
    """A dataset that is missing, incomplete, altered or malformed; ``str()`` is one line."""


class SolverError(OccbenchError, ValueError):
    """A solver that cannot be found or loaded, or bad solver options; ``str()`` is one line."""


class DetectError(OccbenchError, ValueError):
    """Detector inputs that cannot be used (a photo, a camera file, an LED map); one line."""


class UsageError(OccbenchError, ValueError):
    """Command-line options that contradict each other or name nothing; one line."""


class FixRefused(DetectError):
    """A pose ``locate`` found and refuses to print: it fails a plausibility test
    (:mod:`benchmark.run.plausibility`); ``test`` names it, ``str()`` is one line."""

    def __init__(self, message: str, test: str):
        super().__init__(message)
        self.test = test
