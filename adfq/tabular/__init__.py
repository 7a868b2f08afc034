"""Tabular agents of thesis chapter 4, batched over seeds, and exact planning for Q*.

`ADFQAgent` (ADFQ and Fast ADFQ through `adfq.core`), `QLearningAgent`,
`DoubleQAgent`, `KTDQAgent` keep [B, S, A] tables for B seeds and update all
seeds with one vectorised step; `policy_iteration` gives the Q* they are
scored against; `first_reward_init` is the author's initial-mean rule;
`loops` holds the experiments' learning and evaluation loops. Nothing here
knows about environments: inputs are tensors, arrays and duck-typed models.
"""

from __future__ import annotations

from adfq.tabular.agents import ADFQAgent, DoubleQAgent, QLearningAgent, TabularAgent
from adfq.tabular.initial import first_reward_init
from adfq.tabular.ktd import KTDQAgent
from adfq.tabular.planning import policy_evaluation, policy_iteration, q_from_values

__all__ = [
    "TabularAgent",
    "ADFQAgent",
    "QLearningAgent",
    "DoubleQAgent",
    "KTDQAgent",
    "policy_iteration",
    "policy_evaluation",
    "q_from_values",
    "first_reward_init",
]
