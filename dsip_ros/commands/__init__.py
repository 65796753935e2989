"""``dsip`` verbs: one module each, discovered by ``dsip_ros.cli``."""
