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
    # Gamma is ours (NOTES.md pin 5), for the normalization l(0) = 1 of
    # docs/derivation.md: regularized whitening of the regressor,
    #   Gamma = 10 (R + 0.1 diag R)^-1,  R = E[rho^T K_Z^-1 rho]
    # measured over t in [16, 22] s of a 1 kHz sampled run without adaptation,
    # so that the estimation error converges at about 10 1/s in the directions
    # the regressor excites, with the gain of the barely excited ones capped.
    # Regenerate with: python scripts/tune_gamma.py config/paper_scenario.yaml
    # (the sweep over the rate 10 and epsilon 0.1 is in docs/reproduction.md).
    Gamma:
      - [4.8595760558e+04, -4.3872820012e+04, 1.1617471750e+05, -3.5855448637e+06, -3.7798729046e+08, 3.8132243788e+08, -1.1052048470e+08]
      - [-4.3872820012e+04, 2.2360839420e+06, 8.3755982263e+06, -1.6055616577e+08, -1.5742638552e+08, -7.5409564350e+09, 4.4019612470e+10]
      - [1.1617471750e+05, 8.3755982263e+06, 5.0787842865e+08, -1.8389869273e+09, 2.7521046330e+09, 4.8106608484e+10, -3.0386589587e+12]
      - [-3.5855448637e+06, -1.6055616577e+08, -1.8389869273e+09, 4.6170858712e+10, 3.0974321748e+10, -1.5569680431e+12, -1.4535418842e+13]
      - [-3.7798729046e+08, -1.5742638552e+08, 2.7521046330e+09, 3.0974321748e+10, 4.0818126733e+12, 3.0921125245e+12, 3.0508145544e+13]
      - [3.8132243788e+08, -7.5409564350e+09, 4.8106608484e+10, -1.5569680431e+12, 3.0921125245e+12, 2.0549342645e+14, 1.0819270236e+15]
      - [-1.1052048470e+08, 4.4019612470e+10, -3.0386589587e+12, -1.4535418842e+13, 3.0508145544e+13, 1.0819270236e+15, 4.9995792320e+16]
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
  rtol: 1.0e-8               # continuous mode (adaptive DOP853)
  atol: 1.0e-10
