# Defaults of every node of the flexarm stack, GENERATED from the node schemas
# (python -m flex_bringup.config --stack-yaml; a test keeps it in sync). The
# sections start with '/**/' so they match under any namespace. The run script
# passes this file first, then the run's own params.yaml (the later file wins).
/**/plant:
  ros__parameters:
    mode: 'lockstep'  # timing mode (read-only)
    control_period: 0.001  # control period [s] (read-only)
    diagnostics_period: 1.0  # wall seconds between diagnostics messages [s]
    executor: 'events'  # rclpy executor of the node's process (main) (read-only)
    rt_priority: 0  # SCHED_FIFO priority: of every thread of the node's own process (main), of the loop thread in the chained deployment (0 = normal scheduling) (read-only)
    cpu: -1  # CPU the node's process is pinned to (-1 = any) (read-only)
    arm_params_file: ''  # arm parameter YAML file ('' = the paper's Table I) (read-only)
    modes: 0  # assumed modes per link (0 = from the parameter file) (read-only)
    substeps: 4  # RK4 substeps per control period (read-only)
    theta0: [0.0, 0.0]  # initial link angles θ(0), at rest (the rotors at the same angles: δ = 0, q = 0) [rad] (read-only)
    stamps: 'sim'  # sim: state k stamped k * control_period (lockstep or realtime); clock: hardware style, as a driver (realtime only: stamps from the ROS clock, states from its own timer over the measured interval, the newest command applied, no wait for an answer) (read-only)
    period_jitter: 0.0  # stamps clock: each timer period is control_period * (1 + U(-j, j)) (read-only)
    drop_rate: 0.0  # stamps clock: share of states stepped but not published (read-only)
    repeat_rate: 0.0  # stamps clock: share of states published twice (read-only)
    driver_seed: 0  # stamps clock: seed of the jitter, drops and repeats (read-only)
    duration: 0.0  # sim time of the experiment (0 = forever) [s] (read-only)
    watchdog_timeout: 0.1  # realtime: wall time without a fresh command before the torque is zeroed [s] (read-only)
    resend_timeout: 0.5  # lockstep: wall time without an answer before the state is published again [s] (read-only)
    stall_timeout: 5.0  # lockstep: wall time without an answer before the run ends as stalled (0 = never) [s] (read-only)
    tracking_error_max: 0.5  # tracking envelope (checked by the slow controller; recorded here for the summary) [rad] (read-only)
    min_state_subscribers: 3  # joint_states subscribers (recorder not counted) to wait for before state 0
    recorder_node: ''  # recorder node to wait for ('' = none)
    wait_for_graph: true  # also wait until reference, slow_torque and fast_torque each have their publisher and subscribers
    start_delay: 0.0  # wall time between a complete handshake and state 0 [s]
    exit_when_finished: true  # exit the process when the run ended
    clock_period: 0.01  # sim time between /clock messages [s] (read-only)
    monitor_period: 0.01  # sim time between tip, link1_tip and deflection messages [s] (read-only)
    marker_period: 0.03333333333333333  # sim time between arm_markers messages (the deformed arm for RViz/Foxglove) [s] (read-only)
    summary_file: ''  # write the run's statistics here as JSON when it ends ('' = no file) (read-only)
    sensors_file: ''  # sensor YAML (flex_plant_sim/config/sensors_*.yaml): also publish what a real arm measures on `sensors`, seeded noise from the file ('' = no sensors topic; docs/SENSORS.md) (read-only)
    min_sensor_subscribers: 1  # sensors subscribers (recorder not counted) to wait for before state 0, with sensors_file (the state estimator)
    publish_rate: 0.0  # chained deployment: rate of the control topics on DDS (0 = every period in lockstep; in realtime every period up to 1 kHz when the loop runs under SCHED_FIFO, else 100 Hz; the bag gets every period at any rate) [Hz] (read-only)
    source.torque_cmd: 'torque_summer'  # node allowed to publish torque_cmd ('' = any publisher) (read-only)
/**/trajectory:
  ros__parameters:
    mode: 'lockstep'  # timing mode (read-only)
    control_period: 0.001  # control period [s] (read-only)
    diagnostics_period: 1.0  # wall seconds between diagnostics messages [s]
    executor: 'events'  # rclpy executor of the node's process (main) (read-only)
    rt_priority: 0  # SCHED_FIFO priority: of every thread of the node's own process (main), of the loop thread in the chained deployment (0 = normal scheduling) (read-only)
    cpu: -1  # CPU the node's process is pinned to (-1 = any) (read-only)
    thetaf: [1.5707963267948966, 0.5235987755982988]  # goal link angles of the paper scenario [rad]
    duration_s: 4.0  # motion time t_d of the paper scenario [s]
    scenario: 'paper'  # on activation: the paper's motion to thetaf from the measured posture, or hold the measured posture until a goal arrives (read-only)
    position_limit: 3.141592653589793  # goals: |θd| limit of the planned reference (the arm's joint range) [rad] (read-only)
    velocity_limit: 10.0  # goals: |θ̇d| limit of the planned reference [rad/s] (read-only)
    source.joint_states: 'plant'  # node allowed to publish joint_states ('' = any publisher) (read-only)
    autostart: true  # configure and activate at start-up (false: wait for a lifecycle manager, e.g. the run script, to do it) (read-only)
    state_timeout: 0.05  # real time: no input for this long is a lost state (the summer sends zero torque, the controllers report ERROR; 0 = off) [s] (read-only)
/**/slow_controller:
  ros__parameters:
    mode: 'lockstep'  # timing mode (read-only)
    control_period: 0.001  # control period [s] (read-only)
    diagnostics_period: 1.0  # wall seconds between diagnostics messages [s]
    executor: 'events'  # rclpy executor of the node's process (main) (read-only)
    rt_priority: 0  # SCHED_FIFO priority: of every thread of the node's own process (main), of the loop thread in the chained deployment (0 = normal scheduling) (read-only)
    cpu: -1  # CPU the node's process is pinned to (-1 = any) (read-only)
    arm_params_file: ''  # arm parameter YAML file ('' = the paper's Table I) (read-only)
    modes: 0  # assumed modes per link (0 = from the parameter file) (read-only)
    controller: 'nn'  # slow controller: nn (SNHC), computed_torque (SCLC) or pd (NN off) (read-only)
    gains: 'residual'  # controller parameter set (read-only)
    feedback: 'link'  # what the slow loop closes on: link angle θ or rotor angle α (read-only)
    nn_seed: -1  # seed of random initial NN weights V̂(0) (-1 = the set's default) (read-only)
    tracking_error_max: 0.5  # tracking envelope |θd − θ| [rad] (read-only)
    monitor_period: 0.01  # sim time between tracking_error messages [s] (read-only)
    source.joint_states: 'plant'  # node allowed to publish joint_states ('' = any publisher) (read-only)
    source.reference: 'trajectory'  # node allowed to publish reference ('' = any publisher) (read-only)
    autostart: true  # configure and activate at start-up (false: wait for a lifecycle manager, e.g. the run script, to do it) (read-only)
    state_timeout: 0.05  # real time: no input for this long is a lost state (the summer sends zero torque, the controllers report ERROR; 0 = off) [s] (read-only)
/**/fast_controller:
  ros__parameters:
    mode: 'lockstep'  # timing mode (read-only)
    control_period: 0.001  # control period [s] (read-only)
    diagnostics_period: 1.0  # wall seconds between diagnostics messages [s]
    executor: 'events'  # rclpy executor of the node's process (main) (read-only)
    rt_priority: 0  # SCHED_FIFO priority: of every thread of the node's own process (main), of the loop thread in the chained deployment (0 = normal scheduling) (read-only)
    cpu: -1  # CPU the node's process is pinned to (-1 = any) (read-only)
    arm_params_file: ''  # arm parameter YAML file ('' = the paper's Table I) (read-only)
    modes: 0  # assumed modes per link (0 = from the parameter file) (read-only)
    controller: 'hinf'  # fast controller: hinf (SNHC), lqr (SCLC) or none (u_f = 0) (read-only)
    gains: 'residual'  # controller parameter set (read-only)
    source.joint_states: 'plant'  # node allowed to publish joint_states ('' = any publisher) (read-only)
    source.slow_torque: 'slow_controller'  # node allowed to publish slow_torque ('' = any publisher) (read-only)
    autostart: true  # configure and activate at start-up (false: wait for a lifecycle manager, e.g. the run script, to do it) (read-only)
    state_timeout: 0.05  # real time: no input for this long is a lost state (the summer sends zero torque, the controllers report ERROR; 0 = off) [s] (read-only)
/**/torque_summer:
  ros__parameters:
    mode: 'lockstep'  # timing mode (read-only)
    control_period: 0.001  # control period [s] (read-only)
    diagnostics_period: 1.0  # wall seconds between diagnostics messages [s]
    executor: 'events'  # rclpy executor of the node's process (main) (read-only)
    rt_priority: 0  # SCHED_FIFO priority: of every thread of the node's own process (main), of the loop thread in the chained deployment (0 = normal scheduling) (read-only)
    cpu: -1  # CPU the node's process is pinned to (-1 = any) (read-only)
    torque_limit: 0.0  # saturation of u per joint (0 = none; the plant enforces the actuator limits itself) [N m] (read-only)
    source.slow_torque: 'slow_controller'  # node allowed to publish slow_torque ('' = any publisher) (read-only)
    source.fast_torque: 'fast_controller'  # node allowed to publish fast_torque ('' = any publisher) (read-only)
    autostart: true  # configure and activate at start-up (false: wait for a lifecycle manager, e.g. the run script, to do it) (read-only)
    state_timeout: 0.05  # real time: no input for this long is a lost state (the summer sends zero torque, the controllers report ERROR; 0 = off) [s] (read-only)
/**/state_estimator:
  ros__parameters:
    mode: 'lockstep'  # timing mode (read-only)
    control_period: 0.001  # control period [s] (read-only)
    diagnostics_period: 1.0  # wall seconds between diagnostics messages [s]
    executor: 'events'  # rclpy executor of the node's process (main) (read-only)
    rt_priority: 0  # SCHED_FIFO priority: of every thread of the node's own process (main), of the loop thread in the chained deployment (0 = normal scheduling) (read-only)
    cpu: -1  # CPU the node's process is pinned to (-1 = any) (read-only)
    arm_params_file: ''  # arm parameter YAML file ('' = the paper's Table I) (read-only)
    modes: 0  # assumed modes per link (0 = from the parameter file) (read-only)
    sensors_file: ''  # sensor YAML the samples come from (its channels, noise and rate: flex_plant_sim/config/sensors_*.yaml; required) (read-only)
    allow_unobservable: false  # run even when the sensors cannot see the modes the controllers need (encoders only): on the model alone, the loss in the log and diagnostics (read-only)
    measured_interval: true  # predict over the measured interval between samples (in [0.5, 2] control periods; a longer gap in steps of at most 2, with the gain of that gap); false: always one control period (read-only)
    max_gap: 20  # realtime: the longest gap between samples with a gain of its own, designed at configure (about 0.1 s per period; a longer gap uses it; lockstep loses no sample: 1) [periods] (read-only)
    source.sensors: 'plant'  # node allowed to publish sensors ('' = any publisher) (read-only)
    autostart: true  # configure and activate at start-up (false: wait for a lifecycle manager, e.g. the run script, to do it) (read-only)
    state_timeout: 0.05  # real time: no input for this long is a lost state (the summer sends zero torque, the controllers report ERROR; 0 = off) [s] (read-only)
/**/recorder:
  ros__parameters:
    output: ''  # bag directory to create ('' = rosbag2_<date>-<time> in the working directory) (read-only)
    discovery_period: 0.2  # time between scans of the graph for new topics [s]
    exclude: ['/rosout', '/parameter_events']  # topics not to record (fnmatch patterns of fully qualified names)
    log_time: 'sim'  # log time of a message: 'sim' (its header stamp or clock, else the newest sim time) or 'receive' (node clock at receipt) (read-only)
    max_unflushed_s: 0.5  # loss bound of a hard kill: a chunk is written once it spans this much log time or is this old [s] (read-only)
    chunk_size: 262144  # uncompressed MCAP chunk size [B] (read-only)
    cpu: -1  # CPU to pin the recorder's process to (-1 = no pinning) (read-only)
    rt_priority: 0  # SCHED_FIFO priority of every thread of the recorder's own process, given by main (0 = normal scheduling) (read-only)
    take_period: 0.005  # time between takes of what has arrived on every topic (0 = a callback per message) [s] (read-only)
/**/lifecycle_manager:
  ros__parameters:
    mode: 'lockstep'  # timing mode (read-only)
    control_period: 0.001  # control period [s] (read-only)
    diagnostics_period: 1.0  # wall seconds between diagnostics messages [s]
    executor: 'events'  # rclpy executor of the node's process (main) (read-only)
    rt_priority: 0  # SCHED_FIFO priority: of every thread of the node's own process (main), of the loop thread in the chained deployment (0 = normal scheduling) (read-only)
    cpu: -1  # CPU the node's process is pinned to (-1 = any) (read-only)
    node_names: ['trajectory', 'slow_controller', 'fast_controller', 'torque_summer']  # the managed nodes, in chain order (read-only)
    manager_mode: 'startup'  # startup: configure and activate, then exit; external: run the experiment on the arm of `source` (read-only)
    source: 'plant'  # external: the node that publishes joint_states (read-only)
    state_topic: 'joint_states'  # external: the topic of source's samples (sensors on estimates: the state estimator reads it) (read-only)
    wait: 30.0  # external: seconds to wait for the first state from source [s] (read-only)
    duration: 6.0  # external: state time of the experiment after activation [s] (read-only)
    stall_timeout: 5.0  # external: wall seconds without a state before the run ends as stalled [s] (read-only)
    summary_file: ''  # external: write the run's account here as JSON (read-only)
    recorder_node: ''  # external: the recorder that must subscribe to every control topic before activation ('' = none) (read-only)
/**/foxglove_bridge:
  ros__parameters:
    port: 8765  # TCP port of the WebSocket server (0 = any free port; the log says which) (read-only)
    host: '127.0.0.1'  # address the server listens on (0.0.0.0 = every interface: anyone on the network can watch) (read-only)
    discovery_period: 0.2  # time between scans of the graph for new topics [s]
    exclude: ['/parameter_events']  # topics not to advertise (fnmatch patterns of fully qualified names)
    depth: 10  # history depth of each best-effort subscription (older samples are overwritten, counted as dropped) (read-only)
    backlog: 1024  # messages queued per client before the oldest is dropped (the SDK's send queue) (read-only)
    nice: 10  # niceness the foxglove_bridge executable adds to its process (the control loop goes first) (read-only)
