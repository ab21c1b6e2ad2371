# Fine-rate reference of the beam, one sample per fine period Tf (topic /dualstage/ref).
# Index order of every [2] array: (x, y). Units SI (REP-103).

std_msgs/Header header          # stamp: sim time of this sample, t = step * Tf
string run_id                   # the run it belongs to (dualstage_common.run_scope); others ignored
uint64 step                     # fine tick index i
uint64 coarse_step              # coarse step k of the period [k Ts, (k+1) Ts] holding tick i

float64[2] position_m           # ref(i) [m]
float64[2] velocity_mps         # d ref / dt at tick i [m/s]
float64[2] acceleration_mps2    # d2 ref / dt2 at tick i [m/s^2]

float64[2] ref_max_m            # max of ref over the current coarse period (eq. 18) [m]
float64[2] ref_min_m            # min of ref over the current coarse period (eq. 18) [m]
