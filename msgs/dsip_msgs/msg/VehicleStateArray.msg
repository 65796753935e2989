# All active vehicles after one simulation step, published by the SUMO bridge.
std_msgs/Header header    # stamp = simulation time after the step; frame_id = "map"
uint64 step               # simulation step index (0 = first step), one step = step_length_s
float64 step_length_s     # s
VehicleState[] vehicles
