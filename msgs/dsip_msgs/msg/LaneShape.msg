# One SUMO lane: its centerline polyline and attributes.
string lane_id
string edge_id
uint8 index                        # lane index within its edge, 0 = rightmost
float32 width_m                    # m
float32 speed_limit_mps            # m/s
geometry_msgs/Point[] centerline   # m, z = 0; in driving direction
string[] allowed_next_lanes        # lane ids this lane connects to
