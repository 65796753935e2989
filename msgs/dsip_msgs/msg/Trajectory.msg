# A planned trajectory for one vehicle: points[k] is the target at start_time + k * time_step.
uint8 SOURCE_DIFFUSION=0           # guided diffusion sample, verified conflict-free
uint8 SOURCE_FALLBACK=1            # safe-by-construction fallback (e.g. yield / brake along path)
uint8 SOURCE_SIGNAL=2              # produced by a non-planner controller

string vehicle_id
uint64 plan_id                     # the plan this trajectory belongs to
uint8 source
builtin_interfaces/Time start_time     # simulation time of points[0]
builtin_interfaces/Duration time_step  # time between consecutive points
TrajectoryPoint[] points
builtin_interfaces/Time valid_until    # do not execute after this simulation time
