# Beyond the paper: the same squat with pushes of 5-6 N (0.125 s) at the trunk, backwards (-x)
# and sideways (+y, -y), strong enough to tip the foot under plain inverse dynamics (`id`).
# Compare with `apc_bringup config/strong_pushes.yaml --compare`. Units: m, s, N, rad, N*m.
sim:
  ros__parameters:
    urdf_path: ""
    joint_names: [ankle_roll, ankle_pitch, knee, hip_pitch, hip_roll]
    initial_positions: [0.0, 0.2, -0.4, 0.2, 0.0]   # [rad] the squat's first pose
    time_step: 0.001              # [s]
    fall_tilt_deg: 15.0           # [deg]
    max_push_force: 50.0          # [N]

apc_controller:
  ros__parameters:
    joints: [ankle_roll, ankle_pitch, knee, hip_pitch, hip_roll]
    kp: [50.0, 50.0, 50.0, 50.0, 50.0]          # [1/s^2]
    kd: [20.0, 20.0, 20.0, 20.0, 20.0]          # [1/s]
    effort_limits: [2.0, 2.0, 2.0, 2.0, 2.0]    # [N*m]
    support_polygon: [-0.05, -0.05, 0.10, -0.05, 0.10, 0.05, -0.05, 0.05]   # [m]
    support_margin: 0.0           # [m]
    mode: apc
    zmp_source: foot_wrench
    min_normal_force: 1.0         # [N]
    apc:
      method: orthogonal
    trajectory:
      type: squat
      theta0: 0.2                 # [rad]
      depth: 0.4                  # [rad]
      period: 5.0                 # [s]

disturbance:
  ros__parameters:
    schedule:
      names: [back, left, right]
      back: {link: trunk, force: [-6.0, 0.0, 0.0], offset: [0.0, 0.0, 0.0], start: 1.5, duration: 0.125}
      left: {link: trunk, force: [0.0, 5.0, 0.0], offset: [0.0, 0.0, 0.0], start: 4.0, duration: 0.125}
      right: {link: trunk, force: [0.0, -5.0, 0.0], offset: [0.0, 0.0, 0.0], start: 7.0, duration: 0.125}

bringup:
  ros__parameters:
    duration: 10.0                # [s] sim time
