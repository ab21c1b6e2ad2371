# One target's arrival (topic /dualstage/arrivals, one message per target, on arrival):
# what a camera or a laser fires on (dualstage_sim.arrivals.TargetArrival).

std_msgs/Header header          # stamp: sim time of the planned arrival tick
string run_id                   # the run this message belongs to (dualstage_common.run_scope)
int32 target_index              # row of the pattern file (0-based)
int32 visit_index               # position in the visit order (0-based)
uint64 tick                     # planned arrival tick i: the committed ref rests on the target
float64 beam_error_x_m          # target - beam (y_s + y_f) at that tick, x [m]
float64 beam_error_y_m          # target - beam (y_s + y_f) at that tick, y [m]
bool reached                    # |beam error| <= sim.target_tol_m (Euclidean)
