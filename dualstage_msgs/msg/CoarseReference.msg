# What the governor hands the coarse MPC at coarse step k (topic /dualstage/coarse_ref).
# Per axis: N = horizon_n values of ys_bar, N+1 values of ref_max/ref_min.
# Index order of every [2] array named *_m/_mps without an axis suffix: (x, y).

uint8 STATUS_NOMINAL=0          # committed on the nominal (full-speed) profile
uint8 STATUS_SLOWED=1           # committed after a slowdown (speed_scale < 1)
uint8 STATUS_FALLBACK=2         # committed on the verified safe stopping tail
uint8 STATUS_FINISHED=3         # the reference visited every target and rests
uint8 STATUS_STALLED=4          # could not resume within the step budget; the run stops

std_msgs/Header header          # stamp: sim time of coarse step k, t = k * Ts
string run_id                   # the run it belongs to (dualstage_common.run_scope); others ignored
uint64 step                     # coarse step k
uint32 horizon_n                # N

float64[] ys_bar_x_m            # coarse reference ys_bar(k+1 .. k+N), x axis (eq. 10) [m]
float64[] ys_bar_y_m            # coarse reference ys_bar(k+1 .. k+N), y axis [m]
float64[] ref_max_x_m           # ref_max(k+1 .. k+N+1), x axis (eq. 18) [m]
float64[] ref_min_x_m           # ref_min(k+1 .. k+N+1), x axis [m]
float64[] ref_max_y_m           # ref_max(k+1 .. k+N+1), y axis [m]
float64[] ref_min_y_m           # ref_min(k+1 .. k+N+1), y axis [m]
# Chord form of the stroke rows 25f-25i (issue 13.1; empty: the rows use ref_max/ref_min)
float64[] ref_x_m               # ref at the instants (k+1 .. k+N) Ts, x axis [m]
float64[] ref_y_m               # ref at the instants (k+1 .. k+N) Ts, y axis [m]
float64[] chord_dev_x_m         # w(k+1 .. k+N+1): largest |ref - its chord| per period, x [m]
float64[] chord_dev_y_m         # w(k+1 .. k+N+1), y axis [m]

float64[2] terminal_x           # x_bar_s(k+N), x axis: (position [m], velocity [m/s])
float64[2] terminal_y           # x_bar_s(k+N), y axis: (position [m], velocity [m/s])
float64[2] delta_pos_m          # terminal box half-width in position (x, y) [m]
float64[2] delta_vel_mps        # terminal box half-width in velocity (x, y) [m/s]
float64[2] stroke_bound_m       # tightened fine stroke d used in eq. 19 and 25f-25i (x, y) [m]

uint8 status                    # one of STATUS_*
float64 speed_scale             # speed/acceleration scale of the committed profile (1 = nominal)
bool finished                   # true once every target is reached and the reference is at rest
