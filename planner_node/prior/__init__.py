"""The single-agent trajectory diffusion prior (issue 4): data, representation, denoiser, checkpoints.

Layout of the package (pure: no rclpy):

- ``paths``: reference polylines (``reference_path(imap, lane_chain)``, lane chains for a route,
  arc-length resampling, synthetic intersection geometry used until/besides SUMO nets).
- ``data``: seeded, vectorised generation of kinematically feasible training trajectories.
- ``representation``: the vehicle start frame, per-waypoint normalisation, the conditioning vector.
- ``model``: ``MlpDenoiser`` (epsilon prediction, SiLU MLP on the flattened trajectory).
- ``checkpoint``: ``save_prior`` / ``load_prior`` / ``load_default_prior`` with versioned configs.
- ``train``: the DDPM training loop behind ``dsip train``.

``load_default_prior()`` returns a :class:`~planner_node.prior.checkpoint.Prior` (model + normaliser +
schedule config) loaded from ``planner_node/models/prior.pt``.
"""

from planner_node.prior.checkpoint import (
    CheckpointError,
    Prior,
    default_checkpoint_path,
    load_default_prior,
    load_prior,
    save_prior,
)

__all__ = [
    "CheckpointError",
    "Prior",
    "default_checkpoint_path",
    "load_default_prior",
    "load_prior",
    "save_prior",
]
