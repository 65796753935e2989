# The roadside planner's output for one planning query (every 4 steps = 0.4 s).
std_msgs/Header header             # stamp = simulation time of the states the plan was made from
uint64 plan_id                     # increasing
uint64 step                        # simulation step of the states the plan was made from
# Ed25519 signature (64 bytes) of the planner over this message serialized with an empty signature,
# its plan_id and its stamp (dsip_ros/signing.py); empty: unsigned, which executors that verify reject
uint8[] signature
Trajectory[] trajectories
