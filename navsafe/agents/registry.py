"""Agents by name, with lazy ``"module:attr"`` targets; user agents as ``module:Class``."""

from __future__ import annotations

import difflib
import importlib
from typing import Any

from navsafe.agents.base import Agent, AgentError

_REGISTRY: dict[str, str] = {
    "constant_velocity": "navsafe.agents.baselines:ConstantVelocityAgent",
    "human": "navsafe.agents.baselines:HumanAgent",
    "pdm_closed": "navsafe.pdms.pdm_closed:PDMClosedAgent",
}


def register_agent(name: str, target: str) -> None:
    """Register ``name`` -> ``"module:attr"`` (a class or factory returning an :class:`Agent`)."""
    if ":" not in target:
        raise AgentError(f"register_agent({name!r}): target must be 'module:attr', got {target!r}")
    _REGISTRY[name] = target


#: other packages contribute agents through this entry-point group (name -> "module:attr"),
#: e.g. centaur's ``hydra`` and ``ego_status_mlp``; navsafe never imports them itself
ENTRY_POINT_GROUP = "navsafe.agents"


def _plugin_agents() -> dict[str, str]:
    from importlib import metadata

    try:
        return {ep.name: ep.value for ep in metadata.entry_points(group=ENTRY_POINT_GROUP)}
    except Exception:  # noqa: BLE001 - broken metadata must not break the built-in agents
        return {}


def _all_agents() -> dict[str, str]:
    return {**_plugin_agents(), **_REGISTRY}


def available_agents() -> list[str]:
    return sorted(_all_agents())


def load_agent(name_or_target: str, **kwargs: Any) -> Agent:
    """Build an agent from a registered name or a ``module:Class`` target.

    Raises:
        AgentError: unknown name (with "did you mean ..."), unimportable module, missing attribute,
            or an object that is not an agent.
    """
    known = _all_agents()
    target = known.get(name_or_target)
    if target is None:
        if ":" not in name_or_target:
            close = difflib.get_close_matches(name_or_target, known, n=3)
            hint = f"; did you mean {', '.join(close)}?" if close else ""
            raise AgentError(
                f"unknown agent {name_or_target!r}{hint} (known: {', '.join(available_agents())}; "
                "or give module:Class)"
            )
        target = name_or_target
    module_name, _, attr = target.partition(":")
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        raise AgentError(f"agent {name_or_target!r}: cannot import module {module_name!r} ({exc})") from None
    try:
        factory = getattr(module, attr)
    except AttributeError:
        raise AgentError(f"agent {name_or_target!r}: module {module_name!r} has no attribute {attr!r}") from None
    try:
        agent = factory(**kwargs)
    except TypeError as exc:
        if kwargs:
            raise AgentError(f"agent {name_or_target!r}: does not take the options {', '.join(sorted(kwargs))} "
                             f"({exc})") from None
        raise
    missing = [m for m in ("name", "get_sensor_config", "initialize", "compute_trajectory") if not hasattr(agent, m)]
    if missing:
        raise AgentError(f"agent {name_or_target!r}: {type(agent).__name__} lacks {', '.join(missing)}")
    if not hasattr(agent, "requires_scene"):
        try:
            agent.requires_scene = False  # type: ignore[attr-defined]
        except AttributeError:
            pass
    return agent
