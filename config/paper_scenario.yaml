# Section 5 of Halivor (2023), with the pins of shared/paper/NOTES.md.
# Schema: docs/scenario.md.  Units: SI, angles in rad, frequencies in rad/s.
schema: formation_control/scenario/v1
name: paper_section5
description: >-
  Four dynamic unicycles, six edges, one harmonic disturbance per robot
  (f0 = 6 rad/s); at t = 15 s the frequency becomes f0 + sigma = 12 rad/s and
  the masses m0 + delta (delta = 0.2); adaptation is switched on at t = 22 s.

graph:
  # B of Section 5: rows are robots, columns edges (+1 positive end, -1 negative end).
  incidence:
    - [-1,  0,  0,  1,  0,  1]
    - [ 1, -1,  0,  0,  1,  0]
    - [ 0,  1, -1,  0,  0, -1]
    - [ 0,  0,  1, -1, -1,  0]
  # Desired relative positions (31); z6* = (-4, -8) is the erratum of NOTES.md pin 1.
  z_star:
    - [ 8,  0]
    - [-4,  8]
    - [ 0, -4]
    - [-4, -4]
    - [ 4, -4]
    - [-4, -8]

controller:
  lambda_z: 2.0
  parametrization: paper     # the paper's seven-parameter form (22); 'general' also works
  rate: 1000.0               # Hz, control rate of --time sampled and of the ROS nodes

robot_defaults:
  mass: 1.0                  # nominal m0 [kg]
  inertia: 0.1               # nominal I0 [kg m^2]
  d_ac: 0.2                  # [m]
  delta: 0.2                 # true m = m0 + delta, I = I0 + inertia_ratio * delta, from t = 15 s
  inertia_ratio: 0.5
  initial_velocity: [0.0, 0.0]
  exosystem:
    frequencies: [6.0]       # f0, Phi0 = f0 * [[0, -1], [1, 0]]
    sigma: [6.0]             # true frequency f0 + sigma from t = 15 s
    bias: false
    Psi: [[2, 1], [0, 1]]
    w0: [1.0, 0.0]           # NOTES.md pin 3: d = -Psi w, w(0) = (1, 0)
  internal_model:
    H: [[-80, 10], [20, -100]]
    N: [[20, 8], [10, 15]]
  gains:
    K_Z_nominal_mass_multiple: 50     # K_Z = 50 M0
    # Gamma is ours (NOTES.md pin 5): chosen for the normalization l(0) = 1 by a
    # sweep with formation_sim (docs/reproduction.md, "Choice of Gamma").
    Gamma: [10, 1, 10, 0.1, 1, 0.01, 0.1]
  initial_state:
    eta: [0, 0]
    zeta: [0, 0]
    xi_hat: [0, 0, 0, 0, 0, 0, 0]

robots:
  - name: robot_1
    initial_pose: [0, 0, pi/2]
  - name: robot_2
    initial_pose: [5, 5, pi/3]
  - name: robot_3
    initial_pose: [-1, 3, pi/2]
  - name: robot_4
    initial_pose: [4, 3, -pi]

schedule:
  mismatch_time: 15.0
  adaptation_time: 22.0
  duration: 40.0

simulation:
  log_rate: 100.0            # Hz, rows of timeseries.csv
  rtol: 1.0e-9               # continuous mode (adaptive DOP853)
  atol: 1.0e-12
