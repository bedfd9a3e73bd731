# A tiny test problem with a known optimum: one UAV, a 5x5 grid, one one-cell cluster.
scenario:
  name: tiny_1uav
  grid: {nx: 5, ny: 5}
  n_uavs: 1
  users:
    clusters:
      - {x: [2, 2], y: [4, 4], p: 1.0}
  episode_length: 20
  test_start: [[5, 1]]
