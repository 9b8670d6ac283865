"""CLI: navsafe --version, scenes ls / show on a NAVSIM-format sample written by our writers."""

from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from typer.testing import CliRunner

from navsafe.cli import build_app
from navsafe.data.loader import SceneLoader

runner = CliRunner()


@pytest.fixture(scope="module")
def tiny_world(tmp_path_factory) -> Path:
    from navsafe.world.generate import generate_world

    root = tmp_path_factory.mktemp("world") / "w"
    generate_world(root, "tiny", seed=3)
    return root


def test_version():
    result = runner.invoke(build_app(), ["--version"])
    assert result.exit_code == 0 and result.output.startswith("navsafe ")


def test_plugins_are_attached_without_navsafe_importing_them():
    import subprocess
    import sys

    code = "import navsafe, navsafe.cli, sys; print(any(m.split('.')[0] in ('centaur', 'curation', 'leaderboard') for m in sys.modules))"
    assert subprocess.run([sys.executable, "-c", code], capture_output=True, text=True).stdout.strip() == "False"
    result = runner.invoke(build_app(), ["curate", "about"])
    assert result.exit_code == 0 and "curation" in result.output.lower()


def test_written_sample_loads_through_the_loader(tiny_world: Path):
    loader = SceneLoader(tiny_world, "test")
    assert len(loader) > 0
    token = loader.tokens()[0]
    scene = loader.load(token)
    assert scene.map_api is not None and scene.map_api.location == scene.metadata.map_name
    assert scene.get_future_trajectory(8).poses.shape == (8, 3)
    # the human future starts near the ego and moves forward
    assert np.all(np.isfinite(scene.get_future_trajectory(8).poses))


def test_scenes_ls(tiny_world: Path):
    result = runner.invoke(build_app(), ["scenes", "ls", "--data-root", str(tiny_world)])
    assert result.exit_code == 0, result.output
    assert "SYNTHETIC DATA" in result.output and "selected scenes" in result.output


def test_scenes_show_writes_a_png(tiny_world: Path, tmp_path: Path):
    token = SceneLoader(tiny_world, "test").tokens()[5]
    out = tmp_path / "scene.png"
    result = runner.invoke(build_app(), ["scenes", "show", token, "--data-root", str(tiny_world), "--out", str(out)])
    assert result.exit_code == 0, result.output
    with Image.open(out) as img:
        img.load()
        assert img.size[0] > img.size[1] > 300  # BEV + camera side by side


def test_unknown_token_is_one_line_error(tiny_world: Path, tmp_path: Path):
    result = runner.invoke(build_app(), ["scenes", "show", "ffffffffffffffff", "--data-root", str(tiny_world),
                                         "--out", str(tmp_path / "x.png")])
    assert result.exit_code == 1
    assert "ffffffffffffffff" in result.output and "Traceback" not in result.output


def test_missing_data_root_is_one_line_error(tmp_path: Path, monkeypatch):
    monkeypatch.delenv("OPENSCENE_DATA_ROOT", raising=False)
    result = runner.invoke(build_app(), ["scenes", "ls"])
    assert result.exit_code == 1 and "OPENSCENE_DATA_ROOT" in result.output
    result = runner.invoke(build_app(), ["scenes", "ls", "--data-root", str(tmp_path)])
    assert result.exit_code == 1 and "no such log folder" in result.output
