# Eight UAVs on a 64x32 grid with eight clusters of different sizes (2x2 to 4x5 cells) and
# presence probabilities (0.3 to 0.9), well apart in a 4x2 layout; the test starts all eight
# UAVs on the right edge. Too big for central_q (2048^8 joint states) and for dqn
# (4^8 joint actions): the default learner is VDN, one shared per-UAV network.
scenario:
  name: n8_uav
  grid: {nx: 64, ny: 32}
  n_uavs: 8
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
      - {x: [6, 7], y: [6, 7], p: 0.9}      # 2x2
      - {x: [6, 8], y: [24, 26], p: 0.6}    # 3x3
      - {x: [22, 25], y: [5, 8], p: 0.3}    # 4x4
      - {x: [22, 24], y: [23, 26], p: 0.7}  # 3x4
      - {x: [38, 41], y: [5, 9], p: 0.4}    # 4x5
      - {x: [39, 40], y: [24, 26], p: 0.8}  # 2x3
      - {x: [54, 56], y: [6, 8], p: 0.5}    # 3x3
      - {x: [54, 57], y: [24, 26], p: 0.9}  # 4x3
  hover: false
  episode_length: 100
  start: null
  test_start: [[64, 13], [64, 14], [64, 15], [64, 16], [64, 17], [64, 18], [64, 19], [64, 20]]
eval:
  slots: 100                 # the farthest cluster is ~60 moves from the right edge
  steady_slots: 20
agent: vdn
agents:
  idqn:
    epsilon: {start: 1.0, end: 0.05, decay_frames: 1500000}
  vdn:
    epsilon: {start: 1.0, end: 0.05, decay_frames: 1500000}
  qmix:
    epsilon: {start: 1.0, end: 0.05, decay_frames: 1500000}
# Sized for 2 CPU cores: 128 copies x 50 slots = 6,400 env steps per batch; vdn ran at about
# 11k env steps/s (one core, the other busy), so 4M steps take about 6 min. A 1.5M-step trial
# (epsilon decay 0.75M) reached a test steady state of 183.5, 98% of the best known 187.25.
train:
  envs: 128
  steps_per_batch: 50
  total_frames: 4000000
  eval_every: 20
  checkpoint_every: 100
train_per_agent:
  idqn: {envs: 128, total_frames: 4000000}
  vdn: {envs: 128, total_frames: 4000000}
  qmix: {envs: 128, total_frames: 4000000}
