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
# The left clusters are about 33 moves from the right edge: the test must last long enough for
# the steady-state window (the last 20 slots) to start after the UAVs can have arrived.
eval: {slots: 80, steady_slots: 20}
# VDN by default. Benchmark on 2 cores (benchmarks/learners.py, seed 0, nothing else running;
# best known placement 97.02): vdn 95.92 after its 10M steps (274 s of training; >= 97% of the
# placement from 40 s on), qmix 95.42 (330 s), idqn 90.25 (303 s), linear_sarsa with tiles
# 92.8 after 8M steps, decentral_q 48.0 after 5M (96 s; 20M steps did not do better).
agent: vdn
# The deep learners: budgets sized for 2 CPU cores, <= 15 min each.
agents:
  linear_sarsa:
    # Tile coding generalizes across the 800 cells; the one-hot cells reached only 78.0 in 5M.
    features: tiles
  # The off-policy linear learners take the same features.
  linear_q: {features: tiles}
  greedy_gq: {features: tiles}
  dqn:
    epsilon: {start: 1.0, end: 0.05, decay_frames: 3000000}
  idqn:
    epsilon: {start: 1.0, end: 0.05, decay_frames: 3000000}
  vdn:
    epsilon: {start: 1.0, end: 0.05, decay_frames: 3000000}
  qmix:
    epsilon: {start: 1.0, end: 0.05, decay_frames: 3000000}
train_per_agent:
  linear_sarsa: {total_frames: 8000000}
  dqn: {envs: 256, steps_per_batch: 40, total_frames: 10000000, eval_every: 25}
  idqn: {envs: 256, steps_per_batch: 40, total_frames: 10000000, eval_every: 25}
  vdn: {envs: 256, steps_per_batch: 40, total_frames: 10000000, eval_every: 25}
  qmix: {envs: 256, steps_per_batch: 40, total_frames: 10000000, eval_every: 25}
