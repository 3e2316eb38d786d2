# petc tune --space: a decade either side of the paper's iiwa gains (presets/iiwa14_paper.yaml),
# h from the paper's 0.2 ms down to dt and up to 2 ms. The fields not named keep their default range.
trigger.alpha: [0.0003, 0.03]
trigger.beta0: [0.0024, 0.24]
trigger.h: [0.0001, 0.002]
controller.K: [0.3, 3]          # a scale of the preset's per-joint K
controller.rho: [1.25, 125]
controller.omega: [2.5, 250]
controller.gamma1: [0.1, 10]
controller.gamma2: [0.04, 0.7]
