"""Leaderboard reports: statistics by hand, paired comparison, the four formats, the failure gallery.

Boards are written in tmp_path in exactly the layout of :mod:`leaderboard.board`; hand-made
results make the expected numbers known by hand. The gallery tests use a real (tiny) embedded
world evaluated with the human and constant-velocity agents.
"""

from __future__ import annotations

import json
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from leaderboard.board import load_board
from leaderboard.stats import (
    ALL_TOKENS,
    MACRO,
    MICRO,
    StatsConfig,
    entry_summary,
    paired_compare,
    sign_flip_p,
)
from navsafe.evaluate.results import RESULT_SCHEMA, SUBSCORES

SYNTH = "SYNTHETIC DATA (test board)"
FAST = StatsConfig(resamples=400, permutations=2000)


# ----------------------------------------------------------------------------------- helpers
def results_frame(pdms: dict[str, float], log_name: str = "log-a", invalid: tuple[str, ...] = (),
                  subscores: dict[str, dict[str, float]] | None = None) -> pd.DataFrame:
    """A results table (RESULT_SCHEMA columns): every subscore 1 unless ``subscores[token]`` says
    otherwise; ``invalid`` tokens are rows with ``valid = False`` and NaN scores."""
    rows = []
    for token, score in pdms.items():
        row = {"token": token, "log_name": log_name, "pdms": float(score), "progress_raw_m": 10.0, "valid": True,
               "error": None, **{s: 1.0 for s in SUBSCORES}}
        row.update((subscores or {}).get(token, {}))
        if token in invalid:
            row.update({k: np.nan for k in (*SUBSCORES, "pdms", "progress_raw_m")}, valid=False, error="agent crashed")
        rows.append(row)
    return pd.DataFrame(rows, columns=RESULT_SCHEMA.names)


def write_entry(board: Path, name: str, seed: int, results: pd.DataFrame, stale: bool = False,
                stale_reason: str | None = None, run_dir: Path | None = None) -> Path:
    """``entries/<name>/seed-<n>/`` with results.parquet, entry.json, manifest.json (and the run
    folder's trajectories.parquet when ``run_dir`` is given)."""
    folder = board / "entries" / name / f"seed-{seed}"
    folder.mkdir(parents=True, exist_ok=True)
    if run_dir is not None:
        for f in ("trajectories.parquet", "manifest.json"):
            if (run_dir / f).is_file():
                shutil.copy(run_dir / f, folder / f)
    results.to_parquet(folder / "results.parquet", index=False)
    if not (folder / "manifest.json").is_file():
        (folder / "manifest.json").write_text(json.dumps({"agent": name, "n_scenes": len(results)}))
    (folder / "entry.json").write_text(json.dumps({
        "name": name, "seed": seed, "kind": "agent", "source": name, "submission_sha256": None,
        "split_hash": "other" if stale else "h0", "pdms_config": "cfg", "navsafe_version": "0.1.0",
        "date": "2026-01-01", "stale": stale, "stale_reason": stale_reason, "missing_tokens": []}))
    return folder


def write_board(path: Path, categories: dict[str, str], data_root: str | Path = "/nonexistent",
                synthetic_label: str | None = SYNTH, name: str = "test") -> Path:
    path.mkdir(parents=True, exist_ok=True)
    (path / "board.json").write_text(json.dumps({
        "name": name, "data_root": str(data_root), "split": "test", "scene_filter": None, "split_hash": "h0",
        "categories_sha256": "x", "pdms_config": "cfg", "navsafe_version": "0.1.0",
        "synthetic_label": synthetic_label}))
    pd.DataFrame({"token": list(categories), "category": list(categories.values())}).to_csv(
        path / "categories.csv", index=False)
    return path


RDBT = [f"r{i}" for i in range(4)]
YLD = [f"y{i}" for i in range(2)]
ORD = [f"o{i}" for i in range(2)]
HAND_CATEGORIES = {**{t: "Roundabout" for t in RDBT}, **{t: "Yielding" for t in YLD}, **{t: "ordinary" for t in ORD}}


def hand_board(path: Path) -> Path:
    """Tokens: 4 Roundabout, 2 Yielding, 2 ordinary.

    * ``rdbt_only`` (1 seed): 1 on Roundabout, 0 elsewhere (o1 invalid): RDBT 100, YLD 0,
      micro 4/6 = 66.7, macro 50.0, all tokens 4/8 = 50.0;
    * ``multi`` (3 seeds): every token 0.6 / 0.7 / 0.8 in seeds 0 / 1 / 2: 70.0 ± 10.0 everywhere;
    * ``human`` (1 seed): 0.95 everywhere, the upper bound;
    * ``old`` (stale, 0.99 everywhere): never ranked.
    """
    write_board(path, HAND_CATEGORIES)
    tokens = RDBT + YLD + ORD
    write_entry(path, "rdbt_only", 0, results_frame({t: 1.0 if t in RDBT else 0.0 for t in tokens}, invalid=("o1",),
                                                    subscores={t: {"drivable_area_compliance": 0.0} for t in YLD}))
    for seed, v in enumerate((0.6, 0.7, 0.8)):
        write_entry(path, "multi", seed, results_frame(dict.fromkeys(tokens, v)))
    write_entry(path, "human", 0, results_frame(dict.fromkeys(tokens, 0.95)))
    write_entry(path, "old", 0, results_frame(dict.fromkeys(tokens, 0.99)), stale=True,
                stale_reason="split hash differs (scored on navtest v1)")
    return path


class _Runs:
    """Stand-in for EntryRun in pure-stats tests (only .results and .folder are read)."""

    def __init__(self, results: pd.DataFrame, folder: str = "mem") -> None:
        self.results, self.folder = results, Path(folder)


# ------------------------------------------------------------------------------------ stats
@pytest.fixture(scope="module")
def hand(tmp_path_factory):
    from leaderboard.report import build_report

    board = load_board(hand_board(tmp_path_factory.mktemp("hand") / "board"))
    return board, build_report(board, FAST)


def test_means_micro_macro_by_hand(hand):
    _, report = hand
    v = lambda e, c, m="PDMS": float(report.value(e, c, m)["mean"])
    assert v("rdbt_only", "Roundabout") == pytest.approx(1.0)
    assert v("rdbt_only", "Yielding") == pytest.approx(0.0)
    assert v("rdbt_only", MICRO) == pytest.approx(4 / 6)
    assert v("rdbt_only", MACRO) == pytest.approx(0.5)
    assert v("rdbt_only", ALL_TOKENS) == pytest.approx(0.5)  # o1 invalid counts 0, o0 scored 0
    assert v("rdbt_only", "Yielding", "DAC") == 0.0 and v("rdbt_only", "Roundabout", "DAC") == 1.0
    assert v("rdbt_only", MICRO, "DAC") == pytest.approx(4 / 6)
    assert report.value("rdbt_only", MICRO)["n_tokens"] == 6 and report.value("rdbt_only", ALL_TOKENS)["n_tokens"] == 8
    for cat in ("Roundabout", "Yielding", MICRO, MACRO, ALL_TOKENS):
        row = report.value("multi", cat)
        assert row["mean"] == pytest.approx(0.7) and row["std"] == pytest.approx(0.1) and row["seeds"] == 3
    assert np.isnan(report.value("rdbt_only", "Roundabout")["std"])  # one seed: no std


def test_ranking_human_stale_and_num_scenarios(hand):
    _, report = hand
    assert report.ranked == ["multi", "rdbt_only"]  # 70.0 > 66.7 (navsafe micro)
    assert report.human == "human"
    assert "old" not in set(report.summary["entry"])
    assert [s.name for s in report.stale] == ["old"] and "split hash differs" in report.stale[0].reason
    assert report.n_scenarios == {"Roundabout": 4, "Yielding": 2, MICRO: 6, MACRO: 6, ALL_TOKENS: 8}


def test_old_board_spellings_of_ordinary_still_load(tmp_path):
    """Boards written before navsafe.categories said '(uncategorised)' or 'none': still ordinary."""
    from leaderboard.report import build_report

    path = write_board(tmp_path / "old", {**HAND_CATEGORIES, "o0": "(uncategorised)", "o1": "none"})
    tokens = RDBT + YLD + ORD
    write_entry(path, "multi", 0, results_frame(dict.fromkeys(tokens, 0.7)))
    board = load_board(path)
    assert board.categories["o0"] == board.categories["o1"] == "ordinary"
    report = build_report(board, FAST)
    assert report.categories == ["Roundabout", "Yielding"]
    assert report.n_scenarios[MICRO] == 6 and report.n_scenarios[ALL_TOKENS] == 8


def test_interval_contains_mean_and_shrinks_with_tokens():
    def summary(n_rep: int) -> pd.Series:
        tokens = [f"t{i}" for i in range(20 * n_rep)]
        scores = {t: float(i % 2) * 0.9 + 0.05 * (i % 3) for i, t in enumerate(tokens)}
        s = entry_summary("e", [_Runs(results_frame(scores))], dict.fromkeys(tokens, "Roundabout"),
                          config=StatsConfig(resamples=2000))
        return s[(s["category"] == "Roundabout") & (s["metric"] == "PDMS")].iloc[0]

    small, large = summary(1), summary(4)
    for row in (small, large):
        assert row["ci_low"] < row["mean"] < row["ci_high"]
    width = lambda r: r["ci_high"] - r["ci_low"]
    assert width(large) < 0.7 * width(small)  # 4x the tokens: about half the width
    again = summary(1)
    assert (again["ci_low"], again["ci_high"]) == (small["ci_low"], small["ci_high"])  # seeded


def test_interval_resamples_seed_means():
    """Several seeds: the per-token seed mean is resampled, so tokens equal on average give a zero-width
    interval even though the seeds differ."""
    tokens = [f"t{i}" for i in range(10)]
    runs = [_Runs(results_frame({t: (0.2 if i % 2 else 0.8) if s == 0 else (0.8 if i % 2 else 0.2)
                                 for i, t in enumerate(tokens)})) for s in range(2)]
    s = entry_summary("e", runs, dict.fromkeys(tokens, "Yielding"), config=FAST)
    row = s[(s["category"] == "Yielding") & (s["metric"] == "PDMS")].iloc[0]
    assert row["mean"] == pytest.approx(0.5) and row["ci_low"] == pytest.approx(0.5) == row["ci_high"]


# ---------------------------------------------------------------------------------- paired
def _pair(n: int, gap: float, category: str = "Roundabout"):
    rng = np.random.default_rng(1)
    tokens = [f"p{i}" for i in range(n)]
    base = rng.uniform(0.2, 0.7, n)
    a = results_frame({t: base[i] + gap + rng.normal(0, 0.05) for i, t in enumerate(tokens)})
    b = results_frame(dict(zip(tokens, base)))
    return [_Runs(a)], [_Runs(b)], dict.fromkeys(tokens, category)


def test_paired_clearly_better_entry():
    a, b, cats = _pair(40, 0.2)
    t = paired_compare(a, b, cats, config=FAST).set_index("category")
    row = t.loc["Roundabout"]
    assert row["diff"] == pytest.approx(0.2, abs=0.03) and row["ci_low"] > 0
    assert row["p_value"] < 0.01 and not row["unresolved"] and row["n_tokens"] == 40
    back = paired_compare(b, a, cats, config=FAST).set_index("category").loc["Roundabout"]
    assert back["diff"] == pytest.approx(-row["diff"]) and back["ci_high"] < 0
    assert back["p_value"] == pytest.approx(row["p_value"])


def test_paired_identical_entries():
    a, _, cats = _pair(40, 0.0)
    t = paired_compare(a, a, cats, config=FAST).set_index("category")
    for row in t.itertuples():
        assert row.diff == 0.0 and row.p_value == 1.0 and row.unresolved
    rng = np.random.default_rng(2)  # the same seeds in another order: equal up to rounding, still unresolved
    seeds = [_Runs(results_frame(dict(zip(cats, rng.uniform(0, 1, len(cats)))))) for _ in range(3)]
    t = paired_compare(seeds, seeds[::-1], cats, config=FAST)
    assert (t["diff"].abs() < 1e-12).all() and (t["p_value"] == 1.0).all() and t["unresolved"].all()


def test_paired_tiny_category_is_unresolved_and_exact_p():
    a, b, cats = _pair(40, 0.3)
    a2, b2, cats2 = _pair(5, 0.3, "Yielding")
    rename = lambda runs, pre: [_Runs(r.results.assign(token=pre + r.results["token"])) for r in runs]
    a = [_Runs(pd.concat([a[0].results, rename(a2, "y")[0].results]))]
    b = [_Runs(pd.concat([b[0].results, rename(b2, "y")[0].results]))]
    cats = {**cats, **{"y" + t: c for t, c in cats2.items()}}
    t = paired_compare(a, b, cats, config=FAST).set_index("category")
    tiny = t.loc["Yielding"]
    assert tiny["diff"] > 0.2 and tiny["ci_low"] > 0  # clearly positive ...
    assert tiny["unresolved"] and "5 < 30 tokens" in tiny["reason"]  # ... but too few tokens
    assert tiny["p_value"] == pytest.approx(2 / 32)  # exact: only all-plus and all-minus reach |T|
    assert not t.loc["Roundabout"]["unresolved"]
    assert t.loc[MACRO]["diff"] == pytest.approx((t.loc["Roundabout"]["diff"] + tiny["diff"]) / 2)
    assert t.loc[MICRO]["n_tokens"] == 45


def test_sign_flip_p_monte_carlo_matches_exact_order():
    x = np.array([0.3, 0.2, 0.1, -0.05, 0.25, 0.15, 0.05, 0.2, 0.1, 0.3, -0.1, 0.2])
    w = np.full(len(x), 1 / len(x))
    exact = sign_flip_p(x, w, permutations=2 ** 12, seed=0)
    mc = sign_flip_p(x, w, permutations=2000, seed=0)
    assert 0 < exact < 0.05 and abs(mc - exact) < 0.02


def test_compare_report_writes_md_csv(hand, tmp_path):
    from leaderboard.report import compare_report

    board, _ = hand
    cmp = compare_report(board, "human", "rdbt_only", tmp_path, config=FAST)
    assert cmp.paths["md"].read_text().startswith(f"> **{SYNTH}**")
    csv = pd.read_csv(cmp.paths["csv"], comment="#")
    rd = csv.set_index("category").loc["Roundabout"]
    assert rd["diff"] == pytest.approx(-0.05) and bool(rd["unresolved"])  # 4 tokens
    assert "| RDBT | 4 |" in cmp.markdown
    with pytest.raises(ValueError, match="stale"):
        compare_report(board, "old", "human", tmp_path)


# --------------------------------------------------------------------------------- formats
@pytest.fixture(scope="module")
def written(hand, tmp_path_factory):
    from leaderboard.report import write_report

    _, report = hand
    out = tmp_path_factory.mktemp("report")
    return report, out, write_report(report, out, gallery_k=2)


def test_markdown_layout(written):
    _, _, paths = written
    md = paths["md"].read_text()
    assert md.startswith(f"> **{SYNTH}**")
    assert "| Entry | Seeds | RDBT | YLD | Overall (micro) | Overall (macro) | All tokens |" in md
    assert "| Num. Scenarios |  | 4 | 2 | 6 | 6 | 8 |" in md
    assert "| multi | 3 | 70.0 ± 10.0 | **70.0 ± 10.0** | **70.0 ± 10.0** |" in md  # best (bold) but on RDBT
    assert "| rdbt_only | 1 | **100.0** | 0.0 | 66.7 | 50.0 | 50.0 |" in md
    assert "*human (upper bound)*" in md
    assert "## Stale entries" in md and "- old (seeds 0)" in md and "split hash differs" in md
    assert md.index("multi") < md.index("rdbt_only")
    for code in ("### NC subscore", "### DAC subscore", "### DDC subscore", "### TTC subscore", "### EP subscore",
                 "### C subscore"):
        assert code in md
    assert "plots/pdms_by_category.png" in md and "plots/subscore_heatmap.png" in md


def test_csv_round_trips(written):
    from leaderboard.report import read_report_csv

    report, _, paths = written
    assert paths["csv"].read_text().splitlines()[0] == f"# {SYNTH}"
    back = read_report_csv(paths["csv"])
    assert list(back.columns) == ["entry", "seeds", "category", "metric", "mean", "std", "ci_low", "ci_high",
                                  "n_tokens", "role"]
    assert set(back.loc[back["entry"] == "human", "role"]) == {"upper bound"}
    pd.testing.assert_frame_equal(back.drop(columns="role"), report.summary, check_dtype=False, rtol=1e-9)


def _tex_braces_balanced(tex: str) -> bool:
    depth = 0
    for m in re.finditer(r"\\\\|\\[{}]|[{}]", tex):
        tok = m.group(0)
        if tok == "{":
            depth += 1
        elif tok == "}":
            depth -= 1
            if depth < 0:
                return False
    return depth == 0


def test_latex_escapes_and_balances(tmp_path):
    from leaderboard.report import build_report, report_latex, tex_escape

    assert tex_escape("A&B_50% {x} #1 $~^\\") == r"A\&B\_50\% \{x\} \#1 \$\textasciitilde{}\textasciicircum{}\textbackslash{}"
    path = hand_board(tmp_path / "b")
    shutil.move(path / "entries" / "rdbt_only", path / "entries" / "A&B_50%")
    for f in (path / "entries" / "A&B_50%").glob("seed-*/entry.json"):
        f.write_text(f.read_text().replace('"rdbt_only"', '"A&B_50%"'))
    tex = report_latex(build_report(load_board(path), FAST))
    assert tex.startswith(f"% {SYNTH}") and r"\textbf{SYNTHETIC DATA (test board)}" in tex
    assert r"A\&B\_50\%" in tex and "A&B" not in tex
    assert _tex_braces_balanced(tex)
    assert r"\toprule" in tex and r"\bottomrule" in tex and r"Num. Scenarios &  & $4$ & $2$ & $6$ & $6$ & $8$ \\" in tex
    assert r"$\mathbf{70.0\pm10.0}$" in tex or r"$70.0\pm10.0$" in tex
    for block in re.findall(r"\\begin\{tabular\}\{([^}]*)\}(.*?)\\end\{tabular\}", tex, re.S):
        n_cols = len(block[0].replace("|", ""))  # every row has as many cells as the column spec
        rows = [line for line in block[1].splitlines() if line.strip().endswith(r"\\")]
        assert rows and all(len(re.findall(r"(?<!\\)&", line)) == n_cols - 1 for line in rows), block
    if shutil.which("pdflatex"):  # the real check where TeX is installed
        doc = tmp_path / "doc.tex"
        doc.write_text("\\documentclass{article}\\usepackage{booktabs}\\usepackage[margin=1cm,landscape]{geometry}"
                       "\\usepackage[utf8]{inputenc}\\begin{document}\n" + tex + "\n\\end{document}\n")
        run = subprocess.run(["pdflatex", "-interaction=nonstopmode", "-halt-on-error", doc.name], cwd=tmp_path,
                             capture_output=True, text=True, timeout=60)
        assert run.returncode == 0, run.stdout[-2000:]


def test_html_is_self_contained(written):
    _, _, paths = written
    page = paths["html"].read_text()
    assert f'id="synthetic-banner">{SYNTH}<' in page
    assert not re.search(r"https?://", page)
    srcs = re.findall(r'(?:src|href)="([^"]*)"', page)
    assert srcs and all(s.startswith("data:") for s in srcs)
    assert page.count("data:image/png;base64,") == 2  # bars, heatmap (a radar needs 3 categories, this has 2)
    assert 'data-value="0.7"' in page and "[70.0, 70.0]" in page and "Num. Scenarios" in page


# ---------------------------------------------------------------------------------- gallery
WORLD_CATEGORIES = ("Roundabout", "Roundabout", "Yielding", "Yielding", "Exit ramp", "ordinary")


def make_world(root: Path) -> tuple[Path, dict[str, Path]]:
    """A one-log embedded world (6 tokens) and runs of the human and constant-velocity agents."""
    from navsafe.evaluate.run import EvalConfig, evaluate
    from navsafe.world.generate import Preset, generate_world

    world = root / "world"
    generate_world(world, Preset("lbr", test_logs_per_category=0, test_ordinary_logs=1, train_logs_per_category=0,
                                 train_ordinary_logs=0, camera_px=(64, 36), max_clip_s=9.0),
                   seed=3, workers=1, split_filter=False)
    runs = {}
    for agent in ("human", "constant_velocity"):
        runs[agent] = evaluate(EvalConfig(agent, str(world), "test"), root / "runs" / agent, workers=1).run_dir
    return world, runs


def world_board(path: Path, world: Path, runs: dict[str, Path], extra: bool = True) -> Path:
    """A board over the world's tokens (2 Roundabout, 2 Yielding, 1 Exit ramp, 1 ordinary) with the two real
    runs, and (``extra``) a hand-made 3-seed entry ``multi`` (0.6 / 0.7 / 0.8 everywhere, no
    trajectories) and a stale entry."""
    from navsafe.world.labels import synthetic_label

    results = pd.read_parquet(runs["human"] / "results.parquet")
    tokens = sorted(results["token"])
    write_board(path, dict(zip(tokens, WORLD_CATEGORIES)), data_root=world,
                synthetic_label=synthetic_label(world), name="world")
    for agent, run in runs.items():
        write_entry(path, agent, 0, pd.read_parquet(run / "results.parquet"), run_dir=run)
    if extra:
        for seed, v in enumerate((0.6, 0.7, 0.8)):
            write_entry(path, "multi", seed, results_frame(dict.fromkeys(tokens, v),
                                                           subscores={t: {"ego_progress": 0.43} for t in tokens}))
        write_entry(path, "old", 0, results_frame(dict.fromkeys(tokens, 0.9)), stale=True,
                    stale_reason="scorer config hash differs")
    return path


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    return make_world(tmp_path_factory.mktemp("lbworld"))


def test_gallery_thumbnails_and_cache(world, tmp_path):
    from PIL import Image

    from leaderboard.gallery import failure_gallery

    board = load_board(world_board(tmp_path / "board", *world))
    g = failure_gallery(board, tmp_path / "out", k=1)
    assert g.items and {i.category for i in g.items} <= {"Roundabout", "Yielding", "Exit ramp"}
    assert "old" not in {i.entry for i in g.items}
    multi = [i for i in g.items if i.entry == "multi"]
    assert len(multi) == 3 and all(i.failed == "EP 0.43" and i.pdms == pytest.approx(0.6) for i in multi)
    for item in g.items:
        assert item.note is None, item.note
        assert item.image.is_file() and item.image.is_relative_to(tmp_path / "out" / "gallery")
        with Image.open(item.image) as img:
            assert img.format == "JPEG" and img.width <= 600 and img.height > 50
        assert item.pdms < 1
    mtimes = {i.image: i.image.stat().st_mtime_ns for i in g.items}
    again = failure_gallery(board, tmp_path / "out", k=1)
    assert {i.image: i.image.stat().st_mtime_ns for i in again.items} == mtimes  # cached, not redrawn


def test_gallery_workers_draw_the_same_thumbnails(world, tmp_path):
    """Two worker processes draw the same items in the same order, byte-identical JPEGs, and a
    missing sensor file is still a note (not a broken pool)."""
    from leaderboard.gallery import failure_gallery

    board = load_board(world_board(tmp_path / "board", *world))
    one = failure_gallery(board, tmp_path / "one", k=1, workers=1)
    two = failure_gallery(board, tmp_path / "two", k=1, workers=2)
    assert [(i.category, i.entry, i.token, i.note) for i in one.items] == \
        [(i.category, i.entry, i.token, i.note) for i in two.items]
    for a, b in zip(one.items, two.items):
        assert a.image.relative_to(tmp_path / "one") == b.image.relative_to(tmp_path / "two")
        assert a.image.read_bytes() == b.image.read_bytes()
    progress: list[tuple[int, int]] = []
    failure_gallery(board, tmp_path / "three", k=1, workers=2, progress=lambda d, n, t: progress.append((d, n)))
    assert progress[-1] == (len(one.items), len(one.items)) and [d for d, _ in progress] == sorted(d for d, _ in progress)


def test_gallery_missing_sensor_file_is_a_note(world, tmp_path):
    from leaderboard.gallery import failure_gallery
    from leaderboard.report import build_report, write_report
    from navsafe.data.loader import SceneLoader

    src, runs = world
    copy = tmp_path / "world"
    shutil.copytree(src, copy)
    board = load_board(world_board(tmp_path / "board", copy, runs))
    # multi scores 0.6 everywhere: its k=1 pick of a category is the category's first token by name
    token = min(t for t, c in board.categories.items() if c == "Roundabout")
    loader = SceneLoader(copy, "test")
    frame = loader.frame_dicts(token)[loader.scene_filter.num_history_frames - 1]
    (copy / "sensor_blobs" / "test" / frame["cams"]["CAM_F0"]["data_path"]).unlink()
    g = failure_gallery(board, tmp_path / "out", k=1)
    broken = [i for i in g.items if i.token == token]
    assert broken and all(i.image is None and "not drawn" in i.note and "cannot read camera image" in i.note
                          for i in broken)
    assert any(i.image is not None for i in g.items if i.token != token)
    report = build_report(board, FAST)
    report.gallery = g
    paths = write_report(report, tmp_path / "out", formats=("md", "html"))
    assert "not drawn" in paths["html"].read_text() and "not drawn" in paths["md"].read_text()


def test_privileged_entries_are_marked_in_every_format_and_never_ranked(tmp_path):
    from leaderboard.report import build_report, write_report

    path = hand_board(tmp_path / "board")
    tokens = RDBT + YLD + ORD
    write_entry(path, "pdm_closed", 0, results_frame(dict.fromkeys(tokens, 0.99)))  # its agent reads the scene
    report = build_report(load_board(path), FAST)
    assert report.ranked == ["multi", "rdbt_only"] and report.privileged == ["pdm_closed"]
    write_report(report, tmp_path / "out", formats=("md", "csv", "html"), gallery_k=0)
    md = (tmp_path / "out" / "report.md").read_text()
    assert "| *pdm_closed (privileged)* |" in md and "privileged (they read the scene; not ranked): pdm_closed" in md
    assert "**99.0**" not in md  # the best mark goes to ranked rows only
    assert "pdm_closed (privileged)" in (tmp_path / "out" / "report.html").read_text()
    from leaderboard.report import read_report_csv

    csv = read_report_csv(tmp_path / "out" / "report.csv")
    assert set(csv.loc[csv["entry"] == "pdm_closed", "role"]) == {"privileged"}
    assert set(csv.loc[csv["entry"] == "multi", "role"]) == {"ranked"}


HOSTILE = ("=HYPERLINK(\"http://x\",\"y\")", "+cmd|' /C calc'!A0", "@SUM(1+1)", "<svg onload=alert(1)>",
           "x$\\undefinedcmd{$", "two\nlines", "HUMAN")


def test_hostile_names_are_text_in_every_output_and_no_one_becomes_the_human(tmp_path):
    from leaderboard.report import build_report, read_report_csv, write_report

    path = hand_board(tmp_path / "board")
    tokens = RDBT + YLD + ORD
    for name in HOSTILE:
        folder = write_entry(path, name.replace("\n", "_").replace("/", "_"), 0, results_frame(dict.fromkeys(tokens, 0.5)))
        entry = json.loads((folder / "entry.json").read_text())
        (folder / "entry.json").write_text(json.dumps({**entry, "name": name}))
    report = build_report(load_board(path), FAST)
    assert report.human == "human" and "HUMAN" in report.ranked  # names match the bound exactly
    written = write_report(report, tmp_path / "out", formats=("md", "csv", "html"), gallery_k=0)
    assert (tmp_path / "out" / "plots" / "pdms_by_category.png").is_file()  # mathtext in a name breaks nothing
    md = written["md"].read_text()
    assert "<svg" not in md and "&lt;svg onload=alert(1)&gt;" in md
    assert all(line.count("|") - line.count("\\|") in (0, 1) or line.startswith("|") for line in md.splitlines())
    csv = read_report_csv(written["csv"])
    for cell in set(csv["entry"]):
        assert not cell.startswith(("=", "+", "-", "@")), cell
    assert "'=HYPERLINK(\"http://x\",\"y\")" in set(csv["entry"]) and "two lines" in md
    assert "<svg" not in written["html"].read_text()
