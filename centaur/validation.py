"""Centaur's choices made on the validation split, never on test .

On navval (the world's ``scene_filters/navval.yaml``: held-out train logs; on real data a held-out
part of navtrain) with one trained Hydra checkpoint:

1. **The cluster-vote check** (before any TTT run): per category, the PDMS of the base planner's
   top-1 choice against the "cluster vote", the best-scored trajectory within the cluster that
   holds most of the candidates' probability (``--agent hydra --agent-arg pick=cluster_vote``).
   TTT lowers the entropy of the cluster shares, so at best it moves the choice into the cluster
   the planner already favours: where the vote is no better than top-1, TTT has little to gain.
2. **tau** (Semantic Entropy's clustering threshold) by supp. C's criterion, "sufficiently large,
   minimising the number of trajectories that fall outside": the smallest tau that leaves at most
   :data:`OUTSIDE_SHARE` of the candidates (over all navval tokens) outside every anchor's radius
   in the space of the predicted subscores. No PDMS is involved.
3. **Centaur's settings**, one at a time in this order, each stage starting from the choices before
   it: clusters (directional | literal), the score temperature, the step (SGD, the paper's |
   Adam's first step), eta (a sweep for the chosen step), the buffer (current frame included |
   strict: history only). A variant replaces the current choice only when its PDMS on navval is
   higher *and* the by-log 95 % interval of the paired difference lies above 0; otherwise the
   current (the paper's) setting stays. So noise does not choose.

Every run is a ``navsafe eval`` folder under ``OUT/runs/`` (resumable); ``OUT/validation.md``
holds the tables and ``OUT/choices.json`` what was chosen, which ``reproduce`` then uses for every
TTT row of the test split.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from navsafe.categories import ORDINARY, navsafe_categories
from navsafe.errors import NavsafeError

#: supp. C's tau: at most this share of the candidates outside every anchor's radius
OUTSIDE_SHARE = 0.05
#: the paper's settings: where every stage starts, and what stays unless navval says otherwise
PAPER_SETTINGS = {"clusters": "directional", "temperature": 1.0, "step": "sgd", "lr": 1e-4, "strict": False}

Progress = Callable[[int, int, str], None]


@dataclass(frozen=True)
class ValidationConfig:
    data_root: str
    out: str
    checkpoint: str  # a Hydra checkpoint folder (``navsafe centaur train --model hydra``)
    val_filter: str  # the validation scene filter (navval.yaml)
    split: str = "trainval"
    workers: int = 1
    temperatures: tuple[float, ...] = (0.5, 1.0, 2.0)
    lrs: dict = field(default_factory=lambda: {"sgd": (1e-5, 1e-4, 1e-3, 1e-2), "adam": (1e-5, 1e-4, 1e-3)})
    bootstrap: int = 2000
    max_tokens: int | None = None  # the first N validation tokens only (tests)


@dataclass(frozen=True)
class Variant:
    stage: str
    label: str
    settings: dict

    @property
    def folder(self) -> str:
        body = "-".join(f"{k}{v}" for k, v in sorted(self.settings.items()))
        return "centaur-" + re.sub(r"[^a-z0-9_.e-]+", "", body.lower())


def _kwargs(settings: dict, checkpoint: str) -> dict[str, str]:
    return {"checkpoint": checkpoint, "threads": "1", "record_base": "false", "clusters": settings["clusters"],
            "temperature": f"{settings['temperature']:g}", "step": settings["step"], "lr": f"{settings['lr']:g}",
            "strict": str(bool(settings["strict"])).lower()}


def ttt_kwargs(choices: dict) -> dict[str, str]:
    """The agent options of the chosen settings (for every TTT row; ``tau`` for the semantic ones
    is in ``choices['tau']``)."""
    s = choices["settings"]
    return {"clusters": s["clusters"], "temperature": f"{s['temperature']:g}", "step": s["step"],
            "lr": f"{s['lr']:g}", "strict": str(bool(s["strict"])).lower()}


def choose_tau(cfg: ValidationConfig, tokens: list[str], val_filter: str, log: Callable[[str], None] = print) -> dict:
    """tau by supp. C's criterion (see the module), from the predicted subscores of the candidates
    on the validation tokens; with the share outside at the paper's 0.06 for comparison."""
    import torch

    from centaur.agents import HydraAgent
    from centaur.features import FeatureCache, build_feature_cache
    from navsafe.data.root import DataRoot

    agent = HydraAgent(checkpoint=cfg.checkpoint, threads=1)
    agent.initialize()
    if agent.unc is None:
        raise NavsafeError(f"{cfg.checkpoint}: holds no vocab_average.npy (no candidates to cluster)")
    root = DataRoot(cfg.data_root).feature_cache_dir  # training with --val-filter built them; else built here
    build_feature_cache(cfg.data_root, cfg.split, tokens, root, val_filter, agent.features_cfg, workers=cfg.workers)
    cache = FeatureCache(root, agent.features_cfg)
    near = []
    for start in range(0, len(tokens), 32):
        feats = [cache.load(t, ("image", "bev", "ego")) for t in tokens[start:start + 32]]
        batch = {k: np.stack([f[k] for f in feats]) for k in ("image", "bev", "ego")}
        with torch.no_grad():
            logits = agent.predict_logits(batch)[:, agent.unc.cand_idx]  # (B, M, 6)
        sub = torch.sigmoid(logits[..., 1:]).to(torch.float64)
        d = torch.cdist(sub, sub[:, agent.unc.anchors])  # (B, M, 5)
        near.append(d.min(dim=2).values.reshape(-1).numpy())
    dist = np.sort(np.concatenate(near))
    # inside: distance < tau (supp. C); at most k outside -> tau just above the (N - 1 - k)-th distance,
    # rounded up to 4 decimals
    k = int(np.floor(OUTSIDE_SHARE * dist.size))
    tau = math.ceil(float(np.nextafter(dist[dist.size - 1 - k], np.inf)) * 1e4) / 1e4
    out = {"tau": tau, "rule": f"smallest tau with at most {OUTSIDE_SHARE:.0%} of the candidates outside "
           "every anchor's radius (supp. C), over the validation tokens",
           "outside_at_paper_0.06": float((dist >= 0.06).mean()), "outside_at_chosen": float((dist >= tau).mean()),
           "candidates_seen": int(dist.size)}
    log(f"tau = {out['tau']} ({out['outside_at_paper_0.06']:.1%} of candidates outside at the paper's 0.06)")
    return out


def pick_stage(current: dict, tried: list[tuple[dict, float, float]]) -> dict:
    """A stage's choice: among ``tried`` ``(settings, mean PDMS, low end of the paired difference's
    interval against current)``, the highest-scoring one whose interval lies above 0; else
    ``current`` (ties: the first tried)."""
    best, best_mean = current, -math.inf
    for settings, mean, low in tried:
        if settings != current and low > 0 and mean > best_mean:
            best, best_mean = settings, mean
    return best


def _scores(res: pd.DataFrame) -> pd.DataFrame:
    from navsafe.evaluate.stats import scores_by_token

    return scores_by_token(res)


def _summary(df: pd.DataFrame, categories: dict[str, str]) -> dict[str, float]:
    cat = pd.Series({t: categories.get(t, ORDINARY) for t in df.index})
    out = {"all": 100 * float(df["pdms"].mean()), "n": int(len(df))}
    in_cat = cat != ORDINARY
    out["category"] = 100 * float(df["pdms"][in_cat].mean()) if in_cat.any() else math.nan
    for c in navsafe_categories():
        sel = cat == c.name
        out[c.code] = 100 * float(df["pdms"][sel].mean()) if sel.any() else math.nan
        out[f"n_{c.code}"] = int(sel.sum())
    return out


def choose_on_validation(cfg: ValidationConfig, log: Callable[[str], None] = print,
                         progress: Progress | None = None) -> dict:
    """Run the checks and sweeps of the module on the validation split; writes and returns the
    choices (``OUT/choices.json``) and writes ``OUT/validation.md``. Resumable: finished runs are
    read back."""
    from navsafe.data.loader import SceneLoader
    from navsafe.data.root import DataRoot
    from navsafe.data.scene_filter import read_scene_filter, write_scene_filter
    from navsafe.evaluate.run import EvalConfig, evaluate
    from navsafe.evaluate.stats import paired_difference

    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    flt = read_scene_filter(cfg.val_filter)
    tokens = SceneLoader(cfg.data_root, cfg.split, flt).tokens()
    if not tokens:
        raise NavsafeError(f"{cfg.val_filter}: selects no token of split {cfg.split!r}")
    val_filter = cfg.val_filter
    if cfg.max_tokens is not None and len(tokens) > cfg.max_tokens:
        import dataclasses

        tokens = sorted(tokens)[: cfg.max_tokens]
        val_filter = str(out / "validation_tokens.yaml")
        write_scene_filter(val_filter, dataclasses.replace(flt, tokens=tuple(tokens)))
    data = DataRoot(cfg.data_root)
    categories = data.token_categories()
    ck = str(Path(cfg.checkpoint).resolve())

    def run(agent: str, kwargs: dict, folder: str, what: str) -> pd.DataFrame:
        log(f"validation: {what} -> runs/{folder}")
        res = evaluate(EvalConfig(agent, cfg.data_root, cfg.split, val_filter, agent_kwargs=kwargs),
                       out / "runs" / folder, workers=cfg.workers, categories=categories,
                       progress=None if progress is None else (lambda d, n, w="": progress(d, n, f"{what}  {w}"))).results
        return _scores(res)

    top1 = run("hydra", {"checkpoint": ck, "threads": "1"}, "hydra-top1", "Hydra top-1")
    vote = run("hydra", {"checkpoint": ck, "threads": "1", "pick": "cluster_vote"}, "hydra-cluster-vote",
               "Hydra cluster vote")
    logs = top1["log_name"].astype(str).tolist() if "log_name" in top1 else list(top1.index)
    tau = choose_tau(cfg, list(top1.index), val_filter, log)

    current = dict(PAPER_SETTINGS)
    rows: list[dict] = []
    cache: dict[str, pd.DataFrame] = {}

    def evaluate_variant(v: Variant) -> pd.DataFrame:
        if v.folder not in cache:
            cache[v.folder] = run("centaur", _kwargs(v.settings, ck), v.folder, f"{v.stage}: {v.label}")
        return cache[v.folder]

    stages: list[tuple[str, list[tuple[str, dict]]]] = [
        ("clusters", [(c, {"clusters": c}) for c in ("directional", "literal")]),
        ("temperature", [(f"T = {t:g}", {"temperature": t}) for t in cfg.temperatures]),
        ("step", [(s, {"step": s}) for s in ("sgd", "adam")]),
        ("eta", None),  # filled with the chosen step's sweep
        ("buffer", [("current frame included", {"strict": False}), ("strict (history only)", {"strict": True})]),
    ]
    for stage, options in stages:
        if options is None:
            options = [(f"eta = {lr:g}", {"lr": lr}) for lr in cfg.lrs[current["step"]]]
        base_settings = dict(current)
        base = evaluate_variant(Variant(stage, "current", base_settings))
        tried: list[tuple[dict, float, float]] = []
        for label, change in options:
            settings = {**current, **change}
            df = evaluate_variant(Variant(stage, label, settings))
            iv = paired_difference(df["pdms"].reindex(base.index).to_numpy() * 100, base["pdms"].to_numpy() * 100,
                                   logs, resamples=cfg.bootstrap)
            summary = _summary(df, categories)
            rows.append({"stage": stage, "variant": label, "settings": settings, **summary,
                         "diff": iv.mean, "low": iv.low, "high": iv.high,
                         "vs_top1": 100 * float((df["pdms"] - top1["pdms"].reindex(df.index)).mean())})
            tried.append((settings, 100 * float(df["pdms"].mean()), iv.low))
        current = pick_stage(base_settings, tried)
        rows.append({"stage": stage, "chosen": {k: current[k] for k in current}})
    choices = {"settings": current, "tau": tau["tau"], "tau_detail": tau, "paper_settings": PAPER_SETTINGS,
               "validation_filter": str(Path(cfg.val_filter).resolve()), "tokens": len(top1),
               "checkpoint": ck, "rule": "A variant replaces the current setting only when its navval PDMS is "
               "higher and the by-log 95 % interval of the paired difference lies above 0"}
    (out / "choices.json").write_text(json.dumps(choices, indent=1))
    (out / "validation.md").write_text(_report(cfg, top1, vote, categories, tau, rows, choices, data))
    pd.DataFrame([r for r in rows if "variant" in r]).assign(settings=lambda d: d["settings"].map(json.dumps)).to_csv(
        out / "validation.csv", index=False)
    return choices


def _fmt(v: float) -> str:
    return "-" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.1f}"


def _report(cfg, top1, vote, categories, tau, rows, choices, data) -> str:
    label = data.synthetic_label()
    codes = [c.code for c in navsafe_categories()]
    t1, cv = _summary(top1, categories), _summary(vote, categories)
    changed = float((top1["agent_choice"] != vote["agent_choice"].reindex(top1.index)).mean()) \
        if "agent_choice" in top1 and "agent_choice" in vote else math.nan
    lines = ["# Centaur's choices on the validation split\n"]
    if label:
        lines.append(f"_{label}_\n")
    lines.append(f"Validation filter `{Path(cfg.val_filter).name}`: {t1['n']} tokens "
                 f"({sum(t1[f'n_{c}'] for c in codes)} in a category); checkpoint `{Path(cfg.checkpoint).name}`. "
                 "PDMS in percent, invalid = 0.\n")
    lines += ["## The cluster-vote check (before any TTT run)\n",
              "Top-1: the base planner's choice. Cluster vote: the best-scored trajectory within the cluster of "
              f"most candidate probability; it differs from top-1 on {changed:.1%} of the tokens.\n",
              "| pick | all | category tokens | " + " | ".join(codes) + " |", "|---" * (len(codes) + 3) + "|",
              "| tokens | " + f"{t1['n']} | {sum(t1[f'n_{c}'] for c in codes)} | "
              + " | ".join(str(t1[f"n_{c}"]) for c in codes) + " |"]
    for name, s in (("top-1", t1), ("cluster vote", cv)):
        lines.append(f"| {name} | {_fmt(s['all'])} | {_fmt(s['category'])} | " + " | ".join(_fmt(s[c]) for c in codes) + " |")
    lines += ["\n## tau (Semantic Entropy)\n", f"{tau['rule']}: **tau = {tau['tau']}** "
              f"({tau['outside_at_chosen']:.1%} outside; at the paper's 0.06: {tau['outside_at_paper_0.06']:.1%} "
              f"outside; {tau['candidates_seen']} candidate predictions).\n",
              "\n## Centaur's settings, one stage at a time\n",
              f"Each stage starts from the choices before it. {choices['rule']}. Difference: against the stage's "
              "current setting, paired by token, by-log 95 % interval; `vs top-1`: against the base planner.\n",
              "| stage | variant | all | category tokens | " + " | ".join(codes) + " | difference [95 % CI] | vs top-1 |",
              "|---" * (len(codes) + 6) + "|"]
    for r in rows:
        if "chosen" in r:
            lines.append(f"| {r['stage']} | **chosen: {', '.join(f'{k}={v}' for k, v in r['chosen'].items())}** |"
                         + " |" * (len(codes) + 4))
            continue
        lines.append(f"| {r['stage']} | {r['variant']} | {_fmt(r['all'])} | {_fmt(r['category'])} | "
                     + " | ".join(_fmt(r[c]) for c in codes)
                     + f" | {r['diff']:+.2f} [{r['low']:+.2f}, {r['high']:+.2f}] | {r['vs_top1']:+.2f} |")
    lines.append(f"\nChosen for the test split: `{json.dumps(choices['settings'])}`, tau = {choices['tau']}.\n")
    return "\n".join(lines)


def read_choices(path: str | Path) -> dict:
    """``choices.json`` as written by :func:`choose_on_validation`, checked."""
    from navsafe.user_files import read_json

    choices = read_json(path, "choices file")
    missing = {"settings", "tau"} - set(choices)
    if missing or set(PAPER_SETTINGS) - set(choices.get("settings", {})):
        raise NavsafeError(f"{path}: not a choices file of `centaur validate` (missing {sorted(missing) or 'settings'})")
    return choices


__all__ = ["OUTSIDE_SHARE", "PAPER_SETTINGS", "ValidationConfig", "Variant", "choose_on_validation", "choose_tau",
           "pick_stage",
           "read_choices", "ttt_kwargs"]
