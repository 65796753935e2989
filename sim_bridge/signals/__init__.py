"""Signal controllers decided in Python each step: max-pressure and the learned ones.

``core`` is pure (movements, phases, the amber/all-red sequencer, observations from a
StateSnapshot, max-pressure); ``driver`` binds a controller to a scenario's signal links;
``learned`` holds the PyTorch controllers, their environment, training and checkpoints.
"""
