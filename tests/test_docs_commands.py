"""The docs cannot rot: every ```bash block of docs/*.md runs, every documented command parses.

1. ``test_bash_blocks_of`` runs each page's ```bash blocks, in order, in one ``bash -euo pipefail``
   (so variables carry over, as in a reader's terminal), in one working folder shared by all pages. docs/getting_started.md goes first: its
   ``navsafe demo`` makes ``demo/``, which the other pages use. To keep CI short, a few
   substitutions are made before a line runs (``SUBSTITUTIONS``: the demo and world generation
   use the small ``quick`` world, training and reproduce the ``tiny`` preset, one seed; reproduce
   without supp. Table 7 and the TransFuser rows, which ``tests/test_centaur_hydra.py::
   test_reproduce_writes_every_table_on_a_tiny_world`` runs with every other table). The real-data
   page runs on a writable copy of ``shared/realformat-sample`` (NAVSIM's formats), with
   ``OPENSCENE_DATA_ROOT``, ``NUPLAN_MAPS_ROOT`` and ``NAVSIM_DEVKIT_ROOT`` set as a NAVSIM user
   has them. The Ray page starts and stops a local Ray cluster; it skips where Ray is not installed.
2. ``test_every_documented_command_parses`` checks every ``navsafe ...`` command of every page
   (plain ``text`` blocks and inline code too, placeholders and all) against the CLI: the
   command path must exist and every ``--option`` must be one of that command's options.
"""

from __future__ import annotations

import os
import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
SHARED = ROOT.parent / "shared"
FIRST = "getting_started.md"
SUBSTITUTIONS = (
    (r"^navsafe demo (?!.*--quick)", "navsafe demo --quick "),
    (r"^(navsafe world generate .*)--preset mini", r"\1--preset quick"),
    (r"^(navsafe centaur (?:train|reproduce) .*)--preset mini", r"\1--preset tiny"),
    (r"^(navsafe centaur reproduce (?!.*--preset).*)$", r"\1 --preset tiny"),
    (r"--seeds 3", "--seeds 1"),
    (r"^(navsafe centaur reproduce (?!.*--no-supplementary).*)$", r"\1 --no-supplementary --no-regression"),
)


def code_blocks(text: str) -> list[tuple[str, str]]:
    """``(language, body)`` of every fenced block, fences matched line by line."""
    blocks, lang, body = [], None, []
    for line in text.splitlines():
        if line.startswith("```"):
            if lang is None:
                lang, body = line[3:].strip(), []
            else:
                blocks.append((lang, "\n".join(body) + "\n"))
                lang = None
        elif lang is not None:
            body.append(line)
    return blocks


def prose(text: str) -> str:
    """The text outside fenced blocks."""
    return re.sub(r"^```.*?^```", "", text, flags=re.DOTALL | re.MULTILINE)


def bash_blocks(page: Path) -> list[str]:
    return [body for lang, body in code_blocks(page.read_text()) if lang == "bash"]


def pages_with_blocks() -> list[str]:
    names = sorted(p.name for p in DOCS.glob("*.md") if bash_blocks(p))
    return sorted(names, key=lambda n: n != FIRST)


def substitute(block: str) -> str:
    out = []
    for line in block.splitlines():
        for pattern, repl in SUBSTITUTIONS:
            line = re.sub(pattern, repl, line)
        out.append(line)
    return "\n".join(out) + "\n"


@pytest.fixture(scope="module")
def workdir(tmp_path_factory) -> Path:
    """The shared working folder, standing in for the repository root the docs are read from
    (``scripts/`` and ``benchmarks/`` linked in). ``NAVSAFE_DOCS_WORKDIR`` reuses a folder (and
    its demo) while editing the docs."""
    given = os.environ.get("NAVSAFE_DOCS_WORKDIR")
    work = Path(given) if given else tmp_path_factory.mktemp("docs")
    work.mkdir(parents=True, exist_ok=True)
    for name in ("scripts", "benchmarks"):
        if not (work / name).exists():
            (work / name).symlink_to(ROOT / name)
    return work


def _env(work: Path) -> dict[str, str]:
    bindir = str(Path(sys.executable).parent)
    return {**os.environ, "PATH": f"{bindir}{os.pathsep}{os.environ.get('PATH', '')}", "COLUMNS": "200",
            "PYTHONPATH": os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH", "")) if p)}


def _real_data_env(work: Path, env: dict[str, str]) -> dict[str, str]:
    """A NAVSIM user's setting, on a copy of the real-format sample."""
    sample = SHARED / "realformat-sample"
    if not sample.is_dir():
        pytest.skip(f"{sample} is not there")
    data = work / "openscene"
    if not data.exists():
        shutil.copytree(sample, data)
        devkit = work / "navsim-devkit" / "navsim/planning/script/config/common/train_test_split/scene_filter"
        devkit.mkdir(parents=True)
        shutil.copy(sample / "scene_filter" / "realformat_sample.yaml", devkit / "navtest.yaml")
        shutil.copy(SHARED / "submission-sample" / "constant_velocity_submission.pkl", work / "submission.pkl")
    return {**env, "OPENSCENE_DATA_ROOT": str(data), "NUPLAN_MAPS_ROOT": str(data / "maps"),
            "NAVSIM_DEVKIT_ROOT": str(work / "navsim-devkit")}


@pytest.mark.parametrize("page", pages_with_blocks())
def test_bash_blocks_of(page: str, workdir: Path):
    env = _env(workdir)
    if page == "real_data.md":
        env = _real_data_env(workdir, env)
    if page == "ray.md":
        pytest.importorskip("ray", reason="Ray is not installed (pip install 'navsafe[ray]')")
    if page != FIRST and not (workdir / "demo" / "demo.json").is_file():
        pytest.skip(f"needs the demo of {FIRST}, which did not run")
    # one shell for the whole page, as a reader types it top to bottom (variables carry over)
    blocks = bash_blocks(DOCS / page)
    script = "".join(f"echo '### docs/{page}, bash block {i + 1}' >&2\n" + substitute(b) for i, b in enumerate(blocks))
    proc = subprocess.run(["bash", "-euo", "pipefail", "-c", script], cwd=workdir, env=env, capture_output=True,
                          text=True, timeout=1800)
    if page == "ray.md" and proc.returncode != 0:
        subprocess.run(["ray", "stop", "--force"], cwd=workdir, env=env, capture_output=True)
    assert proc.returncode == 0, (f"docs/{page} failed (exit {proc.returncode}):\n{script}\n"
                                  f"--- stdout (tail)\n{proc.stdout[-3000:]}\n--- stderr (tail)\n{proc.stderr[-3000:]}")
    if page == FIRST:
        assert (workdir / "demo" / "index.html").is_file() and (workdir / "worst.png").stat().st_size > 10_000


# ------------------------------------------------------------------------------ parse every command
def documented_commands() -> list[tuple[str, str]]:
    """``(page, command)`` for every ``navsafe ...`` line of a code block and every inline one."""
    found = []
    for page in sorted(DOCS.glob("*.md")):
        text = page.read_text()
        for lang, block in code_blocks(text):
            if lang not in ("bash", "text", ""):
                continue
            joined = block.replace("\\\n", " ")
            for line in joined.splitlines():
                line = line.split("#", 1)[0].strip()
                for part in re.split(r";|&&|\|", line):
                    part = part.strip()
                    if part.startswith("navsafe "):
                        found.append((page.name, part))
        for inline in re.findall(r"`(navsafe [^`]+)`", prose(text)):
            for part in re.split(r";|&&", inline):
                if part.strip().startswith("navsafe "):
                    found.append((page.name, part.strip()))
    return found


def _click_root():
    import typer

    from navsafe.cli import build_app

    return typer.main.get_command(build_app(strict=True))


def check_command(root, line: str) -> str | None:
    """None if ``line`` names an existing command with existing options, else why not."""
    try:
        words = shlex.split(line.replace("[", " ").replace("]", " ").replace("...", " "))
    except ValueError as exc:
        return f"cannot split: {exc}"
    cmd, path = root, ["navsafe"]
    rest = words[1:]
    def is_group(c) -> bool:  # typer vendors its own click: duck-typed
        return hasattr(c, "get_command") and hasattr(c, "list_commands")

    while is_group(cmd) and rest and not rest[0].startswith("-"):
        name = rest.pop(0)
        sub = cmd.get_command(None, name)
        if sub is None:
            # "|" alternatives in a placeholder (a|b) are documentation, not a subcommand
            alts = [cmd.get_command(None, n) for n in name.split("|")]
            if "|" in name and all(alts):
                sub = alts[0]
            else:
                return f"{' '.join(path)}: no subcommand {name!r}"
        cmd = sub
        path.append(name)
    if is_group(cmd) and not rest:
        return None  # `navsafe centaur` alone: a group
    opts = {o for p in cmd.params for o in (*p.opts, *p.secondary_opts)} | {"--help", "-h"}
    for word in rest:
        if word.startswith("--"):
            name = word.split("=", 1)[0]
            for alt in name.split("|"):  # --a|--b in a synopsis
                if alt and alt not in opts:
                    return f"{' '.join(path)}: no option {alt!r} (has {', '.join(sorted(opts))})"
    return None


def test_every_documented_command_parses():
    root = _click_root()
    commands = documented_commands()
    assert len(commands) > 60  # the docs document the CLI
    bad = [f"docs/{page}: {line}\n    -> {why}" for page, line in commands if (why := check_command(root, line))]
    assert not bad, "documented commands that the CLI does not have:\n" + "\n".join(bad)


def test_the_checker_finds_a_renamed_option_and_command():
    root = _click_root()
    assert check_command(root, "navsafe eval --agent human --data-root W --out runs/h") is None
    assert "no option '--agnet'" in check_command(root, "navsafe eval --agnet human")
    assert "no subcommand 'evaluate'" in check_command(root, "navsafe centaur evaluate --x")
    assert check_command(root, "navsafe curate status|claim --db DB") is None
    assert substitute("navsafe demo --out demo --workers 2").startswith("navsafe demo --quick --out demo")
    assert "--preset tiny" in substitute("navsafe centaur reproduce --data-root W --out R --seeds 3")
    assert "--seeds 1" in substitute("navsafe centaur reproduce --data-root W --out R --seeds 3")
    assert substitute("navsafe centaur reproduce --data-root W --out R").count("--no-supplementary") == 1
    assert substitute("navsafe centaur reproduce --out R --no-supplementary").count("--no-supplementary") == 1
