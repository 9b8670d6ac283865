"""The train / validation / test gap of a scoring planner: the true PDMS of its pick on each split.

On a split with targets (``navsafe centaur targets``: the PDMS of every vocabulary trajectory per
token, as ``navsafe eval`` scores it), the PDMS of the planner's top-1 choice is a lookup, so the
train split needs no evaluation run. The validation number is the same lookup on navval (what
training's early stopping read: ``losses.json``'s ``val_pdms`` at the selected epoch); the test
number is the base planner's ``navsafe eval`` run.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from navsafe.errors import NavsafeError


def pick_pdms(checkpoint: str | Path, data_root: str | Path, split: str, scene_filter: str | Path | None,
              targets: str | Path, batch: int = 32, workers: int = 1) -> tuple[float, int]:
    """(mean true PDMS of the hydra checkpoint's top-1 choice, tokens) over the filter's tokens;
    features from the data root's feature cache (built where missing)."""
    import torch

    from centaur.agents import HydraAgent
    from centaur.features import FeatureCache, build_feature_cache
    from centaur.targets import Targets
    from navsafe.data.loader import SceneLoader
    from navsafe.data.root import DataRoot
    from navsafe.data.scene_filter import read_scene_filter

    agent = HydraAgent(checkpoint=str(checkpoint), threads=1)
    agent.initialize()
    tokens = SceneLoader(data_root, split, read_scene_filter(scene_filter) if scene_filter else None).tokens()
    tg = Targets(targets)
    missing = [t for t in tokens if t not in tg]
    if missing:
        raise NavsafeError(f"{len(missing)} of {len(tokens)} tokens have no targets in {targets} (first {missing[0]})")
    root = DataRoot(data_root).feature_cache_dir
    build_feature_cache(str(data_root), split, tokens, root, str(scene_filter) if scene_filter else None,
                        agent.features_cfg, workers=workers)
    cache = FeatureCache(root, agent.features_cfg)
    picked = []
    for start in range(0, len(tokens), batch):
        part = tokens[start:start + batch]
        feats = [cache.load(t, ("image", "bev", "ego")) for t in part]
        with torch.no_grad():
            choice = agent.choose({k: np.stack([f[k] for f in feats]) for k in ("image", "bev", "ego")})
        picked += [float(tg.load(t)[int(c), -1]) for t, c in zip(part, choice)]
    return float(np.mean(picked)) if picked else float("nan"), len(picked)
