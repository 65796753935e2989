"""The roadside planner: one planning query in stages (pure core, no ROS) and its node.

``query.Planner`` runs the stages in order, one package each: ``intake`` (which vehicles, along
which paths, from where), ``windows`` (space-time windows booked on the conflict zones),
``sampling`` (the window-conditioned speed-profile prior and the trajectories drawn from it),
``coordination`` (CBS over the samples, conflict detection) and ``safety`` (the fallback walk and
the verification). ``report`` is what a query reports and a process sums; ``node`` the ROS node;
``closed_loop`` the same planner stepped with SUMO in one process.
"""
