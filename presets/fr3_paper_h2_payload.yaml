# Paper case B (docs/paper-map.md §6B): the paper's Franka Research 3 experiment, here in simulation
# (Results, Experimental Studies; Tables tab:petc_monitoring_period and
# tab:petc_trackingError, row h = 2 ms, 1 kg payload).
# Controller, trigger, limits, the 1 kHz loop and the initial state are the
# paper's, exactly. Values marked "not in the paper: our choice" are ours.
name: fr3_paper_h2_payload
description: "Paper case B: FR3, minimum-jerk reference, PETC h = 2 ms, 1 kg payload"

plant:
  model: fr3
  damping: null                # the model's own joint damping
  armature: null               # the model's own rotor inertia
  payload_kg: 1.0              # [kg] at the flange, unknown to the controller
  gravity_compensation: true   # the real FR3 adds G(q) of the arm (without payload) to the command
  integrator: implicitfast

controller:
  K: [340, 324, 128, 224, 196, 64, 64]   # [1/s]
  rho: 4.5         # [N m]
  omega: 5.0       # [rad/s]
  gamma1: 1.0      # [1/s]
  gamma2: 0.4
  T: 4.0           # [s]

trigger:
  mode: petc
  h: 0.002         # [s]
  alpha: 0.03
  beta0: 0.0241    # [N m/s]

limits:
  q_lo: [-2.094, -1.5708, -2.094, -2.86, -2.094, 0.5236, -2.094]   # [rad]
  q_hi: [2.094, 1.5708, 2.094, 0.0, 2.094, 3.14, 2.094]            # [rad]
  dq_lo: [-0.6, -0.6, -0.6, -0.6, -0.6, -0.6, -0.6]                # [rad/s]
  dq_hi: [0.6, 0.6, 0.6, 0.6, 0.6, 0.6, 0.6]                       # [rad/s]
  u_lo: [-6, -6, -6, -6, -6, -6, -6]                               # [N m] on top of the gravity compensation
  u_hi: [6, 6, 6, 6, 6, 6, 6]
  eta: null        # not in the paper: 1.1 x its lower bound max_i (dq_hi-dq_lo)/(q_hi-q_lo)

disturbance:
  d: [0, 0, 0, 0, 0, 0, 0]   # the experiment has none beyond the real robot's own

reference:
  # A minimum-jerk joint trajectory (the paper's); its waypoints and
  # durations are not in the paper: our choice. Out from Franka's "ready"
  # pose and back; q_r keeps >= 0.50 rad from the limits, |dq_r| <= 0.22
  # rad/s, and q(0) = q_r(0) + 30 deg keeps >= 0.78 rad (tests/engine/test_trajectories.py).
  kind: minjerk
  waypoints:
    - [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785]
    - [0.6, -0.385, -0.4, -1.756, 0.5, 1.171, 1.385]
    - [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785]
  durations: [6.0, 6.0]      # [s]

initial:
  offset: 0.5235987755982988   # [rad] 30 deg on every joint, the paper's
  dq: null                     # q'(0) = 0, the paper's

simulation:
  dt: 0.001        # [s] the robot's 1 kHz loop
  duration: 12.0   # [s] not in the paper: our choice
  seed: 0
  noise: {q_std: 0.0, dq_std: 0.0}   # the real robot's sensor noise is not modelled here

paper:
  source: "Tables tab:petc_monitoring_period and tab:petc_trackingError (h = 2 ms, 1 kg payload)"
  transmission_pct: 45.74
  iet_mean_s: 0.0022
  iet_min_s: 0.002
  iet_max_s: 0.11
  rmse_q_deg: [0.094, 0.150, 0.109, 0.115, 0.120, 0.084, 0.097]
  rmse_dq_deg_s: [4.854, 2.808, 2.887, 3.360, 4.534, 1.883, 2.111]
