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
# VDN by default: in short trials (2 cores shared) it reached a test steady state of 92.6 after
# 1.5M steps (63 s) and 93.6 after 3M (131 s; best known placement 97.05, so 96.4%), against
# 48.0 for decentral_q after its default 5M steps (141 s) and 90.5 for qmix after 1.5M (80 s).
# decentral_q stays available: agent=decentral_q train.total_frames=20000000.
agent: vdn
# The deep learners: budgets sized for 2 CPU cores, <= 15 min each (vdn ran at about 24k env
# steps/s, qmix 19k); the tabular learners keep the train defaults.
agents:
  idqn:
    epsilon: {start: 1.0, end: 0.05, decay_frames: 3000000}
  vdn:
    epsilon: {start: 1.0, end: 0.05, decay_frames: 3000000}
  qmix:
    epsilon: {start: 1.0, end: 0.05, decay_frames: 3000000}
train_per_agent:
  idqn: {envs: 256, steps_per_batch: 40, total_frames: 10000000, eval_every: 25}
  vdn: {envs: 256, steps_per_batch: 40, total_frames: 10000000, eval_every: 25}
  qmix: {envs: 256, steps_per_batch: 40, total_frames: 10000000, eval_every: 25}
