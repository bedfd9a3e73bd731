"""Non-learning reference methods: the paper's optimization baseline and exact oracles.

* ``optimization`` — the conventional optimization of section II-B-2 (eqs. 10-16): one UAV per
  cluster at the cell of highest expected gain, serving fixed user sets.
* ``sum_rate`` — the building block of every oracle: ``expected_sum_rate``, the expected eq. (7)
  reward of UAVs parked at given cells, by Monte Carlo on common random draws.
* ``static`` — the best fixed placement under the real association (eqs. 7, 9).
* ``value_iteration`` — the optimal policy of the centralized joint MDP (small N).
* ``bound`` — ``per_slot_bound`` (exhaustive) and ``even_split_bound`` (loose, for large
  grids): labelled upper bounds where the others are not exact.

The oracles are exact for static users and a deterministic mean channel (free space or
line-of-sight); for moving or time-varying users or small-scale fading they refuse with a
``ConfigError`` naming the model (``require_exact``), and the bounds stand in for them.

Every reward is computed by ``deepnoma.physics``: eq. (9) on the scenario's
``physics.GainPath`` (the rule the simulator steps on), eq. (7) by ``physics.central_served``.
"""

from deepnoma.oracles.bound import (
    BOUND_LABEL,
    EVEN_SPLIT_LABEL,
    PerSlotBound,
    even_split_bound,
    per_slot_bound,
)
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
    exactness_problems,
    expected_sum_rate,
    require_exact,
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
    "BOUND_LABEL",
    "EVEN_SPLIT_LABEL",
    "GreedyTrajectory",
    "JointMDPSolution",
    "OptimizationPlacement",
    "PerSlotBound",
    "StaticPlacement",
    "as_simulator",
    "central_rewards",
    "cluster_owner",
    "compare_policy_to_optimal",
    "compare_to_optimal",
    "default_draws",
    "distinct_placements",
    "even_split_bound",
    "exactness_problems",
    "expected_sum_rate",
    "joint_states",
    "joint_transitions",
    "n_placements",
    "optimization_expected_sum_rate",
    "optimization_placement",
    "optimization_sum_rate",
    "oracle_static",
    "oracle_vi",
    "per_slot_bound",
    "policy_value",
    "require_exact",
    "sum_rate_moments",
]
