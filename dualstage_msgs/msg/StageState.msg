# Measured state of both stages at fine tick i (topic /dualstage/state, published by the plant).
uint8 FAULT_NONE=0              # normal operation
uint8 FAULT_COARSE_CMD=1        # safe stop: no coarse_cmd within the watchdog (mpc silent)
uint8 FAULT_FINE_CMD=2          # safe stop: no fine_cmd within the watchdog (fine silent)
uint8 FAULT_GOVERNOR=3          # safe stop: no coarse_ref within the watchdog (governor silent)

std_msgs/Header header          # stamp: sim time of the sample, t = step * Tf
string run_id                   # the run it belongs to (dualstage_common.run_scope); others ignored
uint64 step                     # fine tick index i

float64 coarse_pos_x_m          # coarse-stage position y_s, x axis [m]
float64 coarse_pos_y_m          # coarse-stage position y_s, y axis [m]
float64 coarse_vel_x_mps        # coarse-stage velocity, x axis [m/s]
float64 coarse_vel_y_mps        # coarse-stage velocity, y axis [m/s]
float64 fine_pos_x_m            # fine-stage position y_f relative to the coarse stage, x [m]
float64 fine_pos_y_m            # fine-stage position y_f relative to the coarse stage, y [m]
float64 fine_vel_x_mps          # fine-stage velocity, x axis [m/s]
float64 fine_vel_y_mps          # fine-stage velocity, y axis [m/s]
float64 beam_x_m                # beam position y_s + y_f, x axis [m]
float64 beam_y_m                # beam position y_s + y_f, y axis [m]

uint64 deadline_misses_fine     # realtime mode: fine ticks run without their fine command so far
uint64 deadline_misses_coarse   # realtime mode: coarse steps run without their torque so far

float64 applied_torque_x_nm     # coarse torque the plant held over the previous tick [(i-1) Tf, i Tf], x [N m]
float64 applied_torque_y_nm     # coarse torque held over the previous tick, y [N m]
float64 applied_fine_u_x_m      # fine input held over the previous tick, x [m]
float64 applied_fine_u_y_m      # fine input held over the previous tick, y [m]
uint8 fault                     # FAULT_*: from the tick the sim took over (safe stop) on
