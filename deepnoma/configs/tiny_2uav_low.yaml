# tiny_2uav with the UAVs flying at 10 m over 10 m cells, so that position matters: one cell
# off a user halves its gain and costs about one bit/s/Hz (at the paper's 100 m, every
# placement without a collision earns within 0.3% of the best). Every UAV must move each slot,
# so the optimum is a policy: one UAV on its user and the other beside its own, swapping roles
# every slot, 54.144 per slot. 18 of the 600 fixed placements come within 1% of it.
scenario:
  name: tiny_2uav_low
  grid: {nx: 5, ny: 5}
  n_uavs: 2
  channel: {altitude_m: 10.0}
  users:
    clusters:
      - {x: [2, 2], y: [2, 2], p: 1.0}
      - {x: [4, 4], y: [4, 4], p: 1.0}
  episode_length: 20
  test_start: [[5, 1], [5, 2]]
