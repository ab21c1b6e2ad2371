# dualstage default scenario: every parameter of every node and of the offline simulator.
# One ROS 2 params file: each node reads the groups it needs; `simulate` reads all of them and
# refuses any key no config reads. Units in every comment; the reasoning follows each value.
# Regime kept from the paper: the fine stroke (eq. 19) is the binding constraint (most governor
# slowdowns fail eq. 19 first) and the coarse stage stays well under v_max,s (0.19 of it).
/**:
  ros__parameters:
    timing:
      ts_s: 0.025          # [s] coarse period Ts: the paper's value.
      nf: 25               # [-] fine ticks per coarse period: Tf = 1 ms, 1 kHz, the fastest
                           #     rate measured to be feasible for rclpy timers here.
      horizon_n: 40        # [coarse steps] MPC horizon N: the paper's value (1 s ahead).
    coarse:                # XY table, ball screw per axis (eq. 3, limits 5a-5b).
      x:
        inertia_kg: 30.0   # [kg] J_s as an equivalent mass: table + workpiece of a small
                           #     inspection XY stage.
        damping_nspm: 300.0  # [N s/m] b_s: lumped damping of the servo-driven axis (friction
                             #     plus the drive's velocity-loop damping), J_s/b_s = 0.1 s.
                             #     The paper's box terminal set leaves Prop. 1 a slack of only
                             #     about delta_vel (b_s/J_s) Ts^2/6 per step: with light
                             #     damping (20 N s/m) reachability, not the fine stroke,
                             #     binds; at 300 N s/m eq. 19 (the stroke) binds, as in the
                             #     paper. The inter-sample margin a_bound Ts^2/8 is 1.56 mm.
        gain_n_per_nm: 628.3185307179587  # [N/(N m)] L = 2 pi / lead, lead 10 mm.
        u_max_nm: 0.5      # [N m] u_max,s: 314 N of thrust, 10.5 m/s^2 on 30 kg: a modest
                           #     servo, so the coarse stage is slow next to the fine stage.
        stroke_m: 0.25     # [m] d_max,s: +-250 mm of travel, larger than every pattern.
        v_max_mps: 0.95    # [m/s] v_max,s: the paper's value.
      y:                   # same table in Y (the paper's axes are alike).
        inertia_kg: 30.0         # [kg] as x.
        damping_nspm: 300.0      # [N s/m] as x.
        gain_n_per_nm: 628.3185307179587  # [N/(N m)] as x.
        u_max_nm: 0.5            # [N m] as x.
        stroke_m: 0.25           # [m] as x.
        v_max_mps: 0.95          # [m/s] as x.
    fine:                  # beam steering on the workpiece (eq. 6); u_f is a position command.
      x:
        omega_radps: 628.3185307179587  # [rad/s] w_f = 2 pi 100 Hz: closed-loop bandwidth of
                                        #     a galvo scanner, 40x faster than 1/Ts.
        zeta: 0.7          # [-] zeta_f: a well-damped servo loop (4.6 % step overshoot).
        stroke_m: 0.01     # [m] d_max,f: +-10 mm field on the workpiece, a third of the 30 mm
                           #     cell width, so the stroke (not the coarse limits) binds.
        v_max_mps: 3.0     # [m/s] v_max,f: must exceed v_max,s; ref then moves at up to
                           #     v_max,f - v_max,s = 2.05 m/s.
        a_max_mps2: 100.0  # [m/s^2] a_max,f: 5x the coarse acceleration bound (20.0 m/s^2);
                           #     ref accelerates at up to 100 - 20.0 = 80.0 m/s^2.
      y:
        omega_radps: 628.3185307179587  # [rad/s] as x.
        zeta: 0.7                       # [-] as x.
        stroke_m: 0.01                  # [m] as x.
        v_max_mps: 3.0                  # [m/s] as x.
        a_max_mps2: 100.0               # [m/s^2] as x.
    governor:
      n_fir: 100           # [fine ticks] N_fir: 0.1 s half window, 4 Ts (see GovernorConfig: short
                           #     windows jerk ys_bar beyond Prop. 1's slack, long ones lag).
      delta_pos_m: 0.003   # [m] delta_pos of the terminal box (14): the paper's value.
      delta_vel_mps: 0.05  # [m/s] delta_vel of the terminal box (14): the paper's value.
      delta_vel_max_factor: 3.0  # [-] per-step box sizing (issue 13.2): a box's delta_vel
                                 #     may grow x1.5 per step up to 3 delta_vel when Prop. 1
                                 #     fails, and shrinks back (every size checked exactly).
                                 #     Table 1's delta_vel 0.025 row, grid: 2: 11.02 / 9.85 /
                                 #     11.02 / 10.75 / 11.43 s (Prop. 1 binds below 4 mm), 3:
                                 #     8.81 / 8.81 / 9.03 / 10.88 / 10.98 s (rises with
                                 #     delta_pos); the default cell and the 0.05 and 0.075 rows
                                 #     unchanged; 40 drawn sweep machines: 8.7 % less time in
                                 #     all, 1 of 18 slower (+2.4 %); 4: the same within 1 %.
                                 #     1: fixed box.
      slowdown_factor: 0.9 # [-] sigma_sd of Algorithm 1: the paper's value.
      max_slowdown_iters: 60      # [-] bound on slowdown evaluations per step: 0.9^60 = 0.2 %
                                  #     of full speed is the slowest scale tried.
      speed_search: lookahead     # [-] the largest scale whose own plan stays feasible for
                                  #     lookahead_steps (dualstage_governor.speed_plan; grid
                                  #     12.56 s, bisect 12.79 s); 'bisect': feasible for one
                                  #     step; 'paper': Algorithm 1 as printed.
      lookahead_steps: 4          # [coarse steps] look-ahead (or up to the next arrival);
                                  #     governor only, grid / random: 2: 12.48 / 22.93 s,
                                  #     4: 12.56 / 23.32 s, 6: 12.79 / 23.06 s, 16: 12.96 /
                                  #     23.94 s (4: the one the guarantee sweep ran).
      lookahead_rel_tol: 0.03     # [-] the look-ahead search stops within 3 % (0.1: grid
                                  #     12.69 s, random 23.02 s).
      scale_rel_tol: 0.3          # [-] bisect: stops within 30 % of the best scale: a finer
                                  #     search commits greedier speeds that cost more later.
      scale_growth: 2.0           # [-] the committed speed scale grows at most 2x per step.
                                  #     Ref at the last target, governor only, random.csv:
                                  #     (growth, tol) (1.4, 0.1) 25.50 s, (2, 0.1) 25.29 s,
                                  #     (2, 0.3) 23.82 s; grid.csv 12.52 / 12.42 / 12.39 s.
      cruise_cap_factor: 0.0      # [-] off (the default since issue 13): with the chord-form
                                  #     stroke rows and the look-ahead search no cruise cap is
                                  #     needed, and removing it made every pattern faster
                                  #     (closed loop, cap 1.0 -> off: grid 10.73 -> 8.99 s,
                                  #     random 20.64 -> 17.95, irregular 2.55 -> 2.13,
                                  #     dense_grid 9.17 -> 7.68, sparse_jumps 10.51 -> 8.61;
                                  #     every target reached, every limit held). factor > 0:
                                  #     ref speed per axis <= factor (d - delta_pos) / Ts
                                  #     (0.218 m/s at 1.0), the steady cruise of the old
                                  #     per-period rows; bisect needs it (12.79 s with it).
      plan_cruise_cap_factor: 1.0 # [-] before the run the governor plans the whole pattern
                                  #     with cruise_cap_factor and with this cap and runs the
                                  #     faster plan (dualstage_governor.pattern_plan): without
                                  #     the cap never slower than with it, by construction
                                  #     (an 8-point serpentine: 0.42 -> 0.31 s; the shipped
                                  #     patterns keep the no-cap plan). 0: one plan.
      align_arrivals: true        # [-] each move's final deceleration and arrival on a fine
                                  #     tick: with it 80/80 grid targets within 10 um at the
                                  #     arrival tick, without 54/80 (beam error up to 31 um).
      soft_stop_factor: 1.0       # [N_fir Tf] braking time of the preferred soft stopping
                                  #     tail (0.25 s); the full-deceleration tail is the backup.
      visit_order: given          # [-] given: the targets in file order; optimized: reordered
                                  #     (open path from the first target) to the shortest
                                  #     dual-stage move time (dualstage_governor.visit_order);
                                  #     random.csv: see bench/results.md (throughput).
      ref_accel_share: 0.45       # [-] ref accelerates at up to 0.45 (a_max,f - a_bound,s) =
                                  #     36 m/s^2: the fine stage's own acceleration under the
                                  #     1 ms command hold is about |a| (1 + zeta w Tf) +
                                  #     w^2 |y_f'| Tf / 2 (39 m/s^2 of ripple at 0.2 m/s).
                                  #     Exact one-step inverse, share 0.4 / 0.45 / 0.5 / 0.6:
                                  #     grid 12.94 / 12.79 / 12.72 / 12.73 s, plant a/a_max
                                  #     0.81 / 0.90 / 0.89 / 0.98, beam error at the ticks 0 on
                                  #     all; random.csv: the acceleration-safe command binds at
                                  #     each (beam error 1.5 / 1.7 / 5.1 / 23 um); at 0.5 and
                                  #     above most grid slowdowns no longer fail eq. 19 first.
      stall_steps: 400            # [coarse steps] 10 s at rest without resuming: STALLED.
      settle_steps: 0             # [coarse steps] FINISHED as soon as the horizon rests on the
                                  #     last target; simulate keeps sim.settle_time_s more.
    mpc:
      q1: 1.0e+6           # [1/m^2] Q1 on (ys_bar - y_s)^2: 1/(1 mm)^2 (Bryson's rule).
      q2: 1.0              # [s^2/m^2] q2 on v_s^2: 1/(1 m/s)^2, light damping of the plan.
      r: 4.0               # [1/(N m)^2] R on u_s^2: 1/u_max^2.
      solver: osqp         # [-] osqp (sparse ADMM, the default) or pqp (eq. 27-28).
      warm_start: true     # [-] start from the previous plan shifted by one step.
      feas_tol: 1.0e-5     # [-] tightening of every QP row for the solver, in units of each
                           #     row's limit; the applied plan meets the rows exactly.
      osqp_max_iter: 4000  # [-] ADMM iteration cap (a solve normally takes far fewer).
      osqp_eps_abs: 1.0e-6 # [-] OSQP absolute tolerance, normalised units.
      osqp_eps_rel: 1.0e-6 # [-] OSQP relative tolerance.
      osqp_polishing: false # [-] no polishing: the row check guards the plan; polishing
                            #     costs a second factorisation per step.
      pqp_max_iter: 2000   # [-] PQP iteration cap of update (28): about one Ts at N = 40.
      pqp_gap_tol: 1.0e-6  # [-] PQP duality-gap tolerance relative to max(1, |J|).
      pqp_check_every: 10  # [-] PQP iterations between two termination checks.
      pqp_cold_start: 1.0e-3      # [-] PQP cold-start dual, relative to max |h|.
      ref_timeout_s: 0.5   # [s] node: a step's horizon not there 0.5 s (wall) after its state
                           #     is lost: the shifted plan is applied (a step takes ~5 ms).
      pqp_floor: 1.0e-12   # [-] PQP floor of a warm-started dual (a zero never grows again).
    fine_pid:              # PID on y_f_bar = ref - y_s (eq. 1) plus the inverse of eq. 6.
      kp: 0.5              # [m/m] proportional gain: half the plant's DC gain, well inside
                           #     the 1 kHz loop's stability range; the feedforward does most.
      ki_per_s: 200.0      # [1/s] integral gain: a 5 ms time constant removes offsets and
                           #     model errors quickly (a model 20 % off: < 10 nm after 40 ms).
      kd_s: 1.0e-4         # [s] derivative gain: light extra damping of the correction.
      derivative_filter_s: 0.002  # [s] derivative filter time constant: 2 Tf, keeps the
                                  #     derivative's high-frequency gain at kd/tau = 0.05.
      antiwindup_per_s: 500.0     # [1/s] back-calculation gain: T_t = 2 ms < 1/ki.
      feedforward: true    # [-] model feedforward: the exact one-step inverse of the ZOH fine
                           #     plant onto the next tick's target (P and D on the model's
                           #     miss; the integral serves only the continuous form).
      command_limit_scale: 1.0    # [-] clamp at the largest command an admissible target
                                  #     needs (d + 2 zeta v/w + a/w^2 = 16.9 mm).
      ref_timeout_s: 0.5   # [s] node, lockstep: a period's refs not there 0.5 s (wall) after
                           #     its first state: the governor is gone, hold the last ref
                           #     (shorter than sim.lockstep_timeout_s, so the sim gets the
                           #     held commands before it declares the governor silent).
    sim:
      mode: lockstep       # [-] lockstep: deterministic, as fast as the machine allows.
      substeps: 4          # [-] exact ZOH substeps per tick: 0.25 ms samples of the fine
                           #     stage's motion (w_f Tf = 0.63 rad) for the peak checks.
      max_run_time_s: 120.0       # [s] simulated-time cap, 5x the expected run.
      settle_time_s: 0.05  # [s] simulated after FINISHED so the plots show the stop.
      target_tol_m: 1.0e-5 # [m] beam within 10 um of a target counts as reached: a fraction
                           #     of a typical inspection spot; the fine loop's transient at
                           #     the last deceleration jump is below it.
      lockstep_timeout_s: 2.0     # [s] lockstep: a tick's command missing this long (wall)
                                  #     means its node is gone: safe stop (README, What
                                  #     happens when). A tick normally takes < 5 ms.
      resend_after_s: 0.2  # [s] lockstep: the awaited state is published again after
                           #     0.2 s (a lost message is re-delivered, 10 tries before
                           #     the timeout).
      watchdog_s: 0.5      # [s] realtime: coarse_cmd or fine_cmd silent for 0.5 s (20 Ts,
                           #     counted from the first fine_cmd) means its node is gone:
                           #     safe stop. Shorter gaps are deadline misses: a coarse period
                           #     without its torque is followed by braking, so a torque is
                           #     never held longer than 2 Ts, whatever this value.
      governor_watchdog_s: 1.0    # [s] realtime: no coarse_ref for 1 s: the governor is gone.
                                  #     Shorter lags are covered (mpc: shifted plan at once).
      safe_stop_time_s: 1.0       # [s] a safe stop ends the run after at most 1 s
                                  #     simulated (braking from v_max,s takes 0.09 s).
      start_nodes: governor,mpc,fine,recorder  # [-] node names, in order: the
                           #     /dualstage/state subscribers the sim waits for before
                           #     tick 0 (any other subscriber, e.g. a plotting tool,
                           #     never counts)
      start_subscribers: 3 # [-] how many of start_nodes (the first): 3 = governor, mpc and
                           #     fine; bringup passes 4 to wait for the recorder too.
      start_timeout_s: 60.0       # [s] no start after 60 s (a node missing or dead before the
                                  #     start): the run ends unstarted, exit 6.
      deadline_s: 0.0      # [s] realtime: command lateness counted as a miss; 0 = one
                           #     period of that command (Tf fine, Ts coarse).
      preflight: true      # [-] the sim node runs the pattern offline first (the same cores,
                           #     a lockstep run reproduces it; grid: 2 s wall) and refuses
                           #     it before tick 0, naming each missed target's row, if the
                           #     predicted run misses a target or breaks a limit.
      clock_period_ticks: 1  # [-] /clock every tick (1/Tf); a larger value saves each
                             #     use_sim_time node one message per tick (bringup
                             #     --clock-period-ticks).
