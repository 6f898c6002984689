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
    #   Gamma = 10 (R + 0.01 diag R)^-1,  R = E[rho^T K_Z^-1 rho]
    # measured over t in [16, 22] s of a 1 kHz sampled run without adaptation,
    # so that every direction of the estimation error converges at about 10 1/s.
    # Regenerate with: python scripts/tune_gamma.py config/paper_scenario.yaml
    # (the sweep over the rate 10 and epsilon 0.01 is in docs/reproduction.md).
    Gamma:
      - [4.4043587594e+05, -2.3606825278e+05, 1.3813361686e+06, -7.5858845097e+07, -3.8646264230e+09, 4.3257246666e+09, 1.6311715729e+08]
      - [-2.3606825278e+05, 1.0438322578e+07, 1.1189518659e+08, -1.1182829991e+09, 2.7914149430e+08, -1.5575491750e+10, -2.2517720330e+11]
      - [1.3813361686e+06, 1.1189518659e+08, 4.1356682852e+09, -1.4858825099e+10, -1.9123002844e+10, -1.6535876551e+11, -2.9922570437e+13]
      - [-7.5858845097e+07, -1.1182829991e+09, -1.4858825099e+10, 3.3135364743e+11, 4.9207334034e+11, -1.3659100453e+13, -1.2464822299e+14]
      - [-3.8646264230e+09, 2.7914149430e+08, -1.9123002844e+10, 4.9207334034e+11, 3.6168590038e+13, -3.7842750046e+12, 3.4398200310e+14]
      - [4.3257246666e+09, -1.5575491750e+10, -1.6535876551e+11, -1.3659100453e+13, -3.7842750046e+12, 1.2416355268e+15, 1.4436076130e+16]
      - [1.6311715729e+08, -2.2517720330e+11, -2.9922570437e+13, -1.2464822299e+14, 3.4398200310e+14, 1.4436076130e+16, 4.3742434194e+17]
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
