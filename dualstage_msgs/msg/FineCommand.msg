# Fine-stage input computed by the fine PID at fine tick i (topic /dualstage/fine_cmd).

std_msgs/Header header          # stamp: that of the StageState the command was computed from
string run_id                   # the run it belongs to (dualstage_common.run_scope); others ignored
uint64 step                     # fine tick index i

float64 u_x_m                   # fine-stage input (position command) held over [i Tf, (i+1) Tf), x [m]
float64 u_y_m                   # fine-stage input (position command) held over [i Tf, (i+1) Tf), y [m]
