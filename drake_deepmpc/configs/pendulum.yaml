# Drake's pendulum (examples/pendulum/Pendulum.urdf: 1 kg at 0.5 m, joint
# damping 0.1 N·m·s) raised from 0.6 rad below upright (θ = π) and held
# there. The model is the URDF's own plant; the simulated plant is the same
# plant in continuous time whose motor also has friction and a bias, and
# which carries a 0.1 kg payload at the tip (the arm's point mass × 1.2).
steps: 100
model: !DrakeRobotConfig
  file: package://drake/examples/pendulum/Pendulum.urdf
  time_step: 0.05
  initial_state: [2.5415926535897931, 0.0]
  state_setpoint: [3.1415926535897931, 0.0]
  state_lower: [1.6415926535897931, -6.0]
  state_upper: [4.6415926535897931, 6.0]
  effort_limits: [5.0]
  actuator_effects:
    viscous_friction: [0.3]
    coulomb_friction: [0.3]
    bias: [0.8]
  link_mass_scale: {arm_com: 1.2}
controller:
  # Algorithm 1 on this scenario gives u^a_max = 0.8404 (`run --ua-max auto`).
  learning_authority: 0.84
  mpc:
    # The real-time QP, condensed into the inputs and solved by DAQP.
    solver: daqp
    state_weights: [10.0, 0.5]
    input_weights: [0.1]
    terminal_weights: [100000.0, 100000.0]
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
    # The paper's update law and hand-over.
    adaptation_rate: 0.5
    training_target: features
    handover: switch
authority_estimation:
  initial_state_spread: [0.1, 0.2]
