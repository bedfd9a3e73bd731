# Four UAVs on a 40x20 grid with four 3x5 clusters (p = 0.7) well apart.
scenario:
  name: n4_uav
  grid: {nx: 40, ny: 20}
  n_uavs: 4
  channel:
    cell_size_m: 10.0
    altitude_m: 100.0
    tx_power_dbm: 23.0
    noise_dbm: -80.0
    path_loss_exponent: 2.0
    collision_penalty: -50.0
    local_collision_penalty: -5.0
  users:
    clusters:
      - {x: [6, 8], y: [3, 7], p: 0.7}
      - {x: [6, 8], y: [14, 18], p: 0.7}
      - {x: [32, 34], y: [3, 7], p: 0.7}
      - {x: [32, 34], y: [14, 18], p: 0.7}
  hover: false
  episode_length: 80
  start: null
  test_start: [[40, 8], [40, 9], [40, 10], [40, 11]]
agent: decentral_q
