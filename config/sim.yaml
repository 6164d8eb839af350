# Parameters of the simulator core (sim_bridge.simulator.SimConfig), ROS 2 params format.
# Every name is a SimConfig field; SimConfig.from_params() rejects unknown names.
# Defaults are the paper's setting (one-legged robot, Table 1; 1 ms step).
sim:
  ros__parameters:
    urdf_path: ""                 # robot description; "" = the package's urdf/apc_leg.urdf
    joint_names: [ankle_roll, ankle_pitch, knee, hip_pitch, hip_roll]   # torque/state order
    initial_positions: [0.0, 0.2, -0.4, 0.2, 0.0]   # [rad] first pose of the squat, same order
    time_step: 0.001              # [s] physics step dt, in (0, 0.01]
    gravity: 9.81                 # [m/s^2] magnitude along -z, in [0, 100]
    lateral_friction: 0.8         # [-] Coulomb coefficient of ground and sole
    spinning_friction: 0.0        # [m] torsional friction (PyBullet unit)
    rolling_friction: 0.0         # [m] rolling friction (PyBullet unit)
    fall_tilt_deg: 15.0           # [deg] foot tilt beyond which the robot has fallen, in (0, 90]
    gui: false                    # PyBullet GUI instead of DIRECT (one per process)
    foot_link: foot               # base link; its URDF frame is the `sole` frame
    ankle_sensor_joint: ankle_roll   # joint carrying the 6-axis F/T sensor (frame ankle_link)
    max_push_force: 50.0          # [N] largest accepted push force norm (paper pushes: 2 N)
    ground: true                  # ground plane; false = floating robot (momentum tests)
    actuator_time_constant: 0.0   # [s] first-order lag of each joint's torque; 0 = ideal, in [0, 10]
    actuator_delay: 0.0           # [s] command delay before the lag, whole steps; 0 = none, in [0, 1]
