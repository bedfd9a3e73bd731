# A tiny two-UAV problem with a known optimum for fast learning tests: a 5x5 grid and two
# one-cell clusters with a user every slot (p = 1); the best placement is one UAV on each.
scenario:
  name: tiny_2uav
  grid: {nx: 5, ny: 5}
  n_uavs: 2
  users:
    clusters:
      - {x: [2, 2], y: [2, 2], p: 1.0}
      - {x: [4, 4], y: [4, 4], p: 1.0}
  episode_length: 20
  test_start: [[5, 1], [5, 2]]
