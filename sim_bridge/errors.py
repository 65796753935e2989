"""Error types of the SUMO side. Library exceptions are wrapped at the boundary with ``raise ... from``."""

from __future__ import annotations


class SimBridgeError(Exception):
    """Base class of every error raised by ``sim_bridge``."""


class ScenarioError(SimBridgeError):
    """A scenario cannot be generated (bad parameters, netconvert failed, corrupt cache)."""


class NetMapError(SimBridgeError):
    """A SUMO network cannot be turned into an IntersectionMap."""


class SessionError(SimBridgeError):
    """The SUMO session cannot start, or is used in the wrong state (not started, closed)."""
