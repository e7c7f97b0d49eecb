# Drake's cart-pole (examples/multibody/cart_pole/cart_pole.sdf: a 10 kg
# cart, a 1 kg pole of 0.5 m, upright at θ = π) caught 0.1 rad from upright
# and balanced at the rail's centre for 10 s. The model is the SDF's own
# plant; the simulated plant is the same plant in continuous time whose cart
# drive also has friction, on a rail tilted by about 2.6° (a 5 N bias).
steps: 200
model: !DrakeRobotConfig
  file: package://drake/examples/multibody/cart_pole/cart_pole.sdf
  time_step: 0.05
  initial_state: [0.0, 3.0415926535897931, 0.0, 0.0]
  state_setpoint: [0.0, 3.1415926535897931, 0.0, 0.0]
  state_lower: [-1.5, 2.3415926535897931, -2.0, -4.0]
  state_upper: [1.5, 3.9415926535897931, 2.0, 4.0]
  effort_limits: [30.0]
  actuator_effects:
    viscous_friction: [4.0]
    coulomb_friction: [0.5]
    bias: [5.0]
controller:
  # Algorithm 1 on this scenario gives u^a_max = 6.539 (`run --ua-max auto`).
  learning_authority: 6.5
  mpc:
    # The real-time QP, condensed into the inputs and solved by DAQP.
    solver: daqp
    state_weights: [5.0, 10.0, 0.5, 0.5]
    input_weights: [0.01]
    terminal_weights: [100000.0, 100000.0, 100000.0, 100000.0]
  governor:
    tightening_center: setpoint
  learning:
    # The bound ||k_i||_1 <= u^a_max lets u^a reach u^a_max (eq. 16's
    # Frobenius bound reaches about half of it; see docs/learning.md).
    projection: l1
    # Train in a worker process (a round in the loop's interpreter slows
    # its samples) and hand over 4 samples (200 ms) after T_k, room for a
    # round (docs/benchmarks.md; docs/learning.md, sizing transfer_delay).
    training_worker: process
    transfer_delay: 4
    sgd_iterations: 200
    # The fair study's picks (deep_mpc_tuned.yaml, docs/observer.md): the
    # faster update law, the output layer trained with the hidden ones, K
    # carried over the hand-over: Deep MPC tracks closer than with the
    # paper's options (docs/benchmarks.md, `make scenarios`).
    adaptation_rate: 0.9
    training_target: joint
    handover: continuous
authority_estimation:
  initial_state_spread: [0.1, 0.05, 0.05, 0.05]
