"""Coordination of the samples: conflict detection on vehicle footprints (``conflicts``, compiled
in ``conflict_kernels``) and conflict-based search over the sampler (``cbs``)."""
