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
    assert "checkpoints shipped with navsafe" in page  # --quick says where its planners come from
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
    assert "quick" in quick[0].argv
    quick_keys = [s.key for s in quick]
    assert "train_hydra" not in quick_keys and "train_ego" not in quick_keys  # no planners trained for seconds
    shipped = {s.key: s.argv for s in quick if s.key.startswith("pretrained_")}
    assert shipped == {"pretrained_hydra": ["centaur", "pretrained", "hydra-mini", "--out", "demo/models/hydra-s0"],
                       "pretrained_ego": ["centaur", "pretrained", "ego-mini", "--out", "demo/models/ego-s0"]}
    for s in quick:
        if s.argv:
            assert check_command(root, "navsafe " + " ".join(s.argv)) is None, s.argv


def test_the_page_says_how_many_choices_ttt_changed_and_where(tmp_path: Path):
    import pandas as pd

    from navsafe.demo import _ttt_changes

    out = tmp_path / "d"
    for name, pdms, changed in (("hydra", [0.2, 0.5, 0.9, 0.4], None), ("centaur", [0.8, 0.5, 0.9, 0.1],
                                                                         [1.0, 0.0, 0.0, 1.0])):
        (out / "runs" / name).mkdir(parents=True)
        frame = pd.DataFrame({"token": ["a", "b", "c", "d"], "pdms": pdms, "valid": True})
        if changed is not None:
            frame["agent_ttt_changed_choice"] = changed
        frame.to_parquet(out / "runs" / name / "results.parquet")
    html_text = "\n".join(_ttt_changes(out))
    assert "changed the chosen trajectory on <strong>2 of 4</strong> tokens" in html_text
    # no world here: every token is ordinary; Hydra had 0.2 and 0.4 where Centaur has 0.8 and 0.1
    assert "<td>ordinary</td><td>4</td><td>2</td><td>30.0</td><td>45.0</td>" in html_text


def test_changed_choices_come_from_the_hydra_runs_choices_when_ttt_recorded_none(tmp_path: Path):
    """The demo runs the TTT planners with ``record_base=false``: what TTT changed is Centaur's
    choice against the Hydra run's (a token Centaur did not plan is not counted)."""
    import pandas as pd

    from navsafe.demo import _ttt_changes

    out = tmp_path / "d"
    for name, choice in (("hydra", [5.0, 7.0, 9.0, 11.0]), ("centaur", [5.0, 8.0, 9.0, float("nan")])):
        (out / "runs" / name).mkdir(parents=True)
        pd.DataFrame({"token": ["a", "b", "c", "d"], "pdms": [0.2, 0.5, 0.9, 0.4], "valid": True,
                      "agent_choice": choice}).to_parquet(out / "runs" / name / "results.parquet")
    assert "changed the chosen trajectory on <strong>1 of 4</strong> tokens" in "\n".join(_ttt_changes(out))
    steps = {s.key: s.argv for s in plan(DemoConfig(out="demo", quick=True))}
    for key in ("eval_centaur", "eval_hydra_se"):
        assert "record_base=false" in steps[key], key
    assert "record_base=false" not in steps["eval_hydra"]
    # the fallback layer replays the Hydra run, which comes before it
    keys = list(steps)
    assert "replay=demo/runs/hydra" in steps["eval_hydra_fallback"]
    assert keys.index("eval_hydra") < keys.index("eval_hydra_fallback")


def test_steps_forked_from_the_demo_log_their_output_and_exit_status(tmp_path: Path):
    """In a single-threaded process (the ``navsafe demo`` command; pytest's workers have threads,
    so this runs in a fresh interpreter) a step is a fork of the demo: its output reaches the log,
    a failing command's exit status comes back, and its traceback-free error line with it."""
    import os
    import subprocess
    import sys
    import textwrap

    logs = tmp_path / "d" / "logs"
    logs.mkdir(parents=True)
    script = textwrap.dedent(f"""
        import json
        from pathlib import Path
        from navsafe.demo import _run_command
        from navsafe.process_group import can_fork
        out = {{"can_fork": can_fork()}}
        out["ok"] = _run_command(["--version"], Path({str(logs / '01_ok.log')!r}), lambda line: None)
        out["bad"] = _run_command(["eval", "--agent", "human", "--data-root", {str(tmp_path / 'nowhere')!r},
                                   "--out", {str(tmp_path / 'r')!r}], Path({str(logs / '02_bad.log')!r}),
                                  lambda line: None)
        print(json.dumps(out))
    """)
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300,
                          env={**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)})
    assert proc.returncode == 0, proc.stderr
    got = json.loads(proc.stdout.strip().splitlines()[-1])
    assert got["can_fork"] is True
    from navsafe import __version__

    assert got["ok"] == [0, [f"navsafe {__version__}"]]
    rc, tail = got["bad"]
    assert rc == 1 and any("no such log folder" in line for line in tail), tail
    assert (logs / "01_ok.log").read_text() == f"$ navsafe --version\nnavsafe {__version__}\n"
    assert "no such log folder" in (logs / "02_bad.log").read_text()
    assert not (tmp_path / "d" / ".running.json").exists()
