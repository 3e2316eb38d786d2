# The project's robot facts: the one source that server.engine.robots turns into the committed
# MJCF models (server/engine/models/*.xml); tests/engine/test_robots.py checks that the committed
# files are what the generator writes from these numbers, and the models against them.
#
# Plain numeric robot facts (no XML copied). Units: m, kg, kg*m^2, rad, rad/s, Nm.
# Quaternions are (w x y z), un-normalised exactly as written in the source (normalise before use).
# Kinematic convention (MuJoCo MJCF): each link's joint sits at the link-body origin; joint_axis is in the
# link's own frame; parent_pos/parent_quat place the link frame in its parent's frame.
# com = inertial pos in link frame; diaginertia is about the COM in the principal frame rotated by
# inertial_quat (identity if [1,0,0,0]).
iiwa14:
  source:
    kinematics_inertia: "google-deepmind/mujoco_menagerie kuka_iiwa_14/iiwa14.xml (commit c71a0fa7ee4ebd1c7bc957418eb0f82c7bc1e035; an older version 28ffb48b lacks the inertial quats on link2/4/6 and has fewer contact excludes)"
    limits: "KUKA 'LBR iiwa 7 R800, LBR iiwa 14 R820 Specification' sec. 4.3.2 axis data, as transcribed in RobotLocomotion/drake manipulation/models/iiwa_description/README.md and drake manipulation/kuka_iiwa/iiwa_constants.cc"
  base_body:
    name: base
    mass: 5.0
    com: [-0.1, 0.0, 0.07]
    diaginertia: [0.05, 0.06, 0.03]
  links:
    - {name: link1, parent: base,  parent_pos: [0, 0, 0.1575],  parent_quat: [1, 0, 0, 0], joint: joint1, joint_axis: [0, 0, 1], joint_range: [-2.96706, 2.96706], mass: 5.76, com: [0, -0.03, 0.12],        inertial_quat: [1, 0, 0, 0], diaginertia: [0.0333, 0.033, 0.0123]}
    - {name: link2, parent: link1, parent_pos: [0, 0, 0.2025],  parent_quat: [0, 0, 1, 1], joint: joint2, joint_axis: [0, 0, 1], joint_range: [-2.0944, 2.0944],   mass: 6.35, com: [0.0003, 0.059, 0.042], inertial_quat: [0, 0, 1, 1], diaginertia: [0.0305, 0.0304, 0.011]}
    - {name: link3, parent: link2, parent_pos: [0, 0.2045, 0],  parent_quat: [0, 0, 1, 1], joint: joint3, joint_axis: [0, 0, 1], joint_range: [-2.96706, 2.96706], mass: 3.5,  com: [0, 0.03, 0.13],        inertial_quat: [1, 0, 0, 0], diaginertia: [0.025, 0.0238, 0.0076]}
    - {name: link4, parent: link3, parent_pos: [0, 0, 0.2155],  parent_quat: [1, 1, 0, 0], joint: joint4, joint_axis: [0, 0, 1], joint_range: [-2.0944, 2.0944],   mass: 3.5,  com: [0, 0.067, 0.034],      inertial_quat: [1, 1, 0, 0], diaginertia: [0.017, 0.0164, 0.006]}
    - {name: link5, parent: link4, parent_pos: [0, 0.1845, 0],  parent_quat: [0, 0, 1, 1], joint: joint5, joint_axis: [0, 0, 1], joint_range: [-2.96706, 2.96706], mass: 3.5,  com: [0.0001, 0.021, 0.076], inertial_quat: [1, 0, 0, 0], diaginertia: [0.01, 0.0087, 0.00449]}
    - {name: link6, parent: link5, parent_pos: [0, 0, 0.2155],  parent_quat: [1, 1, 0, 0], joint: joint6, joint_axis: [0, 0, 1], joint_range: [-2.0944, 2.0944],   mass: 1.8,  com: [0, 0.0006, 0.0004],    inertial_quat: [1, 1, 0, 0], diaginertia: [0.0049, 0.0047, 0.0036]}
    - {name: link7, parent: link6, parent_pos: [0, 0.081, 0],   parent_quat: [0, 0, 1, 1], joint: joint7, joint_axis: [0, 0, 1], joint_range: [-3.05433, 3.05433], mass: 1.2,  com: [0, 0, 0.02],           inertial_quat: [1, 0, 0, 0], diaginertia: [0.001, 0.001, 0.001]}
  attachment_site: {link: link7, pos: [0, 0, 0.045]}
  joint_damping: [0, 0, 0, 0, 0, 0, 0]        # not specified in menagerie model
  joint_armature: [0, 0, 0, 0, 0, 0, 0]       # not specified
  joint_frictionloss: [0, 0, 0, 0, 0, 0, 0]   # not specified
  menagerie_actuators: "position-servo 'general' actuators gainprm 2000, biasprm [0,-2000,-200] (NOT torque); replace by motor actuators"
  home_qpos: [0, 0.785398, 0, -1.5708, 0, 0, 0]
  torque_limit: [320, 320, 176, 176, 110, 40, 40]            # Nm
  velocity_limit_deg_s: [85, 85, 100, 75, 130, 135, 135]
  velocity_limit: [1.483529, 1.483529, 1.745329, 1.308996, 2.268928, 2.356194, 2.356194]   # rad/s
  total_moving_mass: 25.61

fr3:
  source:
    kinematics_inertia: "google-deepmind/mujoco_menagerie franka_fr3/fr3.xml (commit 7618485a6b874a1526bf0619f56fd6a45e5efe01, CHANGELOG up to 2025-07-02; damping/armature/friction 'identified in torque control' 2025-04-25)"
    limits: "frankaemika/docs source/control-parameters-joint-fr3.csv ('Limits for Franka Research 3'); menagerie actuatorfrcrange agrees (87/12 Nm)"
    note_other_version: "another version (commit 0059d4335f81) has wider joint ranges: [-2.9007,2.9007],[-1.8361,1.8361],[-2.9007,2.9007],[-3.0770,-0.1169],[-2.8763,2.8763],[0.4398,4.6216],[-3.0508,3.0508]; ordering of the two versions not determined here; the ranges below equal Franka's published FR3 q_min/q_max"
  base_body: {name: fr3_link0, parent_pos: [0, 0, 0], note: "fixed; no explicit inertial (irrelevant for fixed base)"}
  links:
    - {name: fr3_link1, parent: fr3_link0, parent_pos: [0, 0, 0.333],        parent_quat: [1, 0, 0, 0],  joint: fr3_joint1, joint_axis: [0, 0, 1], joint_range: [-2.7437, 2.7437], mass: 2.92747,  com: [4.128e-07, -0.0181251, -0.0386036],     inertial_quat: [0.998098, -0.0605364, 0.00380499, 0.0110109], diaginertia: [0.0239286, 0.0227246, 0.00610634]}
    - {name: fr3_link2, parent: fr3_link1, parent_pos: [0, 0, 0],            parent_quat: [1, -1, 0, 0], joint: fr3_joint2, joint_axis: [0, 0, 1], joint_range: [-1.7837, 1.7837], mass: 2.93554,  com: [0.00318289, -0.0743222, 0.00881461],    inertial_quat: [0.502599, 0.584437, -0.465998, 0.434366],    diaginertia: [0.0629567, 0.0411924, 0.0246371]}
    - {name: fr3_link3, parent: fr3_link2, parent_pos: [0, -0.316, 0],       parent_quat: [1, 1, 0, 0],  joint: fr3_joint3, joint_axis: [0, 0, 1], joint_range: [-2.9007, 2.9007], mass: 2.2449,   com: [0.0407016, -0.00482006, -0.0289731],    inertial_quat: [0.921025, -0.244161, 0.155272, 0.260745],    diaginertia: [0.0267409, 0.0189869, 0.0171587]}
    - {name: fr3_link4, parent: fr3_link3, parent_pos: [0.0825, 0, 0],       parent_quat: [1, 1, 0, 0],  joint: fr3_joint4, joint_axis: [0, 0, 1], joint_range: [-3.0421, -0.1518], mass: 2.6156,  com: [-0.0459101, 0.0630493, -0.00851879],    inertial_quat: [0.438018, 0.803311, 0.00937812, 0.403414],   diaginertia: [0.05139, 0.0372717, 0.0160047]}
    - {name: fr3_link5, parent: fr3_link4, parent_pos: [-0.0825, 0.384, 0],  parent_quat: [1, -1, 0, 0], joint: fr3_joint5, joint_axis: [0, 0, 1], joint_range: [-2.8065, 2.8065], mass: 2.32712,  com: [-0.00160396, 0.0292536, -0.0972966],    inertial_quat: [0.919031, 0.125604, 0.0751531, -0.366003],   diaginertia: [0.0579335, 0.0449144, 0.0130634]}
    - {name: fr3_link6, parent: fr3_link5, parent_pos: [0, 0, 0],            parent_quat: [1, 1, 0, 0],  joint: fr3_joint6, joint_axis: [0, 0, 1], joint_range: [0.5445, 4.5169],  mass: 1.81704,  com: [0.0597131, -0.0410295, -0.0101693],     inertial_quat: [0.621301, 0.552665, 0.510011, 0.220081],     diaginertia: [0.0175039, 0.0161123, 0.00193529]}
    - {name: fr3_link7, parent: fr3_link6, parent_pos: [0.088, 0, 0],        parent_quat: [1, 1, 0, 0],  joint: fr3_joint7, joint_axis: [0, 0, 1], joint_range: [-3.0159, 3.0159], mass: 0.627143, com: [0.00452258, 0.00862619, -0.0161633],    inertial_quat: [0.727579, 0.0978688, -0.24906, 0.63168],     diaginertia: [0.000223836, 0.000223642, 5.64132e-07]}
  attachment_site: {link: fr3_link7, pos: [0, 0, 0.107]}
  joint_damping:      [0.21, 0.21, 0.21, 0.21, 0.21, 0.21, 0.21]
  joint_armature:     [0.195, 0.195, 0.195, 0.195, 0.074, 0.074, 0.074]
  joint_frictionloss: [1.137, 1.137, 1.137, 1.137, 0.763, 0.44, 0.248]
  menagerie_actuators: "position actuators kp 4500/4500/3500/3500/2000/2000/2000, kv = kp/10 (NOT torque); joint actuatorfrcrange +-87/+-12"
  home_qpos: [0, 0, 0, -1.57079, 0, 1.57079, -0.7853]
  torque_limit: [87, 87, 87, 87, 12, 12, 12]                 # Nm (tau_j_max)
  torque_rate_limit: [1000, 1000, 1000, 1000, 1000, 1000, 1000]   # Nm/s
  velocity_limit: [2.62, 2.62, 2.62, 2.62, 5.26, 4.18, 5.26]      # rad/s (dq_max)
  acceleration_limit: [10, 10, 10, 10, 10, 10, 10]               # rad/s^2
  jerk_limit: [5000, 5000, 5000, 5000, 5000, 5000, 5000]          # rad/s^3
  conservative_rectangular_limits: {q_min: [-2.3093, -1.5133, -2.4937, -2.7478, -2.4800, 0.8521, -2.6895], q_max: [2.3093, 1.5133, 2.4937, -0.4461, 2.4800, 4.2094, 2.6895], dq_max: [2, 1, 1.5, 1.25, 3, 1.5, 3]}
  total_moving_mass: 15.494813

# A second published parameter set for the same iiwa 14: the one in the paper's
# first author's public ROS 2 package (the classic iiwa_stack numbers), which
# the paper's own simulation most likely used. Same kinematics, link frames and
# COM positions as iiwa14 above; other masses and inertias (principal axes
# aligned with the link frame: inertial_quat identity) and viscous damping.
iiwa14_authors:
  source: "Shravista/torque_controllers example_robots/iiwa_description/urdf/iiwa14.urdf (generated from iiwa14.urdf.xacro)"
  kinematics: "as iiwa14 above (link frames verified equal: URDF rpy origins = MJCF quats)"
  base_body: {name: base, mass: 5.0, com: [-0.1, 0.0, 0.07], diaginertia: [0.05, 0.06, 0.03]}
  links:
    - {name: link1, mass: 4.0, com: [0, -0.03, 0.12],        diaginertia: [0.1, 0.09, 0.02]}
    - {name: link2, mass: 4.0, com: [0.0003, 0.059, 0.042],  diaginertia: [0.05, 0.018, 0.044]}
    - {name: link3, mass: 3.0, com: [0, 0.03, 0.13],         diaginertia: [0.08, 0.075, 0.01]}
    - {name: link4, mass: 2.7, com: [0, 0.067, 0.034],       diaginertia: [0.03, 0.01, 0.029]}
    - {name: link5, mass: 1.7, com: [0.0001, 0.021, 0.076],  diaginertia: [0.02, 0.018, 0.005]}
    - {name: link6, mass: 1.8, com: [0, 0.0006, 0.0004],     diaginertia: [0.005, 0.0036, 0.0047]}
    - {name: link7, mass: 0.3, com: [0, 0, 0.02],            diaginertia: [0.001, 0.001, 0.001]}
  joint_damping: [0.5, 0.5, 0.5, 0.5, 0.5, 0.5, 0.5]       # N m s/rad, <dynamics damping="0.5"/>
  joint_armature: [0, 0, 0, 0, 0, 0, 0]                    # not given
  torque_limit: [320, 320, 176, 176, 110, 40, 40]
  velocity_limit: [1.483529864195, 1.483529864195, 1.745329251994, 1.308996938996, 2.268928027593, 2.356194490192, 2.356194490192]
  ee_frame: {link: link7, pos: [0, 0, 0.045]}
