"""dsip-ros shared runtime: configuration, CLI, launcher, DDS profile, QoS and conversions."""

__version__ = "0.1.0"
