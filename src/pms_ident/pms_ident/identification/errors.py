"""Exceptions of the identification core.

They live here until the package-wide ``pms_ident/errors.py`` exists; that module can
import and re-export them without changing their type.
"""

__all__ = ['IdentificationError']


class IdentificationError(ValueError):
    """The data cannot be identified; the one-line message says why and what to do."""
