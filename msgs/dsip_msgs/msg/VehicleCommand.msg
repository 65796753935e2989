# One step's target for one vehicle, sent by its executor node to the bridge.
uint8 MODE_TRAJECTORY=0            # move to (x_m, y_m, heading_rad) with moveToXY
uint8 MODE_SUMO=1                  # fallback: hand control back to SUMO's car-following this step

string vehicle_id
uint64 step                        # the simulation step this command is for
uint8 mode
float64 x_m
float64 y_m
float64 heading_rad                # rad, CCW from +x
float64 speed_mps                  # m/s, from displacement between adjacent points
uint64 plan_id                     # source plan id (0 when mode is MODE_SUMO without a plan)
string reason                      # why a fallback was chosen ("" for MODE_TRAJECTORY)
