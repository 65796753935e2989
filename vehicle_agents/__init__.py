"""Per-vehicle executors: trajectory execution (pure core) and the executor host process."""
