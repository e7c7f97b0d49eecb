# The numerical experiment of §6 of Mishra, Gasparino & Chowdhary,
# "Algorithmic design and implementation considerations of deep MPC".
steps: 100                      # T, control steps
model:                          # eq. (18), forward Euler with Ts
  mass: 15.0                    # M
  inertia: 0.1                  # I
  wheel_distance: 0.1           # b
  reference_speed: 0.8          # v_r
  time_step: 0.05               # Ts [s]
  force_max: 10.0               # u_max: F_L, F_R in [-10, 10]
  #              x     y     θ                     v     ω
  state_lower: [-2.0, -0.5, -1.5707963267948966, -1.5, -3.0]
  state_upper: [1.0, 0.5, 1.5707963267948966, 1.5, 3.0]
  initial_state: [-1.0, -0.25, 0.7853981633974483, 0.0, -0.39269908169872414]
controller:
  learning_authority: 0.6       # u^a_max
  mpc:                          # eqs. (9)-(13)
    horizon: 10                 # N
    state_weights: [0.5, 2.0, 1.0, 0.5, 5.0]        # Q = diag(...)
    input_weights: [1.0, 1.0]                       # R = I
    terminal_weights: [1.0e5, 1.0e5, 1.0e5, 1.0e5, 1.0e5]  # Q_f = 1e5 I
    solver: snopt               # exact NLP; osqp/clarabel: the real-time QP mode
    max_iterations: 500
    qp_max_iterations: 10000
    sqp_iterations: 1           # most QPs per sample in the real-time mode
    sqp_tolerance: 0.0          # > 0: stop once a step is this small (exact SQP)
  governor:                     # eq. (8), Algorithm 2
    horizon: 100                # N_ref
    tightening: 0.9             # X_r = 0.9 X, U_r = 0.9 Ū
    solver: snopt
    max_iterations: 3000
  learning:                     # Algorithms 3 and 4, eqs. (14)-(16)
    enabled: true
    adaptation_rate: 0.5        # θ of eq. (14)
    hidden_sizes: [8, 12, 4]    # ReLU, ReLU, tanh (n_2 = 4)
    training_period: 20         # T_{k+1} - T_k [steps]
    transfer_delay: 1           # t_j - T_k [steps]
    sgd_learning_rate: 0.01
    sgd_iterations: 200
    batch_size: 16
    buffer_capacity: 40         # p̄
    novelty_threshold: 0.001    # ε
    background_training: false  # true: train in a worker thread (same results)
    max_parameter_magnitude: 1000.0
    seed: 0
authority_estimation:           # --ua-max auto: Algorithm 1 on tube-MPC runs
  trajectories: 4               # M
  steps: 100
  initial_state_spread: [0.1, 0.05, 0.1, 0.1, 0.2]
  margin: 1.0
  seed: 0
