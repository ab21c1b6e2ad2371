# Coarse-stage torque computed by the MPC at coarse step k (topic /dualstage/coarse_cmd).

uint8 STATUS_SOLVED=0           # QP solved to tolerance; first torque of the plan applied
uint8 STATUS_MAX_ITER=1         # iteration limit reached; safe action applied
uint8 STATUS_INFEASIBLE=2       # QP reported infeasible; safe action applied
uint8 STATUS_SAFE_ACTION=3      # shifted previous plan applied (no fresh solution used)
uint8 STATUS_ERROR=4            # solver error or non-finite data; safe action applied
uint8 STATUS_NO_REFERENCE=5     # this step's coarse_ref never came: previous plan shifted

std_msgs/Header header          # stamp: that of the StageState the command was computed from
string run_id                   # the run it belongs to (dualstage_common.run_scope); others ignored
uint64 step                     # coarse step k

float64 torque_x_nm             # motor torque applied over [k Ts, (k+1) Ts), x axis [N m]
float64 torque_y_nm             # motor torque applied over [k Ts, (k+1) Ts), y axis [N m]

uint8 status_x                  # one of STATUS_*, x axis
uint8 status_y                  # one of STATUS_*, y axis
uint32 iterations_x             # solver iterations, x axis
uint32 iterations_y             # solver iterations, y axis
float64 solve_time_s            # wall time of both solves [s]
