# The paper's grid and UAVs with demand that moves over the day: the paper's two clusters
# (homes, west and east) are busy in the first 12 slots of each 24-slot day and quiet (a tenth
# of their presence) in the other 12, when a third cluster between them (offices) is busy.
# Slot t of an episode is hour t % 24 of the day; an episode is two days, and the test's
# steady state (its last 24 slots) is one whole day. A learner that knows the hour can follow
# the demand (both UAVs over the offices in the afternoon); one that sees only the UAVs'
# cells cannot. The deep learners see the per-slot presence map (observation.demand:
# probability); the tabular ones see their cells only. The oracles are not exact here:
# evaluate.py reports the per-slot best placement as a labelled upper bound.
scenario:
  name: paper_2uav_daily
  grid: {nx: 20, ny: 10}
  n_uavs: 2
  channel:
    cell_size_m: 10.0
    altitude_m: 100.0
    tx_power_dbm: 23.0
    noise_dbm: -80.0
    path_loss_exponent: 2.0
    collision_penalty: -50.0
    local_collision_penalty: -5.0
  users:
    model: time_varying
    clusters:
      - {x: [4, 6], y: [3, 7], p: 0.7}     # homes, west
      - {x: [14, 16], y: [3, 7], p: 0.7}   # homes, east
      - {x: [9, 11], y: [3, 7], p: 0.7}    # offices
    profile: [1.0]
    cluster_profiles:
      - [1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1]
      - [1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1]
      - [0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0]
  observation: {demand: probability}
  hover: false
  episode_length: 48
  start: null
  test_start: [[20, 5], [20, 6]]
eval: {slots: 48, steady_slots: 24}

# The learners' settings and budgets of paper_2uav.
agent: central_q
agents:
  central_q:
    alpha: 0.3
    gamma: 0.9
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
  steps_per_batch: 48
  total_frames: 30000000
  eval_every: 50
  checkpoint_every: 100
train_per_agent:
  dqn: {envs: 256, steps_per_batch: 40, total_frames: 7000000}
  idqn: {envs: 256, steps_per_batch: 40, total_frames: 7000000}
  vdn: {envs: 256, steps_per_batch: 40, total_frames: 7000000}
  qmix: {envs: 256, steps_per_batch: 40, total_frames: 7000000}
