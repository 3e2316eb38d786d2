# Teaching preset (not a paper case): the iiwa 14 holds a posture. It starts
# 0.1 rad off in every joint; watch e(t) reach the prescribed bound by T = 4 s
# and the trigger thin out once the arm is still.
name: iiwa14_hold
description: "Teaching preset: iiwa 14 holds a posture from a 0.1 rad offset, paper gains, 6 s"

plant:
  model: iiwa14_authors
  damping: null
  armature: null
  payload_kg: 0.0
  gravity_compensation: null   # false for the iiwa
  integrator: implicitfast

controller:                    # the paper's iiwa gains (docs/paper-map.md §6A)
  K: [1600, 8000, 2200, 4000, 800, 1200, 128]   # [1/s]
  rho: 12.5        # [N m]
  omega: 25.0      # [rad/s]
  gamma1: 1.0      # [1/s]
  gamma2: 0.4
  T: 4.0           # [s]

trigger:
  mode: petc
  h: 0.0002        # [s]
  alpha: 0.0029
  beta0: 0.0241    # [N m/s]

limits:                        # the paper's iiwa limits: +-2 pi/3 rad, +-pi/3 rad/s, +-100 N m
  q_lo: [-2.0943951023931953, -2.0943951023931953, -2.0943951023931953, -2.0943951023931953, -2.0943951023931953, -2.0943951023931953, -2.0943951023931953]
  q_hi: [2.0943951023931953, 2.0943951023931953, 2.0943951023931953, 2.0943951023931953, 2.0943951023931953, 2.0943951023931953, 2.0943951023931953]
  dq_lo: [-1.0471975511965976, -1.0471975511965976, -1.0471975511965976, -1.0471975511965976, -1.0471975511965976, -1.0471975511965976, -1.0471975511965976]
  dq_hi: [1.0471975511965976, 1.0471975511965976, 1.0471975511965976, 1.0471975511965976, 1.0471975511965976, 1.0471975511965976, 1.0471975511965976]
  u_lo: [-100, -100, -100, -100, -100, -100, -100]
  u_hi: [100, 100, 100, 100, 100, 100, 100]
  eta: null

disturbance:
  d: [0.02, 0.1, 0.1, 0.1, 0.02, 0.02, 0.002]   # [N m] the paper's

reference:
  kind: hold
  q: [0.0, 0.6, 0.0, -1.3, 0.0, 0.9, 0.0]   # [rad]

initial:
  offset: 0.1      # [rad] on every joint
  dq: null

simulation:
  dt: 0.0001       # [s]
  duration: 6.0    # [s]
  seed: 0
  noise: {q_std: 0.0, dq_std: 0.0}
