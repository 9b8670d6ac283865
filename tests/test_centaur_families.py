"""The model-family registry: one entry per trainable model, read by the training loop and reproduce."""

from __future__ import annotations

import pytest

from centaur.families import FAMILIES, family
from centaur.train import MODELS, REGRESSION_MODELS, _loss_parts
from navsafe.agents.registry import available_agents


def test_every_family_names_a_registered_planner_and_its_ttt_agent():
    agents = set(available_agents())
    assert MODELS == tuple(FAMILIES) == ("hydra", "ego_status_mlp", "transfuser", "ltf")
    assert REGRESSION_MODELS == ("transfuser", "ltf")
    for name, fam in FAMILIES.items():
        assert fam.name == name and fam.targets in ("required", "average", "none")
        assert fam.planner in agents, name
        assert fam.ttt_agent is None or fam.ttt_agent in agents, name
        assert _loss_parts(name)[-1] == "total"
    assert family("hydra").ttt_agent == "centaur" and family("ego_status_mlp").keys == ("ego", "human")
    with pytest.raises(ValueError, match="--model 'mlp': choose hydra, ego_status_mlp, transfuser, ltf"):
        family("mlp")
