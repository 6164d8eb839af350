# The paper's experiment with the paper's motor: config/paper_squat.yaml (the same squat, gains,
# limits and the three 2 N pushes dist 1-3 at 2.5, 5.5 and 8.5 s) with each joint's torque behind
# a first-order lag of time constant 0.1 s. The paper only says "the response time of the motor
# (0.1 s)" and gives no model: reading that time as the time constant is our assumption (read as
# a 95 % settling time it would be T = 0.033 s; README "The paper's motor" has a range of T).
# Nothing else differs from paper_squat.yaml (a test checks it).
sim:
  ros__parameters:
    urdf_path: ""                 # "" = the package's urdf/apc_leg.urdf
    joint_names: [ankle_roll, ankle_pitch, knee, hip_pitch, hip_roll]
    initial_positions: [0.0, 0.2, -0.4, 0.2, 0.0]   # [rad] = the squat's first pose (at rest)
    time_step: 0.001              # [s] 1 kHz, as in the paper
    gravity: 9.81                 # [m/s^2]
    lateral_friction: 0.8         # [-]
    fall_tilt_deg: 15.0           # [deg]
    max_push_force: 50.0          # [N]
    actuator_time_constant: 0.1   # [s] the paper's "response time of the motor (0.1 s)"
    actuator_delay: 0.0           # [s] the paper gives none

apc_controller:
  ros__parameters:
    joints: [ankle_roll, ankle_pitch, knee, hip_pitch, hip_roll]
    kp: [50.0, 50.0, 50.0, 50.0, 50.0]          # [1/s^2] paper
    kd: [20.0, 20.0, 20.0, 20.0, 20.0]          # [1/s] paper
    effort_limits: [2.0, 2.0, 2.0, 2.0, 2.0]    # [N*m] paper: |tau| < 2 N*m
    support_polygon: [-0.05, -0.05, 0.10, -0.05, 0.10, 0.05, -0.05, 0.05]   # [m] paper Eq. 22
    support_margin: 0.0           # [m]
    mode: apc                     # apc | id
    zmp_source: foot_wrench       # foot_wrench | ankle_sensor
    min_normal_force: 1.0         # [N]
    apc:
      method: orthogonal          # the paper's Eq. 18-21
    trajectory:
      type: squat
      theta0: 0.2                 # [rad]
      depth: 0.4                  # [rad]
      period: 5.0                 # [s] two squats in 10 s

disturbance:
  ros__parameters:
    schedule:
      names: [dist1, dist2, dist3]
      dist1: {link: trunk, force: [2.0, 0.0, 0.0], offset: [0.0, 0.0, 0.0], start: 2.5, duration: 0.125}
      dist2: {link: trunk, force: [2.0, 0.0, 0.0], offset: [0.0, 0.0, 0.0], start: 5.5, duration: 0.125}
      dist3: {link: waist, force: [0.0, 2.0, 0.0], offset: [0.0, 0.0, 0.03], start: 8.5, duration: 0.125}

bringup:
  ros__parameters:
    duration: 10.0                # [s] sim time
