"""A query's intake: which vehicles it plans and along what (``confirmation``, with the lane paths'
compiled geometry in ``paths``), when SUMO takes a vehicle over (``handover``), from where a
realtime plan starts (``lead``) and at what speed (``speeds``)."""
