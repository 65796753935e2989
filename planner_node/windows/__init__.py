"""Space-time windows on the conflict zones (booking, profiles)."""
