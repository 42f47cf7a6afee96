"""Exceptions and warnings of pms_ident."""

__all__ = ['PmsIdentError', 'BagError', 'BagRecoveryWarning']


class PmsIdentError(Exception):
    """Base class of every pms_ident error."""


class BagError(PmsIdentError):
    """A bag cannot be written or read; the one-line message says which bag and why."""


class BagRecoveryWarning(UserWarning):
    """A bag was not closed cleanly; only the messages of its complete chunks were read."""
