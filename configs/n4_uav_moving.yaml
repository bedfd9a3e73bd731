# n4_uav with moving clusters: the four 3x5 clusters (p = 0.7) start where n4_uav has them and
# move by random waypoint, one cell every 4 slots, each towards a uniformly random position of
# the 40x20 grid and then the next. Users may appear in any cell (C = 800). Every episode
# starts from the configured clusters. The oracles are not exact here: evaluate.py reports a
# labelled upper bound instead (deepnoma.oracles.per_slot_bound, when small enough).
# scenario.observation.demand=probability (or presence) adds the demand map to the observations.
scenario:
  name: n4_uav_moving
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
    model: moving
    motion: waypoint
    speed: 1
    move_every: 4
    clusters:
      - {x: [6, 8], y: [3, 7], p: 0.7}
      - {x: [6, 8], y: [14, 18], p: 0.7}
      - {x: [32, 34], y: [3, 7], p: 0.7}
      - {x: [32, 34], y: [14, 18], p: 0.7}
  observation: {demand: none}
  hover: false
  episode_length: 80
  start: null
  test_start: [[40, 8], [40, 9], [40, 10], [40, 11]]
eval: {slots: 80, steady_slots: 20}
# The learners' settings and budgets of n4_uav (VDN by default).
agent: vdn
agents:
  linear_sarsa:
    features: tiles
  idqn:
    epsilon: {start: 1.0, end: 0.05, decay_frames: 3000000}
  vdn:
    epsilon: {start: 1.0, end: 0.05, decay_frames: 3000000}
  qmix:
    epsilon: {start: 1.0, end: 0.05, decay_frames: 3000000}
train_per_agent:
  linear_sarsa: {total_frames: 8000000}
  idqn: {envs: 256, steps_per_batch: 40, total_frames: 10000000, eval_every: 25}
  vdn: {envs: 256, steps_per_batch: 40, total_frames: 10000000, eval_every: 25}
  qmix: {envs: 256, steps_per_batch: 40, total_frames: 10000000, eval_every: 25}
