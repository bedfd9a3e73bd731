# A small two-UAV problem for fast learning tests: a 6x3 grid with two one-cell clusters.
scenario:
  name: small_2uav
  grid: {nx: 6, ny: 3}
  n_uavs: 2
  users:
    clusters:
      - {x: [1, 1], y: [2, 2], p: 0.9}
      - {x: [5, 5], y: [2, 2], p: 0.6}
  episode_length: 20
  test_start: [[6, 1], [6, 3]]
