"""The one exception an agent's misbehaviour turns into, so runners can record it per trial."""

from __future__ import annotations


class AgentError(Exception):
    """An agent that cannot be found, built, or whose action cannot be used; names the agent."""

    def __init__(self, agent: str, message: str):
        self.agent = agent
        self.message = message
        super().__init__(f"agent '{agent}': {message}")
