# One planning query's report, published with every plan.
std_msgs/Header header
uint64 plan_id
uint64 step
float64 query_latency_ms           # wall-clock time of the whole query, ms
uint32 vehicles_active
uint32 vehicles_planned
uint32 vehicles_excluded           # invalid states (NaN, unknown lane, off map)
uint32 conflicts_found
uint32 conflicts_resolved
uint32 cbs_nodes_expanded
uint32 fallbacks                   # fallback trajectories in this plan
uint64 fallbacks_total             # since the planner started
bool budget_exceeded               # the CBS search hit its time budget this query
string[] excluded_ids
string[] fallback_ids
