"""The checkpoints shipped with navsafe (navsafe demo --quick plans with them)."""

from __future__ import annotations

import json
import shutil

import pytest
from typer.testing import CliRunner

from centaur import pretrained
from navsafe.agents import load_agent
from navsafe.cli import build_app
from navsafe.errors import NavsafeError


def test_the_shipped_checkpoints_say_how_they_were_made():
    ships = pretrained.shipped()
    assert set(ships) == {"hydra-mini", "ego-mini"}
    for ck in ships.values():
        pretrained.verify(ck)  # every file as recorded
        assert "--seed 0" in ck.command and "--seed 84" in ck.command and "mini" in ck.trained_on
        assert "model.pt" in ck.sha256
        config = json.loads((ck.folder / "config.json").read_text())
        assert config["finished"] and config["model"] == ck.model
        assert "/work/" not in json.dumps(config) and "/tmp/" not in json.dumps(config)  # no machine's paths
    assert "vocab_average.npy" in ships["hydra-mini"].sha256  # Centaur's candidates


def test_copied_checkpoints_are_agents(tmp_path):
    res = CliRunner().invoke(build_app(), ["centaur", "pretrained"])
    assert res.exit_code == 0 and "hydra-mini: hydra" in res.output and "made by: navsafe world generate" in res.output
    for name, agent in (("hydra-mini", "hydra"), ("ego-mini", "ego_status_mlp"), ("hydra-mini", "centaur")):
        folder = tmp_path / name
        res = CliRunner().invoke(build_app(), ["centaur", "pretrained", name, "--out", str(folder)])
        assert res.exit_code == 0, res.output
        load_agent(agent, checkpoint=str(folder)).initialize()
    # a second copy to the same folder keeps it; a folder holding something else is refused
    assert pretrained.copy_pretrained("hydra-mini", tmp_path / "hydra-mini") == tmp_path / "hydra-mini"
    with pytest.raises(NavsafeError, match="is not the shipped checkpoint ego-mini"):
        pretrained.copy_pretrained("ego-mini", tmp_path / "hydra-mini")
    with pytest.raises(NavsafeError, match="no shipped checkpoint 'nope'; shipped: "):
        pretrained.copy_pretrained("nope", tmp_path / "x")


def test_a_changed_shipped_file_is_refused(tmp_path, monkeypatch):
    root = tmp_path / "checkpoints"
    shutil.copytree(pretrained.ROOT, root)
    monkeypatch.setattr(pretrained, "ROOT", root)
    monkeypatch.setattr(pretrained, "SOURCE", root / "SOURCE.json")
    with (root / "ego-mini" / "model.pt").open("ab") as f:
        f.write(b"\0")
    with pytest.raises(NavsafeError, match="ego-mini.*differs from its recorded sha256"):
        pretrained.copy_pretrained("ego-mini", tmp_path / "out")
    assert not (tmp_path / "out").exists()
