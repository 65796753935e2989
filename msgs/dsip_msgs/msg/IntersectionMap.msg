# The road network as the planner sees it. Published once, transient-local.
std_msgs/Header header             # frame_id = "map"
string network_id                  # e.g. "layout4" plus the generator's cache key
LaneShape[] lanes
EdgeLanes[] edges
float64 min_x_m                    # map bounds, m
float64 min_y_m
float64 max_x_m
float64 max_y_m
geometry_msgs/Polygon conflict_area    # the junction polygon, m
