# The roadside planner's output for one planning query (every 4 steps = 0.4 s).
std_msgs/Header header             # stamp = simulation time of the states the plan was made from
uint64 plan_id                     # increasing
uint64 step                        # simulation step of the states the plan was made from
Trajectory[] trajectories
