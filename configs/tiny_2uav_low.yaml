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
# The budget on which each learner reaches that optimum on seeds 0, 1 and 2 (64 copies x 20
# slots a batch; tests/test_registry.py checks it, epsilon decaying over the first half). A
# learner without an entry gets train.total_frames.
train:
  total_frames: 200000
train_per_agent:
  central_q: {total_frames: 400000}
  decentral_q: {total_frames: 200000}
  independent_q: {total_frames: 200000}
  linear_sarsa: {total_frames: 400000}
  linear_q: {total_frames: 200000}
  greedy_gq: {total_frames: 400000}
  dqn: {total_frames: 200000}
  idqn: {total_frames: 60000}
  vdn: {total_frames: 150000}
  qmix: {total_frames: 150000}
