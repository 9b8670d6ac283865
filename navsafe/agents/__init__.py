"""Agents (planners) behind NAVSIM's AbstractAgent interface, and the registry by name."""

from navsafe.agents.base import Agent, AgentError
from navsafe.agents.registry import available_agents, load_agent, register_agent

__all__ = ["Agent", "AgentError", "available_agents", "load_agent", "register_agent"]
