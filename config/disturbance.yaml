# Parameters of the disturbance node (apc_disturbance, node name `disturbance`), ROS 2 params
# format: apc_disturbance --ros-args --params-file config/disturbance.yaml
# Defaults are the paper's: 2 N for 0.125 s, at point A (trunk) along +x at 2.5 s and 5.5 s, at
# point B (waist) along +y at 8.5 s. Forces in world axes [N], offsets in the link frame [m],
# times in sim time [s]; every window starts and ends on exact 1 ms steps.
disturbance:
  ros__parameters:
    # ~/push (std_srvs/Trigger) uses these; apc_push sets them atomically before calling it.
    push:
      link: trunk                 # any URDF link (point A = trunk, point B = waist)
      force: [2.0, 0.0, 0.0]      # [N] world axes
      offset: [0.0, 0.0, 0.0]     # [m] from the link origin, link axes
      duration: 0.125             # [s] > 0
      delay: 0.0                  # [s] >= 0; the push starts max(delay, one step) after now
    max_force: 10.0               # [N] largest accepted force norm (the sim's max_push_force: 50)
    time_step: 0.001              # [s] the simulator's dt
    urdf_path: ""                 # link names until /robot_description arrives; "" = package URDF
    sim_timeout: 1.0              # [s] of wall time without /clock = no simulator running
    # Timed pushes, sent to the simulator ahead of time (read-only). Same-link windows may not
    # overlap; different links superpose.
    schedule:
      names: [push_a1, push_a2, push_b]
      push_a1: {link: trunk, force: [2.0, 0.0, 0.0], offset: [0.0, 0.0, 0.0], start: 2.5, duration: 0.125}
      push_a2: {link: trunk, force: [2.0, 0.0, 0.0], offset: [0.0, 0.0, 0.0], start: 5.5, duration: 0.125}
      push_b: {link: waist, force: [0.0, 2.0, 0.0], offset: [0.0, 0.0, 0.0], start: 8.5, duration: 0.125}
