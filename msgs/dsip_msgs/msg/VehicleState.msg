# The state of one vehicle at one simulation step.
# Frame: the SUMO network frame (x east, y north, metres), as in the map message.
# Heading follows ROS REP 103: radians counter-clockwise from +x (east), in (-pi, pi].
# (SUMO reports degrees clockwise from north; dsip_ros.geometry converts, in one place.)

string id                 # SUMO vehicle id
float64 x_m               # SUMO vehicle position = front-bumper centre, m
float64 y_m               # m
float64 heading_rad       # rad, CCW from +x
float64 speed_mps         # m/s, >= 0
float64 accel_mps2        # m/s^2, longitudinal, negative when braking
string lane_id            # current SUMO lane id (may be an internal junction lane ":...")
int32 route_index         # index of the current edge in route_edges
string[] route_edges      # the vehicle's whole SUMO route, first to last edge
float32 length_m          # m
float32 width_m           # m
