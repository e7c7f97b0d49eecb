# Drake's QuadrotorPlant (examples/quadrotor: 0.775 kg, four rotors at
# 0.15 m) flown at 50 Hz from hover at 1 m to the point (1, 0.5, 1.5) m and
# held there for 5 s. The model is Drake's own plant (a SystemModel,
# explicit Euler at Ts); the simulated plant carries a payload, 20 % heavier
# than the model. Every rotor's thrust lies in [0, 4] N: rotors push, they
# do not pull (hover is m·g/4 = 1.90 N a rotor for the model).
steps: 250
model: !QuadrotorConfig
  time_step: 0.02
  initial_state: [0, 0, 1, 0, 0, 0, 0, 0, 0, 0, 0, 0]
  state_setpoint: [1, 0.5, 1.5, 0, 0, 0, 0, 0, 0, 0, 0, 0]
  state_lower: [-1, -1, 0, -0.5, -0.5, -0.5, -2, -2, -2, -3, -3, -3]
  state_upper: [2, 2, 3, 0.5, 0.5, 0.5, 2, 2, 2, 3, 3, 3]
  max_thrust: 4.0
  mass_scale: 1.2
controller:
  # Algorithm 1 on this scenario gives u^a_max = 0.4273 (`run --ua-max
  # auto`): the payload's 0.38 N a rotor at hover, and more when climbing.
  learning_authority: 0.4273
  mpc:
    # The real-time QP, condensed into the inputs and solved by DAQP.
    solver: daqp
    state_weights: [10, 10, 10, 10, 10, 10, 1, 1, 1, 1, 1, 1]
    input_weights: [5, 5, 5, 5]
    terminal_weights: [10000, 10000, 10000, 1000, 1000, 1000, 1000, 1000, 1000, 100, 100, 100]
  governor:
    tightening_center: box_center
  learning:
    projection: l1
    # A round does not fit the paper's one-sample window at Ts = 20 ms:
    # train in a worker process and hand over 12 samples (240 ms) after T_k
    # (docs/learning.md, sizing transfer_delay).
    training_worker: process
    transfer_delay: 12
    sgd_iterations: 200
    # The paper's update law and hand-over.
    adaptation_rate: 0.5
    training_target: features
    handover: switch
authority_estimation:
  initial_state_spread: [0.05, 0.05, 0.05, 0, 0, 0, 0, 0, 0, 0, 0, 0]
