# A small two-UAV problem with deterministic users (p = 1), so that its optimum is exact:
# a 6x3 grid with two one-cell clusters. Used by the learning tests.
scenario:
  name: small_2uav_det
  grid: {nx: 6, ny: 3}
  n_uavs: 2
  users:
    clusters:
      - {x: [1, 1], y: [2, 2], p: 1.0}
      - {x: [5, 5], y: [2, 2], p: 1.0}
  episode_length: 20
  test_start: [[6, 1], [6, 3]]
