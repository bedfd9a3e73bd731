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
    epsilon: {start: 1.0, end: 0.05, decay_frames: 3000000}
  vdn:
    epsilon: {start: 1.0, end: 0.05, decay_frames: 3000000}
  qmix:
    epsilon: {start: 1.0, end: 0.05, decay_frames: 3000000}
# Sized for 2 CPU cores: 128 copies x 50 slots = 6,400 env steps per batch. Benchmark (seed 0,
# nothing else running): vdn at 17k env steps/s, 8M steps in about 8 min of training; test
# steady state 183.7 at the end (98.3% of the best known 186.94), at or above 178 in 10 of the
# last 12 evaluations. With 4M steps and a 1.5M-step epsilon decay it ended at 182.5 (97.6%)
# but still swung between 139 and 184 over its last third.
train:
  envs: 128
  steps_per_batch: 50
  total_frames: 4000000
  eval_every: 20
  checkpoint_every: 100
train_per_agent:
  idqn: {envs: 128, total_frames: 8000000}
  vdn: {envs: 128, total_frames: 8000000}
  qmix: {envs: 128, total_frames: 8000000}
