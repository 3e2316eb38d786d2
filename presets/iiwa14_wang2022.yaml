# Paper case A with the comparison controller wang2022 (wang2022adaptive): re-implemented,
# structure reconstructed (docs/paper-map.md §8-9). Same plant, reference, disturbance,
# limits, base period and T as iiwa14_paper; only the controller differs.
name: iiwa14_wang2022
description: "Paper case A with wang2022 (re-implemented, structure reconstructed) on the same iiwa 14 and tricuspid"

plant:
  model: iiwa14_authors        # the authors' inertial set (robot_facts.yaml `iiwa14_authors`)
  damping: null                # the model's own joint damping
  armature: null               # the model's own rotor inertia
  payload_kg: 0.0
  gravity_compensation: null   # null = false for the iiwa: the law sees full gravity
  integrator: implicitfast

controller:
  K: [1600, 8000, 2200, 4000, 800, 1200, 128]   # [1/s]
  rho: 12.5        # [N m]
  omega: 25.0      # [rad/s]
  gamma1: 1.0      # [1/s]
  gamma2: 0.4
  T: 4.0           # [s]

trigger:
  mode: petc
  h: 0.0002        # [s] = 2 dt
  alpha: 0.0029
  beta0: 0.0241    # [N m/s]

limits:
  # q in +-2 pi/3 rad, q' in +-pi/3 rad/s, u in +-100 N m on every joint
  q_lo: [-2.0943951023931953, -2.0943951023931953, -2.0943951023931953, -2.0943951023931953, -2.0943951023931953, -2.0943951023931953, -2.0943951023931953]
  q_hi: [2.0943951023931953, 2.0943951023931953, 2.0943951023931953, 2.0943951023931953, 2.0943951023931953, 2.0943951023931953, 2.0943951023931953]
  dq_lo: [-1.0471975511965976, -1.0471975511965976, -1.0471975511965976, -1.0471975511965976, -1.0471975511965976, -1.0471975511965976, -1.0471975511965976]
  dq_hi: [1.0471975511965976, 1.0471975511965976, 1.0471975511965976, 1.0471975511965976, 1.0471975511965976, 1.0471975511965976, 1.0471975511965976]
  u_lo: [-100, -100, -100, -100, -100, -100, -100]
  u_hi: [100, 100, 100, 100, 100, 100, 100]
  eta: null        # not in the paper: 1.1 x its lower bound max_i (dq_hi-dq_lo)/(q_hi-q_lo)

disturbance:
  d: [0.02, 0.1, 0.1, 0.1, 0.02, 0.02, 0.002]   # [N m] constant

reference:
  # The paper gives no size, centre, period or plane of the tricuspid. Ours
  # (checked by tests/engine/test_trajectories.py): a vertical plane in front of the
  # arm, one lap in the 10 s run; q_r keeps >= 0.61 rad from +-2pi/3 (joint 4)
  # and |dq_r| <= 0.17 rad/s (16 % of pi/3); joint 7 stays at 0 (the flange
  # lies on its axis).
  kind: tricuspid
  center: [0.55, 0.0, 0.5]     # [m] not in the paper: our choice
  radius: 0.05                 # [m] not in the paper: our choice (cusps at 0.15 m)
  period: 10.0                 # [s] not in the paper: our choice
  plane: yz                    # not in the paper: our choice
  posture: [0.0, 0.7, 0.0, -1.2, 0.0, 1.2, 0.0]   # [rad] not in the paper: our choice

initial:
  offset: 0.05     # [rad] on every joint; not in the paper: our choice
  dq: null         # zeros

simulation:
  dt: 0.0001       # [s] the paper's simulation step
  duration: 10.0   # [s] not in the paper: our choice
  seed: 0
  noise: {q_std: 0.0, dq_std: 0.0}

baseline:
  # Every constant of controller/baselines/wang2022.py; each value's source (the paper's
  # comparison list, mapped as docs/paper-map.md §8-9 says, or our choice) is commented in its
  # default_params(). Torque limits, dt and T (= T_s) come from the sections above.
  kind: wang2022
  t0: 0.0
  h_mu: 2.0
  delta_T: 0.08
  c1: 2.0
  c2: 20.0
  beta1p: 1.0
  beta2p: 1.0
  gamma: 0.25
  beta: 0.25
  sigma_theta: 3.0
  sigma_a: 0.5
  eps1: 0.3
  eps1_bar: 0.45
  eps2: 0.001
  alpha: 0.25
  k_c: 2.0943951023931953
  delta_kc: 0.0
  a: 1e-05
  b: 0.0001
  reading_a_b: initial_estimates
  trigger: per_joint
  alpha_dot: filtered
  tau_f: 0.005

paper:
  source: "Tables tab:petc_iiwa14_comparison_steady_State_metrics and Tab:petc_comparison_petc_metrics (wang2022adaptive)"
  transmission_pct: 56.05
  iet_mean_s: 0.0002
  iet_min_s: 0.0001
  iet_max_s: 0.0524
  rmse_q_deg: [0.678, 59.002, 6.236, 7.97, 0.086, 1.108, 0.006]
  rmse_dq_deg_s: [2.1, 19.9, 2.1, 11.3, 11.7, 1.8, 26.0]
