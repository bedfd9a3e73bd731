"""Non-learning reference methods: the paper's optimization baseline and exact oracles.

* ``optimization`` — the conventional optimization of section II-B-2 (eqs. 10-16): one UAV per
  cluster at the cell of highest expected gain, serving fixed user sets.
* ``sum_rate`` — the building block of every oracle: ``expected_sum_rate``, the expected eq. (7)
  reward of UAVs parked at given cells, by Monte Carlo on common random draws.
* ``static`` — the best fixed placement under the real association (eqs. 7, 9).
* ``value_iteration`` — the optimal policy of the centralized joint MDP (small N).

Every reward is computed by ``deepnoma.physics.evaluate``.
"""

from deepnoma.oracles.optimization import (
    OptimizationPlacement,
    cluster_owner,
    optimization_expected_sum_rate,
    optimization_placement,
    optimization_sum_rate,
)
from deepnoma.oracles.static import (
    StaticPlacement,
    distinct_placements,
    n_placements,
    oracle_static,
)
from deepnoma.oracles.sum_rate import (
    as_simulator,
    central_rewards,
    default_draws,
    expected_sum_rate,
    sum_rate_moments,
)
from deepnoma.oracles.value_iteration import (
    GreedyTrajectory,
    JointMDPSolution,
    compare_policy_to_optimal,
    compare_to_optimal,
    joint_states,
    joint_transitions,
    oracle_vi,
    policy_value,
)

__all__ = [
    "GreedyTrajectory",
    "JointMDPSolution",
    "OptimizationPlacement",
    "StaticPlacement",
    "as_simulator",
    "central_rewards",
    "cluster_owner",
    "compare_policy_to_optimal",
    "compare_to_optimal",
    "default_draws",
    "distinct_placements",
    "expected_sum_rate",
    "joint_states",
    "joint_transitions",
    "n_placements",
    "optimization_expected_sum_rate",
    "optimization_placement",
    "optimization_sum_rate",
    "oracle_static",
    "oracle_vi",
    "policy_value",
    "sum_rate_moments",
]
