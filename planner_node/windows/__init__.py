"""Space-time windows on the conflict zones: the zones of a map (``zones``), the bookings
(``booking``, with the analytic profiles of ``profiles``), and the bookings as the sampler's
conditioning and the walk's order (``conditioning``, ``approaches``)."""
