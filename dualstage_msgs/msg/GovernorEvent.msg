# Something the governor did or saw (topic /dualstage/events, published on event).

uint8 KIND_SLOWDOWN=0           # a step was committed with a reduced speed scale
uint8 KIND_FALLBACK=1           # the governor follows its verified stopping tail
uint8 KIND_TARGET_REACHED=2     # the reference arrived at target target_index
uint8 KIND_FINISHED=3           # the reference visited every target and rests: plan done
uint8 KIND_STALLED=4            # could not resume within the step budget: the run stops
uint8 KIND_HALTED=5             # the governor stopped committing: the state reports a fault
uint8 KIND_ABORTED=6            # published by the sim: the run ended after a safe stop (cause)

std_msgs/Header header          # stamp: sim time of coarse step `step`
string run_id                   # the run it belongs to (dualstage_common.run_scope); others ignored
uint64 step                     # coarse step k at which it was decided
uint8 kind                      # one of KIND_*
int32 target_index              # target concerned, 0-based row of the pattern (-1: none)
float64 speed_scale             # speed/acceleration scale of the committed profile (1 = nominal)
string cause                    # human-readable reason (which condition failed, where)
