# The paper's scenario (paper_2uav) with a probabilistic line-of-sight air-to-ground channel
# instead of free space: Al-Hourani, Kandeepan and Lardner, "Optimal LAP altitude for maximum
# coverage" (IEEE Wireless Commun. Lett., 2014), urban parameters (a = 9.61, b = 0.16, excess
# losses 1 dB with LoS, 20 dB without). The mean gain still falls with distance, so users join
# the nearest UAV and the oracles stay exact.
scenario:
  name: paper_2uav_los
  grid: {nx: 20, ny: 10}
  n_uavs: 2
  channel:
    model: los
    environment: urban
    cell_size_m: 10.0
    altitude_m: 100.0
    tx_power_dbm: 23.0
    noise_dbm: -80.0
    path_loss_exponent: 2.0
    collision_penalty: -50.0
    local_collision_penalty: -5.0
  users:
    clusters:
      - {x: [4, 6], y: [3, 7], p: 0.7}
      - {x: [14, 16], y: [3, 7], p: 0.7}
  hover: false
  episode_length: 40
  start: null
  test_start: [[20, 5], [20, 6]]

# The learners' settings of paper_2uav.
agent: central_q
agents:
  central_q:
    alpha: 0.3
    gamma: 0.9
    # About max reward / (1 - gamma), optimistic as in paper_2uav (the LoS gains are lower).
    init_q: 485.0
    epsilon: {start: 1.0, end: 0.05, decay_frames: 24000000}
  decentral_q:
    alpha: 0.1
    gamma: 0.9
    epsilon: {start: 1.0, end: 0.05, decay_frames: 24000000}
  independent_q:
    alpha: 0.1
    gamma: 0.9
    epsilon: {start: 1.0, end: 0.05, decay_frames: 24000000}
  dqn:
    epsilon: {start: 1.0, end: 0.05, decay_frames: 2000000}
  idqn:
    epsilon: {start: 1.0, end: 0.05, decay_frames: 2000000}
  vdn:
    epsilon: {start: 1.0, end: 0.05, decay_frames: 2000000}
  qmix:
    epsilon: {start: 1.0, end: 0.05, decay_frames: 2000000}
train:
  envs: 1024
  steps_per_batch: 40
  total_frames: 30000000
  eval_every: 50
  checkpoint_every: 100
train_per_agent:
  dqn: {envs: 256, total_frames: 7000000}
  idqn: {envs: 256, total_frames: 7000000}
  vdn: {envs: 256, total_frames: 7000000}
  qmix: {envs: 256, total_frames: 7000000}
