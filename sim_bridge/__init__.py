"""SUMO side of dsip-ros: scenarios, the libsumo session, metrics (pure core) and the bridge node."""
