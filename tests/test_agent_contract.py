"""A learner owns its contract: its config class, what it cannot handle, its capabilities.

The registry (``deepnoma.agents.AGENTS``) and the config schema's learner sections
(``deepnoma.config.sections``) name the same learners; each learner's ``check`` gives the
messages ``train.py`` prints; ``has_joint_q`` is declared by exactly the learners that implement
``joint_q``; and a learner defined here, outside the package, shows what adding one takes: its
class and one ``register_agent`` call, after which it is configured and trained like any other.
"""

from __future__ import annotations

from typing import Any, ClassVar, Literal

import pytest
import torch
import yaml
from pydantic import BaseModel, ConfigDict, Field
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

import deepnoma.agents as agents
from deepnoma.agents import (
    AGENTS,
    DQN,
    IDQN,
    LEARNERS,
    DeepQLearner,
    GreedyPolicy,
    LinearSarsa,
    SeedLearner,
    make_agent,
    register_agent,
    trainability_problems,
    unregister_agent,
)
from deepnoma.config import Config, ConfigError, load_config
from deepnoma.config.schema import (
    DqnConfig,
    IdqnConfig,
    LinearSarsaConfig,
    ScenarioConfig,
    TrainConfig,
)
from deepnoma.config.sections import (
    agent_names,
    agent_sections,
    register_agent_section,
    unregister_agent_section,
)
from deepnoma.envs import UavNomaEnv
from deepnoma.envs.simulator import NomaSimulator
from deepnoma.policies import MaskedRandomPolicy

JOINT_TABLE_LEARNERS = {
    "central_q",
    "decentral_q",
    "independent_q",
    "linear_sarsa",
    "linear_q",
    "greedy_gq",
}


# ----------------------------------------------------------------------------- registry vs schema
def test_every_learner_declares_its_name_and_config_section():
    assert AGENTS == {cls.name: cls for cls in LEARNERS}
    assert set(agent_names()) == {cls.name for cls in LEARNERS}
    sections = Config().agents
    for name, cls in AGENTS.items():
        assert cls.name == name
        assert agent_sections()[name] is cls.config_class, name
        assert type(getattr(sections, name)) is cls.config_class, name


def test_register_agent_refuses_a_broken_contract(monkeypatch):
    from deepnoma.agents import registry

    monkeypatch.setattr(registry, "AGENTS", dict(AGENTS))  # the registry's own dict
    with pytest.raises(TypeError, match="DeepQLearner is not a concrete"):
        register_agent(DeepQLearner)

    class Taken(IDQN):
        name: ClassVar[str] = "vdn"

    with pytest.raises(ValueError, match=r"agent name 'vdn' of .*Taken is taken by VDN"):
        register_agent(Taken)

    class WrongSection(DQN):
        config_class: ClassVar[type[BaseModel]] = IdqnConfig

    del registry.AGENTS["dqn"]
    with pytest.raises(
        TypeError,
        match=r"config_class is IdqnConfig, but the config section agents\.dqn is DqnConfig: "
        "make them the same, or choose another name",
    ):
        register_agent(WrongSection)
    assert "dqn" not in registry.AGENTS
    register_agent(DQN)  # the real one fits its section again
    assert registry.AGENTS["dqn"] is DQN


# ----------------------------------------------------------------------------- check()
def _problems(agent: str, preset: str, *overrides: str) -> list[str]:
    return trainability_problems(load_config(preset, [f"agent={agent}", *overrides]))


def test_central_q_refuses_a_joint_table_above_max_table_mib():
    assert _problems("central_q", "n4_uav") == [
        "agent=central_q needs a joint table of 1.05e+14 entries (400,000,000 MiB) for 4 UAVs "
        "on 40x20, above train.max_table_mib=2048: use agent=decentral_q"
    ]
    # paper_2uav: 200^2 joint states x 4^2 joint actions x 4 bytes = 2.44 MiB.
    assert _problems("central_q", "paper_2uav", "train.max_table_mib=2.4") == [
        "agent=central_q needs a joint table of 6.4e+05 entries (2 MiB) for 2 UAVs on 20x10, "
        "above train.max_table_mib=2.4: use agent=decentral_q"
    ]
    assert _problems("central_q", "paper_2uav", "train.max_table_mib=2.45") == []
    for per_uav in ("decentral_q", "independent_q"):
        assert _problems(per_uav, "paper_2uav", "train.max_table_mib=2.4") == [], per_uav


def test_joint_action_learners_refuse_five_uavs_with_the_old_messages():
    train = TrainConfig()
    five = ScenarioConfig(n_uavs=5)
    assert DQN.check(five, DqnConfig(), train) == [
        "agent=dqn needs 4^5 = 1024 joint-action outputs, above 256 (N <= 4): use agent=idqn, "
        "vdn or qmix"
    ]
    assert LinearSarsa.check(five, LinearSarsaConfig(), train) == [
        "agent=linear_sarsa keeps one weight vector per joint action: 4^5 = 1024, above 625 "
        "(N <= 4): use agent=decentral_q, idqn, vdn or qmix"
    ]
    # The limits themselves are accepted: 4^4 outputs, 5^4 joint actions (hover).
    assert DQN.check(ScenarioConfig(n_uavs=4), DqnConfig(), train) == []
    assert LinearSarsa.check(ScenarioConfig(n_uavs=4, hover=True), LinearSarsaConfig(), train) == []
    assert IDQN.check(five, IdqnConfig(), train) == []


@pytest.mark.parametrize("agent", ["vdn", "qmix"])
def test_value_factorization_refuses_one_uav_and_comes_before_scenario_problems(agent):
    message = (
        f"agent={agent} factorizes a team value over several UAVs; with scenario.n_uavs=1 there "
        "is nothing to factorize: use agent=dqn (or idqn) for one UAV, or set scenario.n_uavs >= 2"
    )
    assert _problems(agent, "tiny_1uav") == [message]
    cfg = load_config("tiny_1uav", [f"agent={agent}", "scenario.test_start=null"])
    both = [
        message,
        "scenario.test_start is null: the test scenario needs start cells, e.g. "
        "scenario.test_start=[[20,5],[20,6]]",
    ]
    assert trainability_problems(cfg) == both
    assert _problems(agent, "tiny_2uav") == []


def test_make_agent_refuses_what_check_refuses():
    cfg = load_config("tiny_1uav", ["agent=vdn"])
    with pytest.raises(ConfigError, match=r"cannot build agent=vdn:\n  agent=vdn factorizes"):
        make_agent(cfg, NomaSimulator(cfg.scenario, batch_size=1), seed=0)


# ----------------------------------------------------------------------------- capabilities
def test_has_joint_q_is_declared_by_the_joint_table_learners_and_holds():
    assert {name for name, cls in AGENTS.items() if cls.has_joint_q} == JOINT_TABLE_LEARNERS
    for name in sorted(AGENTS):
        cfg = load_config("tiny_2uav", [f"agent={name}"])
        sim = NomaSimulator(cfg.scenario, batch_size=1)
        agent = make_agent(cfg, sim, seed=0)
        if agent.has_joint_q:
            q = agent.joint_q()
            assert q.shape == (sim.n_cells**sim.n_uavs, sim.n_actions**sim.n_uavs), name
        else:
            with pytest.raises(NotImplementedError, match=f"agent={name} declares no joint Q"):
                agent.joint_q()


def test_a_capability_must_be_declared_and_implemented_together():
    with pytest.raises(TypeError, match="implements joint_q but declares has_joint_q=False"):

        class Undeclared(IDQN):
            def joint_q(self) -> torch.Tensor:
                return torch.zeros(1, 1)

    claim = "does not implement joint_q but declares has_joint_q=True"
    with pytest.raises(TypeError, match=claim):

        class Unimplemented(IDQN):
            has_joint_q: ClassVar[bool] = True


# ----------------------------------------------------------------------------- a new learner
class RandomWalkConfig(BaseModel):
    """A learner's config section: frozen and strict like the built-in ones."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)
    max_uavs: int = Field(4, gt=0)


class RandomWalk(SeedLearner):
    """Every UAV moves uniformly among its allowed moves, from its own generator; learns nothing.

    It counts the env steps it was given to learn from, which shows the trainer fed it.
    """

    name: ClassVar[str] = "random_walk"
    config_class: ClassVar[type[BaseModel]] = RandomWalkConfig
    learns: ClassVar[bool] = False

    @classmethod
    def check(cls, scenario: ScenarioConfig, cfg: BaseModel, train: TrainConfig) -> list[str]:
        assert isinstance(cfg, RandomWalkConfig)
        if scenario.n_uavs <= cfg.max_uavs:
            return []
        return [
            f"agent={cls.name} walks at most agents.{cls.name}.max_uavs={cfg.max_uavs} UAVs, "
            f"scenario.n_uavs={scenario.n_uavs}: raise max_uavs"
        ]

    def __init__(self, cfg: RandomWalkConfig, sim: NomaSimulator, seed: int) -> None:
        self.cfg = cfg
        self.policy = MaskedRandomPolicy(seed, sim.device)
        self.frames = 0

    def set_progress(self, frames: int) -> dict[str, float]:
        # It always explores. The trainer's progress bar reads "epsilon" from every learner
        # (deepnoma/training/trainer.py), so a learner without one must still report it.
        return {"epsilon": 1.0}

    def update(self, batch: TensorDictBase) -> dict[str, float]:
        self.frames += batch.numel()
        return {}

    def greedy_policy(self) -> TensorDictModuleBase:
        # The first allowed move of each UAV: deterministic, as an evaluation policy must be.
        mask = ("agents", "action_mask")
        return GreedyPolicy(lambda td: td.get(mask).int().argmax(-1), [mask])

    def state_dict(self) -> dict[str, Any]:
        return {"generator": self.policy.generator.get_state(), "frames": self.frames}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.policy.generator.set_state(state["generator"])
        self.frames = state["frames"]


@pytest.fixture
def random_walk() -> Any:
    """RandomWalk registered, with one call, for one test only: no other test sees it."""
    register_agent(RandomWalk)
    yield RandomWalk
    unregister_agent(RandomWalk.name)


def test_a_learner_defined_outside_the_package_is_one_class():
    """Its class is the whole learner: its check, its own generator and its state."""
    scenario = load_config("tiny_2uav").scenario
    assert RandomWalk.check(scenario, RandomWalkConfig(), TrainConfig()) == []
    assert RandomWalk.check(ScenarioConfig(n_uavs=5), RandomWalkConfig(), TrainConfig()) == [
        "agent=random_walk walks at most agents.random_walk.max_uavs=4 UAVs, "
        "scenario.n_uavs=5: raise max_uavs"
    ]
    env = UavNomaEnv(scenario, batch_size=8, seed=0)
    walker = RandomWalk(RandomWalkConfig(), env.sim, seed=3)
    rollout = env.rollout(6, walker.policy)
    chosen = rollout["agents", "action"].unsqueeze(-1)
    assert rollout["agents", "action_mask"].gather(-1, chosen).all()
    # Its own generator is its whole state: restored, it draws the same moves again.
    td, state = env.reset(), walker.state_dict()
    first = walker.policy(td.clone())["agents", "action"]
    walker.load_state_dict(state)
    assert torch.equal(walker.policy(td.clone())["agents", "action"], first)


_TINY_RUN = [
    "agent=random_walk",
    "train.total_frames=2400",
    "train.envs=8",
    "train.steps_per_batch=10",
    "train.progress=false",
    "train.eval_every=0",
    "eval.draws=4",
]


def test_a_registered_learner_trains_and_evaluates_from_the_config(random_walk, tmp_path):
    from deepnoma.training.run_dir import RunDir
    from deepnoma.training.trainer import Trainer

    # Its section exists with its defaults, and its own hyper-parameter is a config key.
    assert load_config("tiny_2uav", _TINY_RUN).agent_config == RandomWalkConfig()
    refused = load_config("tiny_2uav", [*_TINY_RUN, "agents.random_walk.max_uavs=1"])
    assert trainability_problems(refused) == [
        "agent=random_walk walks at most agents.random_walk.max_uavs=1 UAVs, "
        "scenario.n_uavs=2: raise max_uavs"
    ]
    cfg = load_config("tiny_2uav", [*_TINY_RUN, "agents.random_walk.max_uavs=2"])
    assert cfg.agents.random_walk == cfg.agent_config == RandomWalkConfig(max_uavs=2)
    assert Config.model_validate(cfg.model_dump()) == cfg
    assert trainability_problems(cfg) == []

    trainer = Trainer(cfg, tmp_path / "run")
    metrics = trainer.run()
    assert trainer.agent.members[0].frames == 2400  # every batch reached its update
    assert metrics["test_steady_sum_rate"] > 0
    saved = yaml.safe_load((tmp_path / "run" / "config.yaml").read_text())
    assert saved["agent"] == "random_walk"
    assert saved["agents"] == {"random_walk": {"max_uavs": 2}}  # its section only
    with RunDir.open(tmp_path / "run") as run:
        assert run.read_config() == cfg


def test_a_registered_learners_section_is_validated_like_a_built_in_one(random_walk, tmp_path):
    def error(*overrides: str) -> str:
        with pytest.raises(ConfigError) as err:
            load_config("tiny_2uav", list(overrides))
        return str(err.value)

    assert (
        "agents.random_walk.max_uav: unknown key; did you mean 'max_uavs'? allowed keys here: "
        "max_uavs"
    ) in error("agent=random_walk", "agents.random_walk.max_uav=2")
    assert "agents.random_walk.max_uavs = 0: Input should be greater than 0" in error(
        "agents.random_walk.max_uavs=0"
    )
    assert "agents.random_wak: unknown key; did you mean 'random_walk'?" in error(
        "agents.random_wak.max_uavs=2"
    )
    assert "agent='random_wak' is not a registered learner; did you mean 'random_walk'?" in error(
        "agent=random_wak"
    )
    # A preset may give it a budget of its own, as for a built-in learner.
    (tmp_path / "p.yaml").write_text("train_per_agent:\n  random_walk: {envs: 8}\n")
    assert load_config("p", ["agent=random_walk"], config_dir=tmp_path).train.envs == 8
    assert load_config("p", config_dir=tmp_path).train.envs == 256


def test_step_by_step_mode_is_a_declared_capability_of_a_section():
    """A section runs sequentially only if it declares ``SequentialMode``; a field is not enough."""
    from deepnoma.config.sections import SequentialMode

    class Stepwise(RandomWalkConfig, SequentialMode):
        mode: Literal["batched", "sequential"] = "batched"

    class Undeclared(RandomWalkConfig):
        mode: Literal["batched", "sequential"] = "batched"

    for name, section in (("stepwise", Stepwise), ("undeclared", Undeclared)):
        register_agent_section(name, section)
    try:
        seq = ["agent=stepwise", "agents.stepwise.mode=sequential", "train.envs=1"]
        cfg = load_config("tiny_2uav", [*seq, "train.steps_per_batch=7"])
        # A sequential batch is T slots of one copy, each updated on at once (steps 2.c.i-vii).
        assert cfg.sequential and cfg.steps_per_batch == 7 and cfg.frames_per_batch == 7
        with pytest.raises(ConfigError, match=r"agents\.stepwise\.mode=sequential runs one copy"):
            load_config("tiny_2uav", [*seq[:2], "train.envs=4"])
        other = ["agent=undeclared", "agents.undeclared.mode=sequential", "train.envs=4"]
        cfg = load_config("tiny_2uav", [*other, "train.steps_per_batch=7"])
        assert not cfg.sequential and cfg.steps_per_batch == 7
        built_in = load_config("tiny_2uav", ["agent=dqn"])
        assert not built_in.sequential
    finally:
        for name in ("stepwise", "undeclared"):
            unregister_agent_section(name)


def test_train_py_help_lists_the_registered_learners(random_walk):
    from deepnoma.commands.train import usage

    text = " ".join(usage().split())  # as one line, whatever the wrapping
    assert "agent=NAME a registered learner: " + " | ".join(AGENTS) + " (default" in text
    assert "random_walk" in text.split("agent=NAME a registered learner: ")[1].split("(default")[0]
    assert "{learners}" not in text and "{presets}" not in text and "tiny_2uav_low" in text


def test_a_registration_ends_with_its_fixture():
    """After the tests above, random_walk is neither a learner nor a config section."""
    assert "random_walk" not in AGENTS and "random_walk" not in agent_sections()
    with pytest.raises(ConfigError, match=r"agent='random_walk' is not a registered learner; "):
        load_config("tiny_2uav", ["agent=random_walk"])
    with pytest.raises(
        ConfigError, match=r"agents\.random_walk: unknown key; the registered learners: central_q"
    ):
        load_config("tiny_2uav", ["agents.random_walk.max_uavs=2"])
    with pytest.raises(KeyError, match="agent=random_walk is not a registered learner"):
        unregister_agent("random_walk")


def test_register_agent_refuses_a_section_that_is_not_a_strict_default_model():
    class Loose(BaseModel):
        steps: int = 1

    class LooseWalk(RandomWalk):
        name: ClassVar[str] = "loose_walk"
        config_class: ClassVar[type[BaseModel]] = Loose

    with pytest.raises(TypeError, match=r"agents\.loose_walk: .*Loose must refuse unknown keys"):
        register_agent(LooseWalk)

    class Undefaulted(RandomWalkConfig):
        steps: int

    class UndefaultedWalk(RandomWalk):
        name: ClassVar[str] = "undefaulted_walk"
        config_class: ClassVar[type[BaseModel]] = Undefaulted

    with pytest.raises(TypeError, match=r"Undefaulted\(\) fails \(steps\): give every field"):
        register_agent(UndefaultedWalk)
    for name in ("loose_walk", "undefaulted_walk"):  # a refused learner leaves no trace
        assert name not in AGENTS and name not in agent_sections()


def test_a_section_without_a_learner_validates_but_cannot_train():
    register_agent_section("orphan", RandomWalkConfig)
    try:
        cfg = load_config("tiny_2uav", ["agent=orphan"])
        assert cfg.agent_config == RandomWalkConfig()
        message = (
            "agent=orphan has a config section but no learner: register its class with "
            "deepnoma.agents.register_agent"
        )
        assert trainability_problems(cfg) == [message, *cfg.scenario_problems()]
        with pytest.raises(ConfigError, match=message):
            make_agent(cfg, NomaSimulator(cfg.scenario, batch_size=1), seed=0)
    finally:
        unregister_agent_section("orphan")


@pytest.mark.parametrize("name", sorted(agents.AGENTS))
def test_every_learner_keeps_its_tensors_on_the_envs_device(name):
    # A learner must make every tensor on its simulator's device (runtime.device=cuda puts the
    # env on the card). Built and run with "meta" as the default device, any tensor made
    # without an explicit device lands on meta and the first op mixing it with the env's CPU
    # tensors fails: the CPU stand-in for a CUDA run.
    from deepnoma.training.trainer import make_training_env, probed_collector

    cfg = load_config("paper_2uav", [f"agent={name}", "train.envs=8"])
    env = make_training_env(cfg, 0, torch.device("cpu"))
    collector = probed_collector(env, agents.make_agent(cfg, env.sim, 1).policy, 8 * 4, [])
    it = iter(collector)
    batches = [next(it).clone(), next(it).clone()]
    collector.shutdown()
    td = env.reset()
    with torch.device("meta"):
        agent = agents.make_agent(cfg, env.sim, 1)
        agent.set_progress(0)
        action = agent.policy(td.clone()).get(("agents", "action"))
        for batch in batches:
            agent.update(batch)
        greedy = agent.greedy_policy()(td.clone()).get(("agents", "action"))
    assert action.device.type == greedy.device.type == "cpu"


def test_a_learner_whose_policy_reads_an_undeclared_key_is_refused_before_training(tmp_path):
    from deepnoma.training.trainer import Trainer

    class NarrowCentral(agents.CentralQ):
        name: ClassVar[str] = "narrow_central"
        reads: ClassVar[tuple[tuple[str, ...], ...] | None] = (("agents", "action_mask"),)

    register_agent(NarrowCentral)
    try:
        cfg = load_config("tiny_2uav", ["agent=narrow_central"])
        with pytest.raises(ConfigError, match=r"reads \('joint_index',\), which its training env"):
            Trainer(cfg, tmp_path / "run")
        assert not (tmp_path / "run").exists()  # nothing was written
    finally:
        unregister_agent(NarrowCentral.name)
