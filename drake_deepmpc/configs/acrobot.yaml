# Drake's Acrobot (examples/acrobot/Acrobot.urdf: two 1 m links, the elbow
# driven, the shoulder not) caught 0.05 rad from upright (shoulder θ₁ = π,
# elbow θ₂ = 0) and balanced there for 4 s at 50 Hz. The model is the URDF's
# own plant; the simulated plant is the same plant in continuous time whose
# elbow motor also has friction and a bias (a matched disturbance: it acts
# where the input does).
steps: 200
model: !DrakeRobotConfig
  file: package://drake/examples/acrobot/Acrobot.urdf
  time_step: 0.02
  initial_state: [3.0915926535897931, 0.05, 0.0, 0.0]
  state_setpoint: [3.1415926535897931, 0.0, 0.0, 0.0]
  state_lower: [2.3415926535897931, -2.0, -8.0, -12.0]
  state_upper: [3.9415926535897931, 2.0, 8.0, 12.0]
  effort_limits: [20.0]
  actuator_effects:
    viscous_friction: [0.5]
    coulomb_friction: [0.3]
    bias: [1.5]
controller:
  # Algorithm 1 on this scenario gives u^a_max = 7.1438 (`run --ua-max auto`).
  learning_authority: 7.14
  mpc:
    # The real-time QP, condensed into the inputs and solved by DAQP.
    solver: daqp
    state_weights: [10.0, 10.0, 1.0, 1.0]
    input_weights: [0.01]
    terminal_weights: [100000.0, 100000.0, 100000.0, 100000.0]
  governor:
    tightening_center: setpoint
  learning:
    projection: l1
    # A round does not fit the paper's one-sample window at Ts = 20 ms
    # (docs/benchmarks.md): train in a worker process and hand over 12 samples
    # (240 ms) after T_k (docs/learning.md, sizing transfer_delay).
    training_worker: process
    transfer_delay: 12
    sgd_iterations: 200
    # The paper's update law and hand-over.
    adaptation_rate: 0.5
    training_target: features
    handover: switch
authority_estimation:
  initial_state_spread: [0.05, 0.05, 0.1, 0.1]
