# The paper's scenario with the decentralized learners at gamma = 0.99: the setting under which
# the paper's Fig. 6 claim (decentralized about equal to centralized) holds, for independent_q
# (eq. 20 rewards without eq. 21) over ten seeds; decentral_q (with eq. 21) does not reach it
# here (docs/studies.md, "Searching for a setting where the decentralized claim holds").
# The paper's scenario (sections II-B and III-A): a 20x10 grid, two UAVs at 100 m, two 3x5
# user clusters with presence probability 0.7, P = 23 dBm, sigma^2 = -80 dBm.
scenario:
  name: paper_2uav
  grid: {nx: 20, ny: 10}
  n_uavs: 2
  channel:
    cell_size_m: 10.0          # not given by the paper; see docs/physics.md
    altitude_m: 100.0
    tx_power_dbm: 23.0
    noise_dbm: -80.0
    path_loss_exponent: 2.0
    collision_penalty: -50.0   # eq. (7)
    local_collision_penalty: -5.0  # eq. (20)
  users:
    clusters:
      - {x: [4, 6], y: [3, 7], p: 0.7}
      - {x: [14, 16], y: [3, 7], p: 0.7}
  hover: false
  episode_length: 40
  start: null                  # random distinct cells in training ("no fixed initial state")
  test_start: [[20, 5], [20, 6]]  # the test: both UAVs on the right edge

# The paper gives no hyper-parameters; these reproduce it (docs/studies.md says how
# they were found). Each learner trains 1024 copies of the env in parallel.
agent: independent_q
agents:
  central_q:
    alpha: 0.3
    gamma: 0.9
    init_q: 485.0              # about max reward / (1 - gamma): optimistic, see docs/studies.md
    epsilon: {start: 1.0, end: 0.05, decay_frames: 24000000}
  decentral_q:
    alpha: 0.1
    gamma: 0.99
    epsilon: {start: 1.0, end: 0.05, decay_frames: 24000000}
  independent_q:
    alpha: 0.1
    gamma: 0.99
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
# Function approximation learns from fewer, smaller batches (issue: Sutton & Barto ch. 9-11).
train_per_agent:
  dqn: {envs: 256, total_frames: 7000000}
  idqn: {envs: 256, total_frames: 7000000}
  vdn: {envs: 256, total_frames: 7000000}
  qmix: {envs: 256, total_frames: 7000000}
