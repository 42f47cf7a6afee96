"""Exceptions of pms_sim."""

__all__ = ['PmsSimError', 'ParameterError', 'ModelFileError']


class PmsSimError(Exception):
    """Base class of every pms_sim error."""


class ParameterError(PmsSimError, ValueError):
    """A motor or simulator parameter is invalid; the message names it."""


class ModelFileError(PmsSimError):
    """A model YAML file cannot be read or lacks a field; the message names the file."""
