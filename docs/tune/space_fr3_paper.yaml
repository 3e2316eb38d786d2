# petc tune --space: a decade either side of the paper's FR3 gains (presets/fr3_paper_h1.yaml),
# h from the robot's 1 ms loop up to 10 ms. The fields not named keep their default range.
trigger.alpha: [0.003, 0.3]
trigger.beta0: [0.0024, 0.24]
trigger.h: [0.001, 0.01]
controller.K: [0.3, 3]          # a scale of the preset's per-joint K
controller.rho: [0.45, 45]
controller.omega: [0.5, 50]
controller.gamma1: [0.1, 10]
controller.gamma2: [0.04, 0.7]
