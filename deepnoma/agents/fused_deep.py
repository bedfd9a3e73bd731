"""K deep Q-learners of one kind trained as one: the seeds' networks as one vmapped ensemble.

``StackedTrainer`` trains K seeds on the K slices of one ``[K * B]`` env batch. With
``train.fuse_networks=true`` a deep learner's K members (``dqn``, ``idqn``, ``vdn``, ``qmix``)
keep their weights, target weights and Adam moments in tensors with a leading seed axis (each
member's own tensors become views of them) and run as one ensemble, the way TorchRL's losses
run critic ensembles: every parametrized layer becomes a ``StackedModule`` that applies the K
parameter sets to the K seeds' inputs with ``torch.vmap``, and the learner's own TorchRL loss,
built again around those networks, computes the K losses of a ``[K, M]`` replay sample in one
forward and one backward pass. Adam and the target update then act once on the stacked tensors,
the gradient clip is taken per member.

What stays each member's own: its replay buffer and its sampling generator, its n-step window,
its reward statistics, its exploration generator and epsilon, its counters. So each member
draws exactly the numbers it draws alone. What differs is rounding: batched matrix products
and reductions can round differently from one seed's, so a member's first update equals its
update alone within float tolerance, not bit for bit (its loss, gradients and Adam moments;
its weights within one Adam step, which divides by a gradient's magnitude), and after that
the runs drift apart like two runs on different hardware (``tests/test_fused_deep.py``).
That is why the fusion is opt-in; without it a stack's deep members update one after
another, bit-identical on CPU to their runs alone.
"""

from __future__ import annotations

import copy
from typing import Any, cast

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import (
    TensorDictModule,
    TensorDictModuleBase,
    TensorDictParams,
    TensorDictSequential,
)
from torch import nn
from torchrl.objectives import ValueEstimators

from deepnoma.agents.base import SeedStack

__all__ = ["FusedDeepQ", "StackedModule", "stack_network"]


def _leaves(td: TensorDictBase) -> dict[Any, torch.Tensor]:
    # Leaves are tensors; items() is typed for sub-tensordicts too (leaves_only=False).
    return cast("dict[Any, torch.Tensor]", dict(td.items(include_nested=True, leaves_only=True)))


class StackedModule(nn.Module):
    """K copies of one module, each with its own parameters, on K inputs at once.

    The parameters are stacked in ``params`` (a ``TensorDictParams`` of batch size ``[K]``,
    what ``TensorDict.from_module`` gives for one copy with a leading seed axis). A call maps
    inputs ``[K, ...]`` to outputs ``[K, ...]``: copy k's parameters on slice k, by
    ``torch.vmap`` over one template of the module (kept out of the module tree, so its own
    parameters are neither trained nor saved).

    Args:
        modules: K modules of one architecture (the members' layers), copied in order.
    """

    def __init__(self, modules: list[nn.Module]) -> None:
        super().__init__()
        self._template = (copy.deepcopy(modules[0]),)
        copies = [TensorDict.from_module(m) for m in modules]
        # torch.stack of TensorDicts is a TensorDict (__torch_function__); torch's stubs say Tensor.
        stacked = torch.stack([c.detach() for c in copies]).contiguous()
        self.params = TensorDictParams(stacked)  # type: ignore[arg-type]
        # Which member tensors each stacked tensor was made from (not module state).
        self.sources: dict[Any, list[torch.Tensor]] = {
            key: [_leaves(c)[key] for c in copies] for key in _leaves(copies[0])
        }
        self._vmapped = torch.vmap(self._one, in_dims=0, randomness="error")

    def _one(self, params: TensorDictBase, *inputs: torch.Tensor) -> Any:
        with params.to_module(self._template[0], preserve_module_state=False):
            return self._template[0](*inputs)

    def forward(self, *inputs: torch.Tensor) -> Any:
        """Inputs ``[K, ...]`` (each seed's on its slice) to the K outputs ``[K, ...]``."""
        return self._vmapped(self.params, *inputs)


def _has_parameters(module: nn.Module) -> bool:
    return next(module.parameters(), None) is not None or next(module.buffers(), None) is not None


def stack_network(networks: list[TensorDictModuleBase]) -> TensorDictModuleBase:
    """The K members' copies of one network as one network on ``[K, ...]`` tensordicts.

    Each ``TensorDictModule`` with parameters becomes one over a ``StackedModule`` (same keys);
    parameter-free modules (masks, the greedy choice, concatenations) act on the stacked
    tensors as they are, shared with the first member.

    Args:
        networks: The members' networks (``TensorDictSequential`` or ``TensorDictModule``
            trees of one architecture), in stacking order.

    Raises:
        TypeError: For a module with parameters that is not a ``TensorDictModule`` (it
            cannot be told which inputs are tensors to map over).
    """
    first = networks[0]
    if isinstance(first, TensorDictSequential):
        # One architecture: every member's network is a TensorDictSequential as the first is.
        sequences = cast("list[TensorDictSequential]", networks)
        return TensorDictSequential(
            *(
                # A TensorDictSequential's children are TensorDictModuleBase (its ModuleList
                # types them Module).
                stack_network([cast("TensorDictModuleBase", net.module[i]) for net in sequences])
                for i in range(len(first.module))
            )
        )
    if not _has_parameters(first):
        return first
    if isinstance(first, TensorDictModule):
        modules = cast("list[TensorDictModule]", networks)  # the same: each is as the first
        # A TensorDictModule's module is typed Callable; one with parameters is an nn.Module.
        return TensorDictModule(
            StackedModule([cast("nn.Module", net.module) for net in modules]),
            in_keys=list(first.in_keys),
            out_keys=list(first.out_keys),
        )
    raise TypeError(
        f"cannot stack {type(first).__name__}: a module with parameters must be a "
        "TensorDictModule (or inside a TensorDictSequential) to run as a vmapped ensemble"
    )


def _unreduced(loss: torch.Tensor, *args: Any, **kwargs: Any) -> torch.Tensor:
    """A TorchRL loss's ``_reduce_loss`` that keeps the per-element losses."""
    return loss


class FusedDeepPolicy(TensorDictModuleBase):
    """The K members' exploring policies as one call on a ``[K * B]`` tensordict.

    The stacked acting network writes every member's greedy action on its ``B`` rows in one
    call; each member's own ``MaskedEGreedy`` then explores on its rows (its generator, its
    epsilon), and the parameter-free decoders run once.

    Args:
        acting: ``stack_network`` of the members' acting networks.
        members: The K learners.
        batch_size: B.
    """

    def __init__(self, acting: TensorDictModuleBase, members: list[Any], batch_size: int):
        super().__init__()
        lead = members[0]
        self.acting = acting
        self.explores = [m.explore for m in members]
        self.decode = list(lead.parts.decode)
        self.k, self.batch_size = len(members), batch_size
        self.in_keys = list(lead.policy.in_keys)
        self.out_keys = list(lead.policy.out_keys)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Write the members' policies' ``out_keys``; returns the same tensordict."""
        view = tensordict.select(*self.in_keys).reshape(self.k, self.batch_size)
        self.acting(view)
        key = self.explores[0].action_key
        actions = []
        for k, explore in enumerate(self.explores):
            actions.append(explore(view[k]).get(key))
        view.set(key, torch.stack(actions))
        for module in self.decode:
            module(view)
        for out in self.out_keys:
            value = view.get(out)
            tensordict.set(out, value.reshape(-1, *value.shape[2:]))
        return tensordict


class FusedDeepQ(SeedStack):
    """K ``DeepQLearner`` members of one class as one vmapped ensemble (see the module).

    Each member's online and target parameters become views of the ensemble's stacked ones
    and its Adam moments views of the ensemble optimizer's, so a member's ``state_dict`` is
    its current state at any time (a checkpoint of member k resumes as an ordinary run).

    Args:
        members: The K learners (restored already, when resuming), in stacking order.
        batch_size: B, each member's env copies.
    """

    def __init__(self, members: list[Any], batch_size: int) -> None:
        super().__init__(members, batch_size)
        # The same list, typed as what it holds (SeedStack types its members SeedLearner).
        # DeepQLearner members, typed loosely: deep_common imports this module, so this one
        # does not import it back (tests/test_layers.py: no import circles, typed ones included).
        self._deep_members: list[Any] = list(self.members)
        self.k = len(members)
        lead = members[0]
        self.cfg = lead.cfg
        networks = [
            stack_network([m.parts.networks[i] for m in members])
            for i in range(len(lead.parts.networks))
        ]
        self.loss = lead.parts.make_loss(*networks)
        self.loss.make_value_estimator(ValueEstimators.TD0, gamma=self.cfg.gamma)
        lead._configure_loss(self.loss)
        # Each member's mean must be over its own rows, so the loss is left unreduced: by an
        # override of this instance's reduction, since QMixerLoss takes the mean whatever
        # its ``reduction`` says.
        self.loss._reduce_loss = _unreduced
        # Its construction copies online into target weights; the members' own targets are
        # copied in below.
        self.target_updater = lead.target_updater_for(self.loss)
        self.target_updater.load_state_dict(lead.target_updater.state_dict())
        self._stacked_from: dict[int, list[torch.Tensor]] = {}
        for net in networks:
            self._record_stacks(net)
        self._alias_members()
        self.params = [p for p in self.loss.parameters() if p.requires_grad]
        self.optimizer = torch.optim.Adam(self.params, lr=self.cfg.lr)
        self._adopt_moments()
        self._restored = False  # a member was restored: adopt its moments before stepping
        self.policy = FusedDeepPolicy(networks[0], members, batch_size)

    def load_state_dict(self, state: dict[str, Any], member: int = 0) -> None:
        """Restore member ``member``; the ensemble takes its moments before its next step.

        The member's weights are views of the ensemble's, so they are restored in place; its
        Adam moments and target-update counter are the member's own objects, which the
        ensemble adopts once every member is restored (at the next update).
        """
        super().load_state_dict(state, member)
        self._restored = True

    def _adopt_restored(self) -> None:
        self.optimizer.state.clear()
        self._adopt_moments()
        self.target_updater.load_state_dict(self._deep_members[0].target_updater.state_dict())
        self._restored = False

    # ------------------------------------------------------------------ wiring the members
    def _record_stacks(self, net: TensorDictModuleBase) -> None:
        """Remember which member tensors each stacked tensor of ``net`` was made from."""
        for module in net.modules():
            if isinstance(module, StackedModule):
                for key, tensor in _leaves(module.params).items():
                    self._stacked_from[id(tensor)] = module.sources[key]

    def _pairs(self, name: str) -> list[tuple[torch.Tensor, list[torch.Tensor]]]:
        """Each stacked tensor of the loss's ``name`` parameters and its members' tensors.

        ``name`` is ``"<network>_params"`` or ``"target_<network>_params"``; a target tensor
        is paired with the members' target tensors of the same online parameter.
        """
        online = name.removeprefix("target_")
        fused_online = _leaves(getattr(self.loss, online))
        fused = _leaves(getattr(self.loss, name))
        pairs = []
        for key, tensor in fused_online.items():
            sources = self._stacked_from[id(tensor)]
            owners = []
            for member, source in zip(self._deep_members, sources, strict=True):
                by_id = {id(t): k for k, t in _leaves(getattr(member.loss, online)).items()}
                owners.append(_leaves(getattr(member.loss, name))[by_id[id(source)]])
            pairs.append((fused[key], owners))
        return pairs

    def _param_names(self) -> list[str]:
        return [
            name
            for name, _ in self.loss.named_children()
            if name.endswith("_params") and not name.startswith("target_")
        ]

    def _alias_members(self) -> None:
        """Make every member's online and target weights views of the stacked ones.

        The online ones were stacked from the members; the targets are copied in first (the
        target updater's construction set them to the online weights).
        """
        with torch.no_grad():
            for name in self._param_names():
                for target in (False, True):
                    for stacked, owners in self._pairs(f"target_{name}" if target else name):
                        for k, owner in enumerate(owners):
                            if target:
                                stacked.data[k].copy_(owner)
                            owner.data = stacked.data[k]

    def _adopt_moments(self) -> None:
        """Start the ensemble's Adam from the members' moments (a resumed stack has some)."""
        members_state = [m.optimizer.state for m in self._deep_members]
        for stacked in self.params:
            sources = self._stacked_from[id(stacked)]
            states = [state.get(p, {}) for state, p in zip(members_state, sources, strict=True)]
            if not states[0]:
                continue
            self.optimizer.state[stacked] = {
                "step": states[0]["step"].clone(),
                "exp_avg": torch.stack([s["exp_avg"] for s in states]),
                "exp_avg_sq": torch.stack([s["exp_avg_sq"] for s in states]),
            }
        self._share_moments()

    def _share_moments(self) -> None:
        """Point each member's Adam state at its slice of the ensemble's."""
        for stacked in self.params:
            state = self.optimizer.state.get(stacked)
            if not state:
                continue
            for k, (member, p) in enumerate(
                zip(self._deep_members, self._stacked_from[id(stacked)], strict=True)
            ):
                member.optimizer.state[p] = {
                    "step": state["step"],
                    "exp_avg": state["exp_avg"][k],
                    "exp_avg_sq": state["exp_avg_sq"][k],
                }

    # ------------------------------------------------------------------ learning
    def _clip(self) -> torch.Tensor:
        """Clip each member's gradient to ``max_grad_norm``; returns the K norms before."""
        grads = [p.grad for p in self.params if p.grad is not None]
        per_tensor = torch.stack(
            [torch.linalg.vector_norm(g.reshape(self.k, -1), dim=1) for g in grads]
        )
        norms = torch.linalg.vector_norm(per_tensor, dim=0)
        coef = (self.cfg.max_grad_norm / (norms + 1e-6)).clamp(max=1.0)
        for g in grads:
            g.mul_(coef.reshape(self.k, *([1] * (g.ndim - 1))))
        return norms

    def update(self, batch: TensorDictBase) -> list[dict[str, float]]:
        """Store each member's rows in its replay, then the K gradient steps as one.

        As ``DeepQLearner.update``: each step samples ``batch_size`` transitions from each
        member's buffer (its own generator), normalizes their rewards with its statistics,
        and takes one Adam step on the K losses with each member's gradient clipped alone.
        """
        cfg, b, k = self.cfg, self.batch_size, self.k
        if self._restored:
            self._adopt_restored()
        metrics: list[dict[str, float]] = []
        for i, member in enumerate(self._deep_members):
            part = batch[i * b : (i + 1) * b]
            member.frames += part.numel()
            member.store(part)
            metrics.append({"replay_size": float(len(member.replay))})
        lead = self._deep_members[0]
        if lead.frames < cfg.learning_starts or len(lead.replay) == 0:
            return metrics
        losses, norms = [], []
        for _ in range(cfg.updates_per_batch):
            sample = torch.stack([m._loss_input(m.replay.sample()) for m in self._deep_members])
            loss = self.loss(sample).get("loss").reshape(k, -1).mean(-1)
            self.optimizer.zero_grad(set_to_none=True)
            loss.sum().backward()
            if cfg.max_grad_norm is not None:
                norms.append(self._clip())
            self.optimizer.step()
            self.target_updater.step()
            losses.append(loss.detach())
        self._share_moments()  # Adam makes its state at its first step (in place after)
        updater = self.target_updater.state_dict()
        mean_loss = torch.stack(losses).mean(0).tolist()
        mean_norm = torch.stack(norms).mean(0).tolist() if norms else None
        for i, member in enumerate(self._deep_members):
            member.gradient_steps += cfg.updates_per_batch
            member.target_updater.load_state_dict(updater)
            m = metrics[i]
            m["loss"] = mean_loss[i]
            if mean_norm is not None:
                m["grad_norm"] = mean_norm[i]
            loc, scale = member.reward_affine()
            m["reward_loc"] = float(loc)
            m["reward_scale"] = float(scale)
            m["gradient_steps"] = float(member.gradient_steps)
        return metrics
