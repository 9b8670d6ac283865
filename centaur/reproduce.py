"""``navsafe centaur reproduce``: the seed paper's scoring-planner tables on one world: the run
order (this module), the paper's numbers (:mod:`centaur.paper`) and the public table builders
(:mod:`centaur.tables`).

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

from centaur import tables
from centaur.paper import (  # noqa: F401 - COLS, RESULT_COL, CATEGORY_CODES: names callers read here
    CATEGORY_CODES,
    COLS,
    LTF,
    MEASURE_ROWS,
    RESULT_COL,
    TF,
    TF_SE,
)
from centaur.tables import scores as _scores  # noqa: F401 - the old private names, for callers
from navsafe.data.root import DataRoot
from navsafe.errors import NavsafeError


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
    regression: bool = True  # also the TransFuser / LTF / TransFuser-SE rows
    train_sample: int = 300  # train tokens for KL's threshold
    bootstrap: int = 2000
    #: where the world has navval: hydra early-stopped on it, Centaur's settings chosen on it
    validation: bool = True
    epochs: int | None = None  # hydra's (with validation: at most); None: the preset's (train.default_epochs)
    patience: int | None = 4
    val_targets: str | None = None  # targets of the validation tokens (else OUT/targets_val)
    #: the rows of the seeds after the first: ``all``, or ``table2`` (Hydra, Ego Status MLP, Hydra-SE,
    #: Centaur: Tables 2 and 4 over every seed; the other rows' differences then rest on the first seed,
    #: and Table 1 says so)
    extra_seed_rows: str = "all"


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
    from centaur.families import family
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
                scoring = family(kind).targets == "required"  # the scoring planner: targets, early stopping
                train(TrainConfig(model=kind, data_root=str(root), out=str(folder), seed=s, preset=cfg.preset,
                                  scene_filter=train_filter, targets=str(targets) if scoring else None,
                                  epochs=cfg.epochs if scoring else 30, workers=cfg.workers,
                                  **(early if scoring else {})),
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

    if cfg.extra_seed_rows not in ("all", "table2"):
        raise NavsafeError(f"extra_seed_rows={cfg.extra_seed_rows!r}: expected all or table2")
    for s in cfg.seeds:
        ck = {"checkpoint": str(hydra[s]), "threads": "1", **chosen}
        ttt = ttt_kwargs_of(hydra[s])
        rows.append(Row("Hydra (base)", "hydra", ck, s))
        rows.append(Row("Ego Status MLP", "ego_status_mlp", {"checkpoint": str(ego[s])}, s))
        if s != cfg.seeds[0] and cfg.extra_seed_rows == "table2":
            rows.append(Row("Hydra-SE (TTT, Semantic Entropy)", "hydra_se", ttt, s))
            rows.append(Row("Centaur (TTT, Cluster Entropy)", "centaur", ttt, s))
            continue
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


def _gap(cfg: ReproduceConfig, hydra: dict[int, Path], train_targets: Path, base: dict, log) -> dict:
    """Per seed the base planner's top-1 PDMS on train (a targets lookup), validation (training's
    ``val_pdms`` at the selected epoch) and test (its run); cached in ``OUT/gap.json``."""
    from centaur.gap import pick_pdms

    path = Path(cfg.out) / "gap.json"
    cached = json.loads(path.read_text()) if path.is_file() else {}
    _, train_filter = _filters(Path(cfg.data_root))
    out = {}
    for s in cfg.seeds:
        entry = dict(cached.get(str(s), {}))
        if "train" not in entry:
            log(f"train / validation / test gap: hydra seed {s} on the train tokens")
            entry["train"], entry["train_tokens"] = pick_pdms(hydra[s], cfg.data_root, "trainval", train_filter,
                                                              train_targets, workers=cfg.workers)
        losses = hydra[s] / "losses.json"
        selected = json.loads((hydra[s] / "config.json").read_text()).get("selected", {})
        if losses.is_file():
            history = {h["epoch"]: h for h in json.loads(losses.read_text())}
            entry["val"] = history.get(selected.get("epoch"), {}).get("val_pdms")
            entry["epoch"], entry["epochs_run"] = selected.get("epoch"), len(history)
        if s in base:
            entry["test"] = float(base[s]["pdms"].mean())
        out[str(s)] = entry
    path.write_text(json.dumps(out, indent=1))
    return out


def reproduce(cfg: ReproduceConfig, log: Callable[[str], None] = print, progress: Progress | None = None) -> Path:
    """Every row of the report (see the module); ``progress(done, total, what)`` hears of each
    stage's tokens (targets, training steps, each evaluated row), ``what`` naming the stage."""
    import torch  # noqa: F401 - before the first worker pool: its fork server then preloads torch for every row

    from navsafe.evaluate.run import EvalConfig, evaluate

    t_start = time.perf_counter()
    root, out = Path(cfg.data_root), Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    test_filter, _ = _filters(root)
    train_targets, hydra, ego, regression = _ensure_models(cfg, log, progress)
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
        results.setdefault(row.name, {})[row.seed] = tables.scores(res)
    gap = _gap(cfg, hydra, train_targets, results.get("Hydra (base)", {}), log)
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
    text += tables.table1(results, cfg)
    text += tables.gap_table(gap)
    text += tables.table2(results, cfg)
    text += tables.table3(results, cfg, kl_t, out)
    text += tables.table4(results, cfg, categories)
    if TF in results:
        text += tables.supp_table6(results, cfg)
    if cfg.supplementary:
        text += tables.supp_table7(results, cfg)
    if TF in results:
        text += tables.table8_regression(results, cfg, out)
    text += tables.figures(cfg, results, out, hydra[cfg.seeds[0]], test_filter)
    text.append(f"\nWall time of this reproduce call: {time.perf_counter() - t_start:.0f} s "
                f"(evaluations: {sum(timings.values()):.0f} s; runs already finished are read back).\n")
    (out / "tables.md").write_text("\n".join(text))
    json.dump({"eval_seconds": timings, "kl_threshold": kl_t}, (out / "timings.json").open("w"), indent=1)
    return out / "tables.md"
