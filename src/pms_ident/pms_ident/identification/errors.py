"""Exceptions of the identification core.

:class:`IdentificationError` derives from the package's :class:`pms_ident.errors.PmsIdentError`
(so ``except PmsIdentError`` catches it) and from ValueError (bad data is a bad value). It
can move into ``pms_ident/errors.py`` and be re-exported here without changing its type.
"""

from pms_ident.errors import PmsIdentError

__all__ = ['IdentificationError']


class IdentificationError(PmsIdentError, ValueError):
    """The data cannot be identified; the one-line message says why and what to do."""
