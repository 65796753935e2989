"""Errors of the bag package; every message names the problem and what to do."""

from __future__ import annotations


class BagError(Exception):
    """Base class of every bag error."""


class BagExistsError(BagError):
    """The output bag already exists; the writer never overwrites."""


class BagNotFoundError(BagError):
    """No bag at the given path."""


class BagTruncatedError(BagError):
    """An MCAP file was never finished (its writer was killed)."""


class ForeignFileError(BagError):
    """The file is not a rosbag2 MCAP bag (not MCAP at all, or not the ros2/cdr profile)."""


class BagFormatError(BagError):
    """A bag whose metadata or records are inconsistent."""


class SchemaNotFoundError(BagError):
    """No installed .msg definition for a message type."""
