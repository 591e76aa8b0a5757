"""One exception hierarchy for the whole platform.

Every error a user can cause is a :class:`GhostError` whose message says what was wrong, where,
and what to do; the CLI prints it on one line without a traceback.
"""

from __future__ import annotations


class GhostError(Exception):
    """Root of every error the platform raises on purpose."""


class LogFormatError(GhostError):
    """A file is not a readable, valid GHOST episode log."""


class WriterError(GhostError):
    """The episode writer refused a call (bad data, wrong order, closed writer)."""


class CatalogError(GhostError):
    """The catalog, a query or a split could not be used as asked."""


class QueryError(CatalogError):
    """A user predicate was refused (not one read-only SQL expression)."""


class IngestError(GhostError):
    """An import source (bag, HDF5, video folder) or its mapping is unusable."""


class SimError(GhostError):
    """A simulation task, seed or setting is invalid."""


class TrainingError(GhostError):
    """A training or evaluation job was configured or fed wrongly."""


class ExecutorError(GhostError):
    """Tasks could not be run where asked (Ray missing or unreachable), or one failed every attempt."""
