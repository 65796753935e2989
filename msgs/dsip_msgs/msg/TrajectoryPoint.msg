# One planned waypoint. heading/speed are optional: has_* tells whether they are set.
float64 x_m
float64 y_m
bool has_heading
float64 heading_rad                # rad, CCW from +x
bool has_speed
float64 speed_mps                  # m/s
