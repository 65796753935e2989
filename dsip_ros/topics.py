"""Topic names of a dsip-ros deployment, in one place."""

CLOCK = "/clock"
VEHICLE_STATES = "/dsip/vehicle_states"   # dsip_msgs/VehicleStateArray, one per simulation step
MAP = "/dsip/map"                         # dsip_msgs/IntersectionMap, transient-local
PLAN = "/dsip/plan"                       # dsip_msgs/Plan, every planning period
PLANNER_STATUS = "/dsip/planner_status"   # dsip_msgs/PlannerStatus, with every plan
COMMANDS = "/dsip/commands"               # dsip_msgs/VehicleCommandArray, per executor host per step
