# Parameters of the APC controller (apc_controller.controller.ControllerConfig), ROS 2 params
# format. Flat names are the ROS parameter names (nested groups here become dotted names:
# trajectory.period, apc.method); ControllerConfig.from_params() rejects unknown names.
# Defaults are the paper's (one-legged robot, Table 1 and the simulation section).
apc_controller:
  ros__parameters:
    joints: [ankle_roll, ankle_pitch, knee, hip_pitch, hip_roll]   # order of every vector
    kp: [50.0, 50.0, 50.0, 50.0, 50.0]          # [1/s^2] K_P of Eq. 4 per joint, > 0
    kd: [20.0, 20.0, 20.0, 20.0, 20.0]          # [1/s] K_D of Eq. 4 per joint, >= 0
    effort_limits: [2.0, 2.0, 2.0, 2.0, 2.0]    # [N*m] |tau| limit per joint, > 0
    # [m] vertices x0, y0, x1, y1, ... counter-clockwise in the sole frame (convex):
    # the paper's x in [-0.05, 0.10], y in [-0.05, 0.05]
    support_polygon: [-0.05, -0.05, 0.10, -0.05, 0.10, 0.05, -0.05, 0.05]
    support_margin: 0.0         # [m] the polygon is shrunk by this before use, >= 0
    mode: apc                   # apc = ID + PD + ZMP-plane projection (paper); id = ID + PD
    zmp_source: foot_wrench     # measured ZMP from: foot_wrench | ankle_sensor (the sim
                                # then needs publish_ankle_wrench: true; apc_bringup sets it)
    min_normal_force: 1.0       # [N] below this normal force there is no ZMP, > 0
    urdf_path: ""               # robot description; "" = the package's urdf/apc_leg.urdf
    foot_link: foot             # link on the ground (the URDF root); its frame is `sole`
    ankle_sensor_joint: ankle_roll   # the F/T sensor sits at this joint's child frame
    apc:
      # orthogonal: the paper's projection onto the ZMP-plane(s) (Eq. 18-21)
      # scaled: Kondak's other method, a_applied = s * a_desired with s the largest scale in
      #   [0, 1] whose model ZMP is in the polygon (falls back to orthogonal if none)
      # inertia_weighted: the projection in the metric D(q) (least torque change)
      # qp: polygon + torque limits + min normal force + friction pyramid in one QP (DAQP),
      #   solved only on steps where the PD acceleration violates one of them
      method: orthogonal
      qp_weight: identity       # qp: cost weight W of |a - a_desired|^2_W: identity | inertia (D(q))
      friction_coefficient: 0.8 # [-] qp: friction pyramid |fx|, |fy| <= mu fz (the sim's), > 0
      # Disturbance estimate: the foot-wrench prediction error of the last step, low-passed,
      # added to the ground reaction of the ZMP map, planes and QP.
      use_disturbance_estimate: false
      estimate_cutoff_hz: 20.0  # [Hz] first-order low-pass cutoff, > 0, <= 1000
      # which q_ddot of the last step the prediction uses: commanded (the model's, for the
      # torques sent) | measured ((v_k - v_{k-1}) / dt: the estimate is the external wrench)
      estimate_reference: commanded
    balance:
      # none: the paper (the projection alone) | mpc: once a push is measured, a receding-horizon
      #   plan of the whole leg (apc_controller/balance_mpc.py) takes over until the robot is back
      #   on its squat; planned inside the 1 kHz loop (30-80 ms per replan while a push is
      #   handled): run the sim in lockstep with it
      method: none
    trajectory:
      type: squat               # squat | hold
      theta0: 0.2               # [rad] squat: crouch at t = 0 (first pose)
      depth: 0.4                # [rad] squat: added crouch at the bottom
      period: 5.0               # [s] squat: one squat down and up (two in the paper's 10 s)
      squat_joints: [ankle_pitch, knee, hip_pitch]   # joints that follow ratio * theta(t)
      squat_ratios: [1.0, -2.0, 1.0]                 # [-] trunk stays upright
      # hold_pose: [0.0, 0.2, -0.4, 0.2, 0.0]   # [rad] hold: pose; unset = the squat's first
      # pose (left out here: ROS 2 parameter files cannot give an empty list a type)
