"""``navsafe centaur reproduce``: the seed paper's scoring-planner tables on one world.

Trains what is missing (targets, Hydra per seed, the Ego Status MLP), evaluates every row through
``navsafe eval`` (resumable run folders under ``OUT/runs/``), and writes ``OUT/tables.md`` and one
CSV per table: Table 1 (navtest ablation: base, fallback x 4 uncertainties, TTT x 4, human), Table 2
(mean +- std over seeds), Table 3 (failure identification), Table 4 (per navsafe category, with
the Num. Scenarios row), supp. Table 7 (F = 1..4, SVD, selective, asynchronous, latency). Beside
each of our numbers: the paper's, from real navtest on A100s, labelled as the paper's.

Thresholds are never set on the test split: the fallback layer and failure identification use the
paper's 0.8 = 0.5 ln 5 for the entropies; KL's threshold is the one that flags, on a sample of the
*train* split, as many tokens as Cluster Entropy does there at 0.8 (no label involved).
Differences to the base planner are pooled over the seeds (paired by token and seed) with 95 %
intervals that resample whole logs (``navsafe.evaluate.stats``).
"""

from __future__ import annotations

import dataclasses
import json
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from navsafe.categories import ORDINARY, navsafe_categories
from navsafe.data.root import DataRoot

COLS = ("NC", "DAC", "EP", "C", "TTC", "PDMS")  # the paper's column order
RESULT_COL = {"NC": "no_at_fault_collisions", "DAC": "drivable_area_compliance", "EP": "ego_progress",
              "C": "comfort", "TTC": "time_to_collision_within_bound", "PDMS": "pdms"}
#: category name -> code, in the paper's Table 4 column order (navsafe.categories)
CATEGORY_CODES = {c.name: c.code for c in navsafe_categories()}

#: the paper's numbers (real navtest / navsafe, Hydra-MDP V2-99 + ResNet-34 on 8 A100s)
PAPER_T1 = {
    "Hydra (base)": (98.4, 97.8, 86.5, 100.0, 93.9, 90.3),
    "Fallback, KL Divergence": (99.1, 99.2, 9.6, 100.0, 96.7, 63.1),
    "Fallback, Full Entropy": (99.6, 99.4, 13.2, 100.0, 99.1, 65.9),
    "Fallback, Semantic Entropy": (99.7, 99.5, 10.4, 100.0, 98.9, 65.3),
    "Fallback, Cluster Entropy": (99.7, 99.5, 8.2, 100.0, 99.3, 64.2),
    "TTT, KL Divergence": (98.9, 98.1, 86.0, 100.0, 94.4, 91.5),
    "TTT, Full Entropy": (99.3, 98.5, 85.7, 100.0, 97.1, 91.8),
    "Hydra-SE (TTT, Semantic Entropy)": (99.2, 98.5, 85.7, 100.0, 97.1, 91.8),
    "Centaur (TTT, Cluster Entropy)": (99.5, 98.9, 85.9, 100.0, 98.0, 92.6),
    "Human": (100.0, 100.0, 87.5, 99.9, 100.0, 94.8),
}
PAPER_T2 = {"Centaur (TTT, Cluster Entropy)": "92.10 +- 0.33", "Hydra-SE (TTT, Semantic Entropy)": "91.87 +- 0.19",
            "Hydra (base)": "91.26 (ensemble, one run)", "Ego Status MLP": "66.40 +- 0.94"}
PAPER_T3 = {"KL Divergence": (1500, 41.3, 68.3), "Full Entropy": (0.8, 61.7, 70.4),
            "Semantic Entropy": (0.8, 62.5, 72.2), "Cluster Entropy": (0.8, 62.8, 73.6),
            "Select All": (None, 100.0, 15.6), "Select None": (None, 0.0, 84.4)}
PAPER_T4_COUNTS = (7, 23, 45, 28, 51, 12, 8, 5, 39, 11, 229)
PAPER_T4 = {  # RDBT YLLT EXR UNPL ENR UNTS OTLC NLA BWTH YLD Overall
    "Constant velocity": (0.0, 3.8, 3.6, 0.0, 2.9, 7.4, 0.0, 6.4, 6.3, 3.8, 3.41),
    "Ego Status MLP": (28.9, 22.7, 26.0, 8.9, 37.7, 28.0, 35.0, 8.8, 33.4, 22.1, 24.10),
    "Hydra (base)": (32.6, 34.3, 37.7, 64.9, 65.5, 59.6, 43.3, 38.1, 35.7, 71.6, 56.47),
    "Hydra-SE (TTT, Semantic Entropy)": (62.2, 53.9, 50.5, 57.8, 72.0, 65.6, 74.0, 57.6, 64.4, 84.6, 62.84),
    "Centaur (TTT, Cluster Entropy)": (76.5, 65.0, 61.4, 73.6, 75.0, 85.2, 83.6, 79.8, 60.2, 59.3, 74.14),
    "Human": (96.4, 97.6, 95.2, 94.3, 97.2, 95.8, 94.1, 93.7, 90.7, 91.5, 94.65),
}
PAPER_T6 = {  # PDMS, amortised latency ms (A100); Hydra-SE^f = semantic entropy with f frames
    "Hydra (base)": (90.3, 243.9), "Fallback, KL Divergence": (63.1, 263.2), "TTT, KL Divergence": (91.5, 357.1),
    "Hydra-SE (TTT, Semantic Entropy)": (91.8, 312.5), "Fallback, Semantic Entropy": (65.3, 256.4),
}
#: the paper's supp. Table 7 varies Hydra-SE; we vary Centaur (PDMS of Hydra-SE^f and its selective row)
PAPER_T6_VARIANTS = {"Centaur, F=3": "Hydra-SE^3: 91.5", "Centaur, F=2": "Hydra-SE^2: 91.3",
                     "Centaur, F=1": "Hydra-SE^1: 91.4", "Centaur, selective": "Hydra-SE^4 selective: 91.3, 279.6 ms"}
#: the regression rows (seed paper Tables 2, 4; supp. Tables 5, 6, 8)
TF, LTF, TF_SE = "TransFuser", "LTF", "TransFuser-SE (TTT, Semantic Entropy)"
PAPER_T2_REGRESSION = {TF: "83.88 +- 0.45", LTF: "83.52 +- 0.55"}
PAPER_T4_REGRESSION = {
    LTF: (42.8, 70.2, 43.8, 59.4, 70.6, 55.3, 55.8, 31.5, 62.8, 47.5, 53.74),
    TF: (47.3, 55.1, 35.6, 55.7, 66.3, 51.7, 56.2, 42.7, 55.2, 61.6, 51.87),
}
#: supp. Table 6 (NAVSIM v1.0, one seed): NC, DAC, EP, C, TTC, PDMS
PAPER_T5 = {TF: (97.1, 91.9, 79.3, 100.0, 91.9, 83.4), TF_SE: (97.9, 92.9, 80.1, 100.0, 94.1, 85.7)}
PAPER_T6_REGRESSION = {  # PDMS, latency ms (A100)
    TF: (83.4, 103.1), "TransFuser, Fallback, Evidential": (60.6, 108.7),
    "TransFuser, Fallback, Semantic Entropy": (59.9, 109.9), "TransFuser, TTT, Evidential": (84.2, 149.3),
    TF_SE: (85.7, 153.8), "TransFuser-SE, TTT* (SVD)": (83.8, 157.6),
}
#: supp. Table 8, TransFuser: (measure, threshold) -> (TPR, accuracy)
PAPER_T8_REGRESSION = {("Evidential", 0.1): (47.2, 34.9), ("Evidential", 0.3): (32.6, 48.2),
                       ("Evidential", 0.5): (26.9, 59.5), ("Evidential", 0.7): (23.5, 62.8),
                       ("Evidential", 0.9): (7.4, 71.2), ("Semantic Entropy", 0.8): (35.3, 63.1),
                       ("Select All", None): (100.0, 24.1), ("Select None", None): (0.0, 75.9)}
MEASURE_ROWS = (("kl", "KL Divergence", "hydra_ttt_kl"), ("full", "Full Entropy", "hydra_ttt_full"),
                ("semantic", "Semantic Entropy", "hydra_se"), ("cluster", "Cluster Entropy", "centaur"))


@dataclass(frozen=True)
class ReproduceConfig:
    data_root: str
    out: str
    seeds: tuple[int, ...] = (0,)
    workers: int = 1
    targets: str | None = None  # an existing targets folder of the train split (else OUT/targets)
    models: str | None = None  # a folder with hydra-s<seed>/ and ego-s<seed>/ (else OUT/models)
    preset: str = "mini"
    supplementary: bool = True
    regression: bool = True  # also the TransFuser / LTF / TransFuser-SE rows (issue 13)
    train_sample: int = 300  # train tokens for KL's threshold
    bootstrap: int = 2000
    #: where the world has navval: hydra early-stopped on it, Centaur's settings chosen on it
    validation: bool = True
    epochs: int | None = None  # hydra's (with validation: at most); None: the preset's
    patience: int | None = 4
    val_targets: str | None = None  # targets of the validation tokens (else OUT/targets_val)


@dataclass(frozen=True)
class Row:
    name: str
    agent: str
    kwargs: dict
    seed: int | None  # None: no model (human, constant velocity)
    #: a fallback row replays the run of this row (same seed) when it recorded its choices
    replay_of: str | None = None

    @property
    def folder(self) -> str:
        import re

        slug = re.sub(r"[^a-z0-9_=-]+", "", self.name.lower().replace(" ", "_")).replace("=", "")
        return f"{slug}-s{self.seed}" if self.seed is not None else slug


Progress = Callable[[int, int, str], None]


def _stage(progress: Progress | None, stage: str) -> Progress | None:
    """``progress`` with ``what`` naming the stage (a token or a loss means little without it)."""
    if progress is None:
        return None

    def update(done: int, total: int, what: str = "") -> None:
        progress(done, total, f"{stage}  {what}".rstrip())

    return update


def _filters(root: Path) -> tuple[str | None, str | None]:
    data = DataRoot(root)
    test, train = data.filter_path("navtest"), data.filter_path("navtrain")
    return (str(test) if test.is_file() else None, str(train) if train.is_file() else None)


def _val_filter(cfg: ReproduceConfig) -> str | None:
    """The validation filter when validation is on and the world has one."""
    path = DataRoot(cfg.data_root).filter_path("navval")
    return str(path) if cfg.validation and path.is_file() else None


def _ensure_models(cfg: ReproduceConfig, log: Callable[[str], None], progress: Progress | None = None
                   ) -> tuple[Path, dict[int, Path], dict[int, Path],
                                                                             dict[str, dict[int, Path]]]:
    from centaur.targets import TargetsConfig, compute_targets
    from centaur.train import TrainConfig, train
    from navsafe.evaluate.run import default_cache_dir

    root = Path(cfg.data_root)
    out = Path(cfg.out)
    _, train_filter = _filters(root)
    targets = Path(cfg.targets) if cfg.targets else out / "targets"
    if not (targets / "manifest.json").is_file():
        log(f"targets -> {targets}")
        compute_targets(TargetsConfig(str(root), "trainval", "hydra_mdp_8192", str(targets),
                                      str(default_cache_dir(root, out)), train_filter), workers=cfg.workers,
                        progress=_stage(progress, "targets"), cache_progress=_stage(progress, "metric caches"))
    val_filter = _val_filter(cfg)
    val_targets = Path(cfg.val_targets) if cfg.val_targets else out / "targets_val"
    if val_filter and not (val_targets / "manifest.json").is_file():
        log(f"validation targets -> {val_targets}")
        compute_targets(TargetsConfig(str(root), "trainval", "hydra_mdp_8192", str(val_targets),
                                      str(default_cache_dir(root, out)), val_filter), workers=cfg.workers,
                        progress=_stage(progress, "validation targets"),
                        cache_progress=_stage(progress, "metric caches"))
    early = dict(val_filter=val_filter, val_targets=str(val_targets), patience=cfg.patience) if val_filter else {}
    models = Path(cfg.models) if cfg.models else out / "models"
    hydra, ego = {}, {}
    regression: dict[str, dict[int, Path]] = {"transfuser": {}, "ltf": {}}
    if cfg.regression:  # the vocabulary of the targets: TransFuser-SE draws its candidates from it
        from centaur.targets import Targets

        manifest = Targets(targets).manifest
        source = manifest.get("vocab_source") or "hydra_mdp_8192"
        targets_vocab = manifest.get("vocab", "hydra_mdp_8192") if source.startswith("package:") else source
    for s in cfg.seeds if cfg.regression else ():
        for kind in ("transfuser", "ltf"):
            folder = models / f"{kind}-s{s}"
            cfg_path = folder / "config.json"
            if not (cfg_path.is_file() and json.loads(cfg_path.read_text()).get("finished")):
                log(f"training {kind} seed {s} -> {folder}")
                train(TrainConfig(model=kind, data_root=str(root), out=str(folder), seed=s, preset=cfg.preset,
                                  scene_filter=train_filter, targets=str(targets), vocab=targets_vocab,
                                  workers=cfg.workers), progress=_stage(progress, f"training {kind} seed {s}"), log=log)
            regression[kind][s] = folder
    for s in cfg.seeds:
        for kind, store in (("hydra", hydra), ("ego_status_mlp", ego)):
            folder = models / (f"hydra-s{s}" if kind == "hydra" else f"ego-s{s}")
            cfg_path = folder / "config.json"
            if not (cfg_path.is_file() and json.loads(cfg_path.read_text()).get("finished")):
                log(f"training {kind} seed {s} -> {folder}")
                train(TrainConfig(model=kind, data_root=str(root), out=str(folder), seed=s, preset=cfg.preset,
                                  scene_filter=train_filter, targets=str(targets) if kind == "hydra" else None,
                                  epochs=cfg.epochs if kind == "hydra" else 30, workers=cfg.workers,
                                  **(early if kind == "hydra" else {})),
                      progress=_stage(progress, f"training {kind} seed {s}"), log=log)
            if kind == "hydra" and not (folder / "vocab_average.npy").is_file():  # trained before it was copied
                np.save(folder / "vocab_average.npy", np.load(targets / "vocab_average.npy"), allow_pickle=False)
            store[s] = folder
    return targets, hydra, ego, regression


def regression_rows(cfg: ReproduceConfig, regression: dict[str, dict[int, Path]]) -> list[Row]:
    """TransFuser, LTF and TransFuser-SE per seed; supp. Table 7's TransFuser block on the first."""
    rows = []
    for s in sorted(regression.get("transfuser", {})):
        ck = {"checkpoint": str(regression["transfuser"][s]), "threads": "1"}
        rows += [Row(TF, "transfuser", ck, s), Row(LTF, "ltf", {"checkpoint": str(regression["ltf"][s]), "threads": "1"}, s),
                 Row(TF_SE, "transfuser_se", ck, s)]
        if cfg.supplementary and s == cfg.seeds[0]:
            rows += [Row("TransFuser, Fallback, Evidential", "transfuser_fallback", {**ck, "measure": "evidential"}, s),
                     Row("TransFuser, Fallback, Semantic Entropy", "transfuser_fallback", {**ck, "measure": "semantic"}, s),
                     Row("TransFuser, TTT, Evidential", "transfuser_se", {**ck, "measure": "evidential"}, s),
                     Row("TransFuser-SE, TTT* (SVD)", "transfuser_se", {**ck, "svd": "true"}, s)]
    return rows


def rows_for(cfg: ReproduceConfig, hydra: dict[int, Path], ego: dict[int, Path], kl_threshold: float,
             choices: dict | None = None) -> list[Row]:
    """Every row of the scoring planners. ``choices`` (``centaur validate``'s, made on navval):
    clusters, temperature and tau for every row that clusters or records uncertainty; step, eta and
    buffer besides for every TTT row. Without them the paper's settings."""
    rows = [Row("Human", "human", {}, None), Row("Constant velocity", "constant_velocity", {}, None),
            Row("PDM-Closed (privileged)", "pdm_closed", {}, None)]
    chosen: dict[str, str] = {}
    chosen_ttt: dict[str, str] = {}
    if choices:
        from centaur.validation import ttt_kwargs

        chosen_ttt = ttt_kwargs(choices)
        chosen = {"clusters": chosen_ttt["clusters"], "temperature": chosen_ttt["temperature"],
                  "tau": f"{choices['tau']:g}"}
        chosen_ttt = {**chosen, **chosen_ttt}

    def ttt_kwargs_of(checkpoint: Path) -> dict:
        # whether TTT changed the choice comes from comparing agent_choice with the base run's
        return {"checkpoint": str(checkpoint), "threads": "1", "record_base": "false", **chosen_ttt}

    for s in cfg.seeds:
        ck = {"checkpoint": str(hydra[s]), "threads": "1", **chosen}
        ttt = ttt_kwargs_of(hydra[s])
        rows.append(Row("Hydra (base)", "hydra", ck, s))
        rows.append(Row("Ego Status MLP", "ego_status_mlp", {"checkpoint": str(ego[s])}, s))
        for m, name, agent in MEASURE_ROWS:
            th = {"threshold": f"{kl_threshold:.6g}"} if m == "kl" else {}
            # the fallback rows but Cluster Entropy's (kept as a run of its own: the +fallback
            # latency) replay the base run's choices and uncertainties: the same trajectories
            rows.append(Row(f"Fallback, {name}", "hydra_fallback", {**ck, "measure": m, **th}, s,
                            replay_of=None if m == "cluster" else "Hydra (base)"))
            label = {"semantic": "Hydra-SE (TTT, Semantic Entropy)", "cluster": "Centaur (TTT, Cluster Entropy)"}
            rows.append(Row(label.get(m, f"TTT, {name}"), agent, ttt, s))
    if cfg.supplementary:
        s = cfg.seeds[0]
        ck = ttt_kwargs_of(hydra[s])
        for f in (1, 2, 3):
            rows.append(Row(f"Centaur, F={f}", "centaur", {**ck, "frames": str(f)}, s))
        rows.append(Row("Centaur, selective", "centaur", {**ck, "selective": "0.8"}, s))
        rows.append(Row("Centaur, SVD (TTT*)", "centaur", {**ck, "svd": "true"}, s))
        rows.append(Row("Centaur, strict", "centaur", {**ck, "strict": "true"}, s))
        rows.append(Row("Centaur, strict, asynchronous", "centaur", {**ck, "strict": "true", "asynchronous": "true"}, s))
    return rows


def kl_threshold_from_train(cfg: ReproduceConfig, hydra_s0: Path, log: Callable[[str], None],
                            progress: Progress | None = None, choices: dict | None = None) -> float:
    """KL's threshold: on a fixed sample of train tokens, the KL quantile that flags as many tokens
    as Cluster Entropy (with the chosen clusters and temperature) flags there at 0.8."""
    from navsafe.data.scene_filter import read_scene_filter, write_scene_filter
    from navsafe.evaluate.run import EvalConfig, evaluate

    root, out = Path(cfg.data_root), Path(cfg.out)
    _, train_filter = _filters(root)
    base = read_scene_filter(train_filter) if train_filter else None
    from navsafe.data.loader import SceneLoader

    tokens = SceneLoader(root, "trainval", base).tokens()
    pick = sorted(np.random.default_rng(0).choice(tokens, min(cfg.train_sample, len(tokens)), replace=False).tolist())
    sample_filter = out / "train_sample.yaml"
    write_scene_filter(sample_filter, dataclasses.replace(base, tokens=tuple(pick)) if base else
                       dataclasses.replace(read_scene_filter(DataRoot(root).all_filter_path("navtrain")),
                                           tokens=tuple(pick)))
    log(f"KL threshold: hydra on {len(pick)} train tokens")
    kwargs = {"checkpoint": str(hydra_s0), "threads": "1"}
    if choices:
        kwargs.update(clusters=choices["settings"]["clusters"], temperature=f"{choices['settings']['temperature']:g}")
    res = evaluate(EvalConfig("hydra", str(root), "trainval", str(sample_filter), agent_kwargs=kwargs),
                   out / "runs" / "train_sample_hydra", workers=cfg.workers,
                   progress=_stage(progress, "KL threshold sample")).results
    rate = float((res["agent_uncertainty_cluster"] > 0.8).mean())
    kl = res["agent_uncertainty_kl"].to_numpy()
    return float(np.quantile(kl, 1.0 - rate)) if rate > 0 else float(kl.max())


def _scores(df: pd.DataFrame) -> pd.DataFrame:
    """Invalid tokens score 0 on every column (``navsafe.evaluate.stats.scores_by_token``)."""
    from navsafe.evaluate.stats import scores_by_token

    return scores_by_token(df)


def reproduce(cfg: ReproduceConfig, log: Callable[[str], None] = print, progress: Progress | None = None) -> Path:
    """Every row of the report (see the module); ``progress(done, total, what)`` hears of each
    stage's tokens (targets, training steps, each evaluated row), ``what`` naming the stage."""
    import torch  # noqa: F401 - before the first worker pool: its fork server then preloads torch for every row

    from navsafe.evaluate.run import EvalConfig, evaluate

    t_start = time.perf_counter()
    root, out = Path(cfg.data_root), Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    test_filter, _ = _filters(root)
    _, hydra, ego, regression = _ensure_models(cfg, log, progress)
    choices = None
    val_filter = _val_filter(cfg)
    if val_filter:
        from centaur.validation import ValidationConfig, choose_on_validation, read_choices

        folder = out / "validation"
        if (folder / "choices.json").is_file():
            choices = read_choices(folder / "choices.json")
        else:
            log(f"choices on the validation split ({val_filter}) -> {folder}")
            choices = choose_on_validation(ValidationConfig(str(root), str(folder), str(hydra[cfg.seeds[0]]),
                                                            val_filter, workers=cfg.workers, bootstrap=cfg.bootstrap),
                                           log=log, progress=_stage(progress, "validation"))
    kl_path = out / "kl_threshold.json"
    if kl_path.is_file():
        kl_t = json.loads(kl_path.read_text())["threshold"]
    else:
        kl_t = kl_threshold_from_train(cfg, hydra[cfg.seeds[0]], log, progress, choices)
        kl_path.write_text(json.dumps({"threshold": kl_t, "rule": "KL quantile matching Cluster Entropy's flag rate "
                                       "at 0.8 on a sample of train tokens"}))
    rows = rows_for(cfg, hydra, ego, kl_t, choices) + regression_rows(cfg, regression)
    categories = DataRoot(root).token_categories()
    results: dict[str, dict[int | None, pd.DataFrame]] = {}
    timings: dict[str, float] = {}
    for i, row in enumerate(rows):
        kwargs = row.kwargs
        replayed = results.get(row.replay_of, {}).get(row.seed) if row.replay_of else None
        if replayed is not None and "agent_choice" in replayed:
            source = next(r for r in rows if r.name == row.replay_of and r.seed == row.seed)
            kwargs = {**kwargs, "replay": str(out / "runs" / source.folder)}
        log(f"[{i + 1}/{len(rows)}] {row.name} (seed {row.seed}) -> runs/{row.folder}"
            + (f" (replaying runs/{source.folder})" if "replay" in kwargs else ""))
        t0 = time.perf_counter()
        res = evaluate(EvalConfig(row.agent, str(root), "test", test_filter, agent_kwargs=kwargs),
                       out / "runs" / row.folder, workers=cfg.workers, categories=categories,
                       progress=_stage(progress, row.name)).results
        timings[row.folder] = time.perf_counter() - t0
        results.setdefault(row.name, {})[row.seed] = _scores(res)
    label = DataRoot(root).synthetic_label()
    text = [f"# Centaur reproduced on {'the embedded world' if label else root}\n"]
    if label:
        text.append(f"_{label}_\n")
    text.append(f"Seeds {', '.join(map(str, cfg.seeds))}; {len(next(iter(results['Human'].values())))} filtered test "
                f"tokens; our numbers in percent, the paper's (real navtest / navsafe, A100s) in the `paper` columns.\n")
    if choices:
        text.append(f"TTT settings chosen on the validation split ({choices['tokens']} navval tokens, seed "
                    f"{cfg.seeds[0]}'s model; `validation/validation.md`): `{json.dumps(choices['settings'])}`, "
                    f"Semantic Entropy's tau = {choices['tau']}. The test split was run once with them.\n")
    else:
        text.append("TTT settings: the paper's (no validation split: nothing was chosen).\n")
    text += _table1(results, cfg)
    text += _table2(results, cfg)
    text += _table3(results, cfg, kl_t, out)
    text += _table4(results, cfg, categories)
    if TF in results:
        text += _supp_table6(results, cfg)
    if cfg.supplementary:
        text += _supp_table7(results, cfg)
    if TF in results:
        text += _table8_regression(results, cfg, out)
    text += _figures(cfg, results, out, hydra[cfg.seeds[0]], test_filter)
    text.append(f"\nWall time of this reproduce call: {time.perf_counter() - t_start:.0f} s "
                f"(evaluations: {sum(timings.values()):.0f} s; runs already finished are read back).\n")
    (out / "tables.md").write_text("\n".join(text))
    json.dump({"eval_seconds": timings, "kl_threshold": kl_t}, (out / "timings.json").open("w"), indent=1)
    return out / "tables.md"


def _mean_row(per_seed: dict[int | None, pd.DataFrame]) -> tuple[np.ndarray, np.ndarray]:
    vals = np.array([[df[RESULT_COL[c]].mean() * 100 for c in COLS] for df in per_seed.values()])
    return vals.mean(axis=0), vals.std(axis=0, ddof=1) if len(vals) > 1 else np.full(len(COLS), np.nan)


def _table1(results, cfg) -> list[str]:
    base = results["Hydra (base)"]
    lines = ["\n## Table 1: deployment strategies and uncertainty measures (filtered navtest)\n",
             "| row | " + " | ".join(COLS) + " | PDMS - base [95 % CI] | paper PDMS | paper EP |",
             "|---" * (len(COLS) + 4) + "|"]
    order = ["Hydra (base)"] + [f"Fallback, {n}" for _, n, _ in MEASURE_ROWS] + \
            ["TTT, KL Divergence", "TTT, Full Entropy", "Hydra-SE (TTT, Semantic Entropy)",
             "Centaur (TTT, Cluster Entropy)", "Human"]
    for name in order:
        if name not in results:
            continue
        mean, _ = _mean_row(results[name])
        if name in ("Hydra (base)", "Human"):
            ci = "-"
        else:
            d, lo, hi, k = _pooled_diff(results[name], base, cfg.bootstrap)
            ci = f"{100 * d:+.1f} [{100 * lo:+.1f}, {100 * hi:+.1f}] ({k} seed{'s' if k > 1 else ''})"
        paper = PAPER_T1.get(name)
        lines.append(f"| {name} | " + " | ".join(f"{v:.1f}" for v in mean) + f" | {ci} | "
                     f"{'-' if paper is None else paper[5]} | {'-' if paper is None else paper[2]} |")
    return lines


def _table2(results, cfg) -> list[str]:
    lines = [f"\n## Table 2: mean +- std over seeds ({len(cfg.seeds)})\n",
             "| row | " + " | ".join(COLS) + " | paper PDMS |", "|---" * (len(COLS) + 2) + "|"]
    paper = {**PAPER_T2, **PAPER_T2_REGRESSION}
    for name in ("Centaur (TTT, Cluster Entropy)", "Hydra-SE (TTT, Semantic Entropy)", "Hydra (base)", TF_SE, TF, LTF,
                 "Ego Status MLP"):
        if name not in results:
            continue
        mean, std = _mean_row(results[name])
        cells = [f"{m:.2f}" + ("" if np.isnan(s) else f" +- {s:.2f}") for m, s in zip(mean, std)]
        lines.append(f"| {name} | " + " | ".join(cells) + f" | {paper.get(name, '-')} |")
    if len(cfg.seeds) < 2:
        lines.append("\nOne seed: no std (run with `--seeds 3`).")
    return lines


def _table3(results, cfg, kl_t, out: Path) -> list[str]:
    from centaur.failures import draw_failures, failure_table, threshold_sweep

    base = results["Hydra (base)"][cfg.seeds[0]].reset_index()
    table = failure_table(base)
    # KL at the train-derived threshold instead of failure_table's matched rate on this split
    kl = base["agent_uncertainty_kl"].to_numpy()
    fail = base["pdms"].to_numpy() == 0.0
    flag = kl > kl_t
    i = table.index[table["method"] == "KL Divergence"]
    if len(i):
        table.loc[i, ["threshold", "TPR", "accuracy", "flagged"]] = [
            kl_t, 100.0 * (flag & fail).sum() / max(1, fail.sum()), 100.0 * (flag == fail).mean(), 100.0 * flag.mean()]
    draw_failures(base, out, None)
    lines = [f"\n## Table 3: failure identification (base planner, seed {cfg.seeds[0]}; failures = PDMS 0: "
             f"{int(fail.sum())} of {len(base)})\n",
             "| uncertainty | threshold | TPR | accuracy | flagged | AUROC | paper threshold | paper TPR | paper acc. |",
             "|---|---|---|---|---|---|---|---|---|"]
    for _, r in table.iterrows():
        p = PAPER_T3.get(r["method"], (None, None, None))

        def f(v, d=1):
            return "-" if v is None or pd.isna(v) else f"{v:.{d}f}"
        lines.append(f"| {r['method']} | {f(r['threshold'], 3)} | {f(r['TPR'])} | {f(r['accuracy'])} | "
                     f"{f(r['flagged'])} | {f(r['AUROC'])} | {f(p[0], 1)} | {f(p[1])} | {f(p[2])} |")
    paper8 = {("Semantic Entropy", 0.2): (75.2, 61.9), ("Semantic Entropy", 0.5): (73.3, 62.4),
              ("Semantic Entropy", 0.8): (62.5, 72.2), ("Semantic Entropy", 1.1): (41.7, 73.2),
              ("Semantic Entropy", 1.4): (10.9, 82.5)}
    lines += ["\n### Supp. Table 8: thresholds\n", "| uncertainty | threshold | TPR | accuracy | flagged | paper TPR | "
              "paper acc. |", "|---|---|---|---|---|---|---|"]
    for _, r in threshold_sweep(base).iterrows():
        p = paper8.get((r["method"], r["threshold"]), ("-", "-"))
        lines.append(f"| {r['method']} | {r['threshold']:.1f} | {r['TPR']:.1f} | {r['accuracy']:.1f} | "
                     f"{r['flagged']:.1f} | {p[0]} | {p[1]} |")
    lines.append("\n![ROC](roc.png) ![uncertainty histograms](uncertainty_hist.png)")
    return lines


def _category_pdms(df: pd.DataFrame, categories: dict[str, str], cats: list[str]) -> list[float]:
    """Percent PDMS of one run per category of ``cats`` (NaN where it has no token), then the
    category tokens (navsafe micro), then the ordinary ones (``navsafe.evaluate.stats``)."""
    from navsafe.evaluate import stats

    codes = stats.category_codes([str(t) for t in df.index], categories, cats)
    got = {label: 100 * float(mean[0]) for label, _, mean in
           stats.category_means(df[["pdms"]].to_numpy(), codes, cats, ordinary=ORDINARY)}
    return [got.get(k, np.nan) for k in (*cats, stats.MICRO, ORDINARY)]


def _table4(results, cfg, categories) -> list[str]:
    cats = list(CATEGORY_CODES)
    cat_of = pd.Series(categories or {})
    lines = ["\n## Table 4: navsafe categories (PDMS; Overall = the category tokens)\n",
             "| row | " + " | ".join(CATEGORY_CODES[c] for c in cats) + " | Overall | ordinary |",
             "|---" * (len(cats) + 3) + "|"]
    any_df = next(iter(results["Human"].values()))
    cat = cat_of.reindex(any_df.index).fillna(ORDINARY)
    lines.append("| Num. scenarios (ours) | " + " | ".join(str(int((cat == c).sum())) for c in cats)
                 + f" | {int(cat.isin(cats).sum())} | {int((cat == ORDINARY).sum())} |")
    lines.append("| Num. scenarios (paper) | " + " | ".join(map(str, PAPER_T4_COUNTS)) + " | - |")
    paper4 = {**PAPER_T4, **PAPER_T4_REGRESSION}
    for name in ("Constant velocity", "Ego Status MLP", LTF, TF, TF_SE, "Hydra (base)", "Hydra-SE (TTT, Semantic Entropy)",
                 "Centaur (TTT, Cluster Entropy)", "PDM-Closed (privileged)", "Human"):
        if name not in results:
            continue
        v = np.array([_category_pdms(df, categories or {}, cats) for df in results[name].values()])
        m = v.mean(axis=0)
        cells = ["-" if np.isnan(x) else f"{x:.1f}" for x in m]
        if len(v) > 1:
            s = v.std(axis=0, ddof=1)
            cells = ["-" if np.isnan(x) else f"{x:.1f} +- {y:.1f}" for x, y in zip(m, s)]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
        if name in paper4:
            lines.append(f"| _{name}, paper_ | " + " | ".join(f"_{x}_" for x in paper4[name]) + " | - |")
    return lines


def _supp_table7(results, cfg) -> list[str]:
    s = cfg.seeds[0]
    lines = ["\n## Supp. Table 7: Ablations on navtest (frames, SVD, selective, asynchronous; latency on this CPU, "
             "1 torch thread)\n",
             "| row | " + " | ".join(COLS) + " | latency ms (median) | x base | amortised ms (strict) | x base | "
             "TTT steps % | paper PDMS | paper latency ms (amortised) |",
             "|---" * (len(COLS) + 8) + "|"]
    def median_latency(name: str) -> float | None:
        df = results.get(name, {}).get(s)
        return None if df is None or "agent_latency_ms" not in df else float(df["agent_latency_ms"].median())

    # each row against its own family's base planner: the TransFuser block against TransFuser
    bases = {"hydra": median_latency("Hydra (base)"), "regression": median_latency(TF)}
    for name, per_seed in results.items():
        if s not in per_seed or name in ("Human", "Constant velocity", "PDM-Closed (privileged)", "Ego Status MLP", LTF):
            continue
        df = per_seed[s]
        mean = [df[RESULT_COL[c]].mean() * 100 for c in COLS]
        lat = float(df["agent_latency_ms"].median()) if "agent_latency_ms" in df else float("nan")  # replayed: none
        base_lat = bases["regression" if name.startswith("TransFuser") else "hydra"]
        steps = 100.0 * df["agent_ttt_step"].mean() if "agent_ttt_step" in df else float("nan")
        p = {**PAPER_T6, **PAPER_T6_REGRESSION}.get(name, (PAPER_T6_VARIANTS.get(name), None))
        ratio = lat / base_lat if base_lat else float("nan")
        amort = "-"
        amort_ratio = "-"
        if "strict" in name and "agent_ttt_wait_ms" in df and df["agent_ttt_wait_ms"].notna().any():
            a = float((df["agent_latency_ms"] - df["agent_ttt_wait_ms"].fillna(0.0)).median())
            amort, amort_ratio = f"{a:.1f}", f"{a / base_lat:.2f}" if base_lat else "-"
        lat_s, ratio_s = ("-", "-") if np.isnan(lat) else (f"{lat:.1f}", f"{ratio:.2f}")
        lines.append(f"| {name} | " + " | ".join(f"{v:.1f}" for v in mean) + f" | {lat_s} | {ratio_s} | "
                     f"{amort} | {amort_ratio} | "
                     f"{'-' if np.isnan(steps) else f'{steps:.0f}'} | {p[0] if p[0] is not None else '-'} | "
                     f"{p[1] if p[1] is not None else '-'} |")
    lines.append("\nLatency: the agent's own time per token (features of the current frame, forward, uncertainty, "
                 "TTT step), without decoding the history frames' sensors, which a deployed planner did at their own "
                 "time steps (recorded apart as agent_history_features_ms), nor the record-only work after the plan "
                 "(agent_ttt_diagnostic_ms). Amortised (strict rows only, as the paper's): minus the time the current "
                 "frame waited for the history frames' gradients (agent_ttt_wait_ms), which need only past frames and "
                 "so are computed between frames when deployed. Fallback rows without a latency replay the base run's "
                 "choices and uncertainties (the same trajectories as running them; Cluster Entropy's fallback is run "
                 "and timed)." + (
                     " The hydra rows vary Centaur (Cluster Entropy), where the paper varies Hydra-SE: with tau = 0.06 "
                     "Semantic Entropy equals Cluster Entropy on nearly every token of this model (see the fallback "
                     "rows)." if "Hydra (base)" in results else ""))
    if TF in results:
        lines.append("\nThe TransFuser block is timed against TransFuser (features + forward); its TTT rows plan with "
                     "all four frames' perception and one gradient step (no asynchronous variant), its fallback rows "
                     "add the deciding uncertainty (16 draws from the NIG for Semantic Entropy).")
    return lines


def _pooled_diff(a: dict[int | None, pd.DataFrame], b: dict[int | None, pd.DataFrame], n: int,
                 col: str = "pdms") -> tuple[float, float, float, int]:
    """Paired difference ``a - b`` of ``col`` over the seeds both have (paired by token and seed:
    per token the mean over seeds), its mean and by-log percentile-bootstrap 95 % interval
    (``navsafe.evaluate.stats.paired_difference``: whole logs resampled, since a clip's frames
    are not independent); and the number of seeds."""
    from navsafe.evaluate.stats import paired_difference

    seeds = [s for s in a if s in b]
    ref = a[seeds[0]]
    d_a = np.stack([a[s][col].reindex(ref.index).to_numpy() for s in seeds])
    d_b = np.stack([b[s][col].reindex(ref.index).to_numpy() for s in seeds])
    logs = ref["log_name"].astype(str).tolist() if "log_name" in ref else [str(t) for t in ref.index]
    iv = paired_difference(d_a, d_b, logs, resamples=n)
    return iv.mean, iv.low, iv.high, len(seeds)


def _supp_table6(results, cfg) -> list[str]:
    """Supp. Table 6's regression rows, and the paired differences the report asks for."""
    lines = [f"\n## Supp. Table 6: NAVSIM v1.0 comparison to state-of-the-art (here TransFuser and TransFuser-SE, "
             f"mean over {len(cfg.seeds)} seed(s))\n",
             "| row | " + " | ".join(COLS) + " | paper (NAVSIM v1.0, one seed) |", "|---" * (len(COLS) + 2) + "|"]
    for name in (TF, LTF, TF_SE):
        if name in results:
            mean, _ = _mean_row(results[name])
            paper = PAPER_T5.get(name)
            lines.append(f"| {name} | " + " | ".join(f"{v:.1f}" for v in mean) + " | "
                         + ("-" if paper is None else ", ".join(f"{c} {v}" for c, v in zip(COLS, paper))) + " |")
    lines += ["\nPaired PDMS differences over the same test tokens (per token the mean over the seeds both rows "
              "have; percentile bootstrap over logs, 95 %):\n", "| difference | PDMS points [95 % CI] | seeds | paper |",
              "|---|---|---|---|"]
    pairs = ((TF_SE, TF, "+2.3 (supp. Table 6)"), (TF, LTF, "+0.36 (Table 2)"), ("Hydra (base)", TF, "+6.9 (supp. Table 7)"),
             ("TransFuser, TTT, Evidential", TF, "+0.8 (supp. Table 7)"))
    for a, b, paper in pairs:
        if a in results and b in results:
            m, lo, hi, k = _pooled_diff(results[a], results[b], cfg.bootstrap)
            lines.append(f"| {a} - {b} | {100 * m:+.2f} [{100 * lo:+.2f}, {100 * hi:+.2f}] | {k} | {paper} |")
    return lines


def _table8_regression(results, cfg, out: Path) -> list[str]:
    """Supp. Table 8's TransFuser rows: evidential uncertainty at 0.1-0.9, Semantic Entropy at 0.8."""
    from centaur.failures import EVIDENTIAL_SWEEP, threshold_sweep

    s0 = cfg.seeds[0]
    base = results[TF][s0].reset_index()
    fail = base["pdms"].to_numpy() == 0.0
    sweep = pd.concat([threshold_sweep(base, EVIDENTIAL_SWEEP, ("evidential",)),
                       threshold_sweep(base, (0.8,), ("semantic",))], ignore_index=True)
    lines = [f"\n## Supp. Table 8: Failure identification for TransFuser (seed {s0}; failures = PDMS 0: "
             f"{int(fail.sum())} of {len(base)})\n",
             "| uncertainty | threshold | TPR | accuracy | flagged | paper TPR | paper acc. |", "|---|---|---|---|---|---|---|"]
    for _, r in sweep.iterrows():
        p = PAPER_T8_REGRESSION.get((r["method"], round(float(r["threshold"]), 1)), ("-", "-"))
        lines.append(f"| {r['method']} | {r['threshold']:.1f} | {r['TPR']:.1f} | {r['accuracy']:.1f} | "
                     f"{r['flagged']:.1f} | {p[0]} | {p[1]} |")
    for name, flag in (("Select All", np.ones_like(fail)), ("Select None", np.zeros_like(fail))):
        p = PAPER_T8_REGRESSION[(name, None)]
        tpr = 100.0 * (flag & fail).sum() / max(1, fail.sum())
        lines.append(f"| {name} | - | {tpr:.1f} | {100.0 * (flag == fail).mean():.1f} | {100.0 * flag.mean():.1f} | "
                     f"{p[0]} | {p[1]} |")
    lines.append("\nEvidential uncertainty: the mean over the 24 regressed scalars of 1 / (1 + upsilon), the epistemic "
                 "share of the predictive variance (docs/centaur.md); the thresholds are the paper's, not tuned here.")
    return lines


def _figures(cfg, results, out: Path, checkpoint: Path, test_filter: str | None, n: int = 3) -> list[str]:
    """Fig. 4 for the tokens where TTT changed the choice and the PDMS most (seed 0)."""
    from centaur.agents import CentaurAgent
    from centaur.explain import draw_ttt_effect, ttt_effect
    from navsafe.data.loader import SceneLoader
    from navsafe.data.scene_filter import read_scene_filter

    s0 = cfg.seeds[0]
    cen, base = results["Centaur (TTT, Cluster Entropy)"][s0], results["Hydra (base)"][s0]
    delta = (cen["pdms"] - base["pdms"].reindex(cen.index)).abs()
    if "agent_choice" in cen and "agent_choice" in base:  # the runs' own choices (TTT records no base choice)
        changed = cen["agent_choice"] != base["agent_choice"].reindex(cen.index)
    else:
        changed = cen.get("agent_ttt_changed_choice", pd.Series(0.0, index=cen.index)) == 1.0
    pick = delta[changed].sort_values(ascending=False).index[:n].tolist()
    lines = [f"\n## Fig. 4 style: where TTT changed the choice most (seed {s0})\n",
             f"TTT changed the chosen trajectory on {int(changed.sum())} of {len(cen)} tokens; PDMS went up on "
             f"{int(((cen['pdms'] - base['pdms'].reindex(cen.index)) > 0).sum())} and down on "
             f"{int(((cen['pdms'] - base['pdms'].reindex(cen.index)) < 0).sum())}.\n"]
    if not pick:
        return lines
    agent = CentaurAgent(checkpoint=str(checkpoint), threads="1")
    agent.initialize()
    loader = SceneLoader(cfg.data_root, "test", read_scene_filter(test_filter) if test_filter else None,
                         sensor_config=agent.get_sensor_config())
    for token in pick:
        e = ttt_effect(agent, loader.agent_input(token), token)
        name = f"fig4_{token}.png"
        draw_ttt_effect(e, out / name, note=f"PDMS {base.loc[token, 'pdms']:.2f} (Hydra) -> {cen.loc[token, 'pdms']:.2f} "
                                           "(Centaur)")
        lines.append(f"![{token}]({name})")
    return lines
