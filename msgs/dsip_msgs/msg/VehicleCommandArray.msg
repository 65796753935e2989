# Commands of several vehicles for one step (an executor host batches its nodes' commands).
std_msgs/Header header
uint64 step
string host_id                     # the executor host that sent this batch
VehicleCommand[] commands
