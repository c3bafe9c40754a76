"""The learners, all behind one interface (`learning.agents.base.Agent`).

`make_agent(name, board, seed, **params)` builds one by name; `AGENTS` lists them. Names
take `-` or `_` alike (the issue writes `sarsa-lambda`).
"""

from __future__ import annotations

from typing import Any

from learning.agents.base import Agent, AgentStateError
from learning.agents.dyna_q import DynaQAgent
from learning.agents.factored import FactoredAgent
from learning.agents.predictive import PredictiveAgent
from learning.agents.q_learning import QLearningAgent
from learning.agents.sarsa import SarsaAgent
from learning.agents.sarsa_lambda import SarsaLambdaAgent
from learning.agents.structure import StructureAgent
from learning.board import Board

AGENTS: dict[str, type[Agent]] = {
    cls.name: cls
    for cls in (
        SarsaAgent,
        SarsaLambdaAgent,
        QLearningAgent,
        DynaQAgent,
        PredictiveAgent,
        FactoredAgent,
        StructureAgent,
    )
}


class UnknownAgentError(ValueError):
    """An agent name that is not in AGENTS."""


def agent_class(name: str) -> type[Agent]:
    key = name.strip().lower().replace("-", "_")
    if key not in AGENTS:
        raise UnknownAgentError(f"unknown agent {name!r}; choose from {', '.join(AGENTS)}")
    return AGENTS[key]


def make_agent(name: str, board: Board, seed: int, **params: Any) -> Agent:
    return agent_class(name)(board, seed, **params)


__all__ = ["AGENTS", "Agent", "AgentStateError", "UnknownAgentError", "agent_class", "make_agent"]
