"""Agents by name, with lazy ``"module:attr"`` targets; user agents as ``module:Class`` (a module
importable from the current folder or the path) or ``path/to/file.py:Class``. Plugins register
agents by name through the ``navsafe.agents`` entry-point group (docs/agents.md).

``--agent-arg KEY=VALUE`` pairs (:func:`parse_agent_args`, the one parser of every command) reach
the agent's constructor converted to the types its annotations or defaults name (``int``,
``float``, ``bool``; anything else, or a union with ``str``, stays a string, as the recorded run
configuration keeps them).
"""

from __future__ import annotations

import difflib
import hashlib
import importlib
import importlib.util
import inspect
import os
import sys
import typing
from pathlib import Path
from typing import Any

from navsafe.agents.base import Agent, AgentError
from navsafe.errors import NavsafeError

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
    module_name, _, attr = target.rpartition(":")
    if not module_name or not attr:
        raise AgentError(f"agent {name_or_target!r}: expected NAME, module:Class or path/to/file.py:Class")
    module = _import_target(name_or_target, module_name)
    try:
        factory = getattr(module, attr)
    except AttributeError:
        raise AgentError(f"agent {name_or_target!r}: module {module_name!r} has no attribute {attr!r}") from None
    kwargs = convert_agent_args(factory, kwargs, name_or_target)
    unknown, takes = _unknown_options(factory, kwargs)
    if unknown:
        raise AgentError(f"agent {name_or_target!r}: does not take the option(s) {', '.join(unknown)} (it takes "
                         f"{', '.join(takes) or 'no options'})")
    try:
        agent = factory(**kwargs)
    except NavsafeError:
        raise
    except Exception as exc:
        if getattr(factory, "__module__", "").split(".")[0] in _OURS:
            raise  # a bug of ours: shown as one
        raise AgentError(f"agent {name_or_target!r}: its constructor raised {type(exc).__name__}: {exc}") from exc
    missing = [m for m in ("name", "get_sensor_config", "initialize", "compute_trajectory") if not hasattr(agent, m)]
    if missing:
        raise AgentError(f"agent {name_or_target!r}: {type(agent).__name__} lacks {', '.join(missing)}")
    if not hasattr(agent, "requires_scene"):
        try:
            agent.requires_scene = False  # type: ignore[attr-defined]
        except AttributeError:
            pass
    return agent


#: the packages whose agents' failures are navsafe's bugs (a user's agent failing is the user's)
_OURS = ("navsafe", "centaur", "curation", "leaderboard")


def _unknown_options(factory: Any, kwargs: dict[str, Any]) -> tuple[list[str], list[str]]:
    """(options ``factory`` does not take, the options it takes); none unknown when it takes
    ``**kwargs`` or its signature cannot be read."""
    try:
        params = inspect.signature(factory).parameters
    except (TypeError, ValueError):
        return [], []
    if any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values()):
        return [], []
    takes = [n for n, p in params.items() if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)]
    return sorted(set(kwargs) - set(takes)), takes


def parse_agent_args(pairs: list[str] | None) -> dict[str, str]:
    """``["checkpoint=DIR", "device=cpu"]`` -> ``{"checkpoint": "DIR", "device": "cpu"}`` (values
    stay strings here: :func:`load_agent` converts them by the constructor's annotations). A pair
    without ``=``, an empty key or a repeated key is an error."""
    out: dict[str, str] = {}
    for pair in pairs or []:
        key, sep, value = pair.partition("=")
        if not sep or not key.strip():
            raise NavsafeError(f"--agent-arg {pair!r}: expected KEY=VALUE")
        if key.strip() in out:
            raise NavsafeError(f"--agent-arg: {key.strip()!r} given twice")
        out[key.strip()] = value
    return out


def _import_target(name: str, module_name: str):
    """The module of a target: a file (``.py`` path) or a module importable from the current
    folder or ``sys.path`` (the current folder first, as ``python -m`` would)."""
    if module_name.endswith(".py") or os.sep in module_name or "/" in module_name:
        path = Path(module_name).expanduser()
        if not path.is_file():
            raise AgentError(f"agent {name!r}: no such file {path}")
        path = path.resolve()
        unique = f"navsafe_agent_{path.stem}_{hashlib.sha256(str(path).encode()).hexdigest()[:8]}"
        if unique in sys.modules:
            return sys.modules[unique]
        folder = str(path.parent)
        if folder not in sys.path:  # the file's own imports of its siblings
            sys.path.insert(0, folder)
        spec = importlib.util.spec_from_file_location(unique, path)
        module = importlib.util.module_from_spec(spec)  # type: ignore[arg-type]
        sys.modules[unique] = module
        try:
            spec.loader.exec_module(module)  # type: ignore[union-attr]
        except ImportError as exc:
            del sys.modules[unique]
            raise AgentError(f"agent {name!r}: {path} cannot import {exc.name or exc} ({exc})") from None
        except Exception:
            del sys.modules[unique]
            raise
        return module
    cwd = os.getcwd()
    if cwd not in sys.path and "" not in sys.path:
        sys.path.insert(0, cwd)
    try:
        return importlib.import_module(module_name)
    except ImportError as exc:
        raise AgentError(f"agent {name!r}: cannot import module {module_name!r} ({exc}; looked in the current folder "
                         f"{cwd} and sys.path; or give path/to/file.py:Class)") from None


_TRUE, _FALSE = ("1", "true", "yes", "on"), ("0", "false", "no", "off")


def _scalar_type(annotation: Any, default: Any) -> type | None:
    """``int`` / ``float`` / ``bool`` when the annotation (or, without one, the default) says so
    unambiguously; None (keep the string) otherwise, e.g. for ``str | float``."""
    if annotation is inspect.Parameter.empty or annotation is Any:
        return type(default) if type(default) in (int, float, bool) else None
    args = typing.get_args(annotation)
    if args:  # a union (Optional[int], int | None): one scalar besides None, no str
        options = [a for a in args if a is not type(None)]
        if len(options) == 1 and options[0] in (int, float, bool):
            return options[0]
        return None
    return annotation if annotation in (int, float, bool) else None


def convert_agent_args(factory: Any, kwargs: dict[str, Any], name: str = "") -> dict[str, Any]:
    """``kwargs`` with string values converted to the scalar types of ``factory``'s parameters
    (:func:`_scalar_type`); one-line :class:`AgentError` naming the option when a value does not
    convert."""
    try:
        target = factory.__init__ if inspect.isclass(factory) else factory
        sig = inspect.signature(factory)
        try:
            hints = typing.get_type_hints(target)
        except Exception:  # noqa: BLE001 - unresolvable annotations: fall back to the defaults
            hints = {}
    except (TypeError, ValueError):
        return dict(kwargs)
    out = dict(kwargs)
    for key, value in kwargs.items():
        param = sig.parameters.get(key)
        if param is None or not isinstance(value, str):
            continue
        kind = _scalar_type(hints.get(key, param.annotation if not isinstance(param.annotation, str)
                                      else inspect.Parameter.empty), param.default)
        if kind is None:
            continue
        v = value.strip()
        try:
            if kind is bool:
                if v.lower() not in _TRUE + _FALSE:
                    raise ValueError
                out[key] = v.lower() in _TRUE
            else:
                out[key] = kind(v)
        except ValueError:
            raise AgentError(f"agent {name!r}: --agent-arg {key}={value!r}: expected {kind.__name__}") from None
    return out
