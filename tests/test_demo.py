"""``navsafe demo``'s runner: journal, resume, refusal, failure messages, notes, index page.

The whole demo runs in tests/test_docs_commands.py (docs/getting_started.md's first block, with
``--quick``); here the runner is tested on small steps."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from navsafe import demo
from navsafe.demo import DemoConfig, DemoError, Step, plan, run_demo


def _steps(out: Path, calls: list[str], fail: bool = False) -> list[Step]:
    def note() -> str:
        calls.append("func")
        return "a note"

    return [Step("version", "print the version", ["--version"]),
            Step("inproc", "in-process work", func=note),
            Step("embed", "a step with a note after it", ["--version"], note_after=lambda: "fell back"),
            Step("bad", "a failing step", ["eval", "--agent", "human", "--data-root", str(out / "nowhere"),
                                           "--out", str(out / "r")] if fail else ["--version"])]


def test_runs_journals_and_skips_finished_steps(tmp_path: Path, monkeypatch):
    calls: list[str] = []
    cfg = DemoConfig(out=str(tmp_path / "d"), quick=True)
    monkeypatch.setattr(demo, "plan", lambda c: _steps(tmp_path, calls))
    lines: list[str] = []
    index = run_demo(cfg, echo=lines.append)
    journal = json.loads((tmp_path / "d" / "demo.json").read_text())
    assert list(journal["steps"]) == ["version", "inproc", "embed", "bad"]
    assert journal["steps"]["embed"]["note"] == "fell back" and "navsafe --version" == journal["steps"]["embed"]["command"]
    assert any("[1/4] print the version" in line for line in lines) and calls == ["func"]
    assert (tmp_path / "d" / "logs" / "01_version.log").read_text().startswith("$ navsafe --version")
    assert "navsafe --version" in (tmp_path / "d" / "commands.sh").read_text()
    page = index.read_text()
    assert "SYNTHETIC DATA" in page and "fell back" in page and "print the version" in page
    assert "can score below constant velocity" in page  # --quick says its planners are barely trained
    # again: every step skipped, nothing re-run
    lines.clear()
    run_demo(cfg, echo=lines.append)
    assert calls == ["func"] and sum("skipped" in line for line in lines) == 4
    # other settings in the same folder are refused
    with pytest.raises(DemoError, match="other settings"):
        run_demo(DemoConfig(out=str(tmp_path / "d"), quick=False), echo=lines.append)


def test_a_failing_step_names_its_command_and_log_and_the_rerun_goes_on(tmp_path: Path, monkeypatch):
    calls: list[str] = []
    cfg = DemoConfig(out=str(tmp_path / "d"), quick=True)
    monkeypatch.setattr(demo, "plan", lambda c: _steps(tmp_path, calls, fail=True))
    with pytest.raises(DemoError) as err:
        run_demo(cfg, echo=lambda line: None)
    msg = str(err.value)
    assert "step 4/4 'bad' failed" in msg and "navsafe eval --agent human" in msg and "04_bad.log" in msg
    assert "run the same `navsafe demo` again" in msg
    journal = json.loads((tmp_path / "d" / "demo.json").read_text())
    assert "bad" not in journal["steps"] and "version" in journal["steps"]
    monkeypatch.setattr(demo, "plan", lambda c: _steps(tmp_path, calls, fail=False))  # the cause fixed
    run_demo(cfg, echo=lambda line: None)
    assert "bad" in json.loads((tmp_path / "d" / "demo.json").read_text())["steps"] and calls == ["func"]


def test_the_plan_covers_the_whole_loop_and_every_command_exists():
    from tests.test_docs_commands import _click_root, check_command

    steps = plan(DemoConfig(out="demo"))
    keys = [s.key for s in steps]
    for key in ("world", "eval_human", "eval_constant_velocity", "eval_pdm_closed", "targets", "train_hydra",
                "train_ego", "eval_centaur", "eval_hydra_se", "eval_hydra_fallback", "rank", "queue", "label", "embed",
                "cluster", "export", "report", "index"):
        assert key in keys, key
    assert keys.index("targets") < keys.index("train_hydra") < keys.index("eval_centaur") < keys.index("rank")
    root = _click_root()
    for s in steps:
        if s.argv:
            assert check_command(root, "navsafe " + " ".join(s.argv)) is None, s.argv
    quick = plan(DemoConfig(out="demo", quick=True))
    assert "quick" in quick[0].argv and "tiny" in next(s for s in quick if s.key == "train_hydra").argv
