# The paper's scenario (sections II-B and III-A): a 20x10 grid, two UAVs at 100 m, two 3x5
# user clusters with presence probability 0.7, P = 23 dBm, sigma^2 = -80 dBm.
scenario:
  name: paper_2uav
  grid: {nx: 20, ny: 10}
  n_uavs: 2
  channel:
    cell_size_m: 10.0          # not given by the paper; see README "Modelling choices"
    altitude_m: 100.0
    tx_power_dbm: 23.0
    noise_dbm: -80.0
    path_loss_exponent: 2.0
    collision_penalty: -50.0   # eq. (7)
    local_collision_penalty: -5.0  # eq. (20)
  users:
    clusters:
      - {x: [4, 6], y: [3, 7], p: 0.7}
      - {x: [14, 16], y: [3, 7], p: 0.7}
  hover: false
  episode_length: 40
  start: null                  # random distinct cells in training ("no fixed initial state")
  test_start: [[20, 5], [20, 6]]  # the test: both UAVs on the right edge
