# Lanes of one SUMO edge, rightmost first.
string edge_id
string[] lane_ids
bool internal                      # true for junction-internal edges (ids starting with ':')
