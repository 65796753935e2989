"""The live view of a deployment (Foxglove over WebSocket) and snapshots of a bag's scene."""
