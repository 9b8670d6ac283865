"""Ranking, queueing, the simulated curator, cycle, import and export on a tiny embedded world,
through the `navsafe curate` commands where a curator would use them."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from curation.queue import LABELLED, PENDING, LabelQueue, QueueError
from curation.rank import category_recall, rank, read_run
from curation.workflow import cycle, import_labels, queue_from_ranking, world_truth
from navsafe.cli import build_app
from navsafe.data.scene_filter import read_scene_filter
from navsafe.evaluate.categories import read_category_map
from navsafe.evaluate.run import EvalConfig, evaluate, world_categories
from navsafe.vocab import load_vocabulary, save_vocabulary
from navsafe.world.generate import generate_world

runner = CliRunner()


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    base = tmp_path_factory.mktemp("cur")
    root = base / "world"
    generate_world(root, "tiny", seed=2, split_filter=False)
    runs = {}
    for agent in ("constant_velocity", "human"):
        runs[agent] = evaluate(EvalConfig(agent, str(root), "test"), base / "runs" / agent, workers=1).run_dir
    # the tiny preset has ordinary logs only: make the two test clips that hold most of constant
    # velocity's weakest frames category clips in its manifest (the ground truth the simulated
    # curator and the recall read), so that the queue of the weakest frames meets both kinds
    path = root / "navsafe_world" / "token_categories.csv"
    truth = pd.read_csv(path, dtype=str)
    cv = pd.read_parquet(runs["constant_velocity"] / "results.parquet").sort_values(["pdms", "token"])
    weakest = truth.set_index("token").loc[cv["token"].head(12), "log_name"]
    logs = list(weakest.value_counts().index[:2])
    truth.loc[truth["log_name"] == logs[0], "category"] = "Roundabout"
    truth.loc[truth["log_name"] == logs[-1], "category"] = "Yielding"
    truth.to_csv(path, index=False)
    return {"root": root, "base": base, "runs": runs}


def cli(*args: str):
    return runner.invoke(build_app(strict=True), list(args))


def test_rank_orders_clips_weakest_first_and_means_the_runs(world):
    cv, human = read_run(world["runs"]["constant_velocity"]), read_run(world["runs"]["human"])
    r = rank([cv, human])
    frames = r.frames
    token = frames["token"].iloc[0]
    assert frames.loc[0, "pdms"] == pytest.approx((cv.results.loc[token, "pdms"] + human.results.loc[token, "pdms"]) / 2)
    assert np.all(np.diff(r.clips["score"]) >= 0)  # clips weakest first
    assert list(frames["rank"]) == list(range(len(frames)))
    assert np.all(np.diff(frames["clip_rank"]) >= 0)  # frames grouped by clip in that order
    clip_means = frames.groupby("log_name")["score"].mean()
    assert clip_means[r.clips["log_name"].iloc[0]] == pytest.approx(r.clips["score"].min())
    # the first run with trajectories gives the planner's poses (constant velocity: straight ahead)
    poses = np.asarray(list(frames.loc[0, "planner_poses"]), dtype=float)
    assert poses.shape == (8, 3) and np.allclose(poses[:, 1:], 0.0, atol=1e-9)
    recall = category_recall(r, world_categories(world["root"]))
    assert np.all(np.diff(recall["recall"]) >= 0) and 0.0 <= recall["recall"].iloc[-1] <= 1.0
    # by hand: if the category frames are exactly those of the weakest clip, the weakest 10 % of
    # clips (at least one clip) recall all of them
    weakest = set(frames.loc[frames["clip_rank"] == 0, "token"])
    hand = category_recall(r, {t: ("Roundabout" if t in weakest else "ordinary") for t in frames["token"]})
    assert hand["recall"].iloc[0] == 1.0 and hand["precision"].iloc[0] == pytest.approx(
        len(weakest) / (frames["clip_rank"] < hand["clips"].iloc[0]).sum())


def test_difficulty_is_the_share_of_the_vocabulary_reaching_0_8_and_is_cached(world, tmp_path):
    from curation.rank import vocabulary_difficulty
    from navsafe.data.loader import SceneLoader
    from navsafe.pdms.api import score_trajectories
    from navsafe.pdms.cache_store import MetricCacheStore

    v = load_vocabulary("hydra_mdp_8192").poses
    small = save_vocabulary(v[np.sort(np.random.default_rng(0).choice(len(v), 64, replace=False))], tmp_path / "v64.npy")
    loader = SceneLoader(world["root"], "test")
    tokens = loader.tokens()[:3]
    cache = tmp_path / "difficulty.parquet"
    run = read_run(world["runs"]["human"])
    d = vocabulary_difficulty(world["root"], "test", tokens, cache, vocab=str(small), metric_cache=run.metric_cache)
    store = MetricCacheStore(run.metric_cache)
    vocab = load_vocabulary(str(small))
    by_hand = (score_trajectories(vocab.poses, store.load(tokens[1]).scoring_context(),
                                  interval_s=vocab.interval_s)["score"] >= 0.8).mean()
    assert d[tokens[1]] == pytest.approx(by_hand)
    before = cache.stat().st_mtime_ns
    again = vocabulary_difficulty(world["root"], "test", tokens, cache, vocab=str(small), metric_cache=run.metric_cache)
    assert again.equals(d) and cache.stat().st_mtime_ns == before  # served from the cache
    with pytest.raises(ValueError, match="not in split"):
        vocabulary_difficulty(world["root"], "test", ["nope"], cache, vocab=str(small), metric_cache=run.metric_cache)
    # combined ranking: percentile ranks of both signals
    r = rank([read_run(world["runs"]["constant_velocity"])], pd.Series(dict(zip(tokens, [0.1, 0.5, 0.9]))).reindex(
        loader.tokens()).fillna(0.2), weight=0.5)
    f = r.frames.set_index("token")
    expected = 0.5 * f["pdms"].rank(pct=True) + 0.5 * f["difficulty"].rank(pct=True)
    assert np.allclose(f["score"], expected)


def test_runs_of_different_splits_are_refused(world, tmp_path):
    run = Path(world["runs"]["human"])
    other = tmp_path / "other"
    other.mkdir()
    for name in ("results.parquet", "trajectories.parquet"):
        (other / name).write_bytes((run / name).read_bytes())
    manifest = json.loads((run / "manifest.json").read_text())
    (other / "manifest.json").write_text(json.dumps({**manifest, "split": "trainval"}))
    res = cli("curate", "rank", "--runs", str(run), "--runs", str(other), "--out", str(tmp_path / "cur"))
    assert res.exit_code == 1 and "different splits" in res.output and not (tmp_path / "cur").exists()
    res = cli("curate", "rank", "--runs", str(tmp_path / "missing"), "--out", str(tmp_path / "cur"))
    assert res.exit_code == 1 and "not a finished eval run" in res.output


def test_the_whole_cycle_through_the_cli(world, tmp_path):
    root, cur = world["root"], tmp_path / "cur"
    res = cli("curate", "rank", "--data-root", str(root), "--runs", str(world["runs"]["constant_velocity"]),
              "--out", str(cur))
    assert res.exit_code == 0, res.output
    assert "SYNTHETIC" in res.output and (cur / "recall.md").is_file() and (cur / "ranking.md").is_file()
    db = cur / "queue.db"
    res = cli("curate", "queue", "--db", str(db), "--from", str(cur / "ranking.parquet"), "--top", "12")
    assert res.exit_code == 0, res.output
    ranking = pd.read_parquet(cur / "ranking.parquet")
    # claim prints tokens, weakest first; submit exits 0 with the label committed
    res = cli("curate", "claim", "--db", str(db), "--curator", "alice", "--n", "2")
    claimed = res.output.split()
    assert claimed == list(ranking["token"][:2])
    res = cli("curate", "submit", "--db", str(db), "--curator", "alice", "--token", claimed[0], "--category", "RDBT")
    assert res.exit_code == 0
    with LabelQueue.open(db) as q:
        assert q.item(claimed[0]).label == "RDBT"
    res = cli("curate", "submit", "--db", str(db), "--curator", "bob", "--token", claimed[1], "--category", "RDBT")
    assert res.exit_code == 1 and "claimed by alice" in res.output
    res = cli("curate", "submit", "--db", str(db), "--curator", "alice", "--token", claimed[1], "--category", "QQ")
    assert res.exit_code == 1 and "unknown category" in res.output
    res = cli("curate", "skip", "--db", str(db), "--curator", "alice", "--token", claimed[1], "--reason", "dark")
    assert res.exit_code == 0  # back in the queue for the others
    # new category from the NHTSA typology, then the simulated curators label the rest
    assert cli("curate", "category", "add", "--db", str(db), "--from-nhtsa", "29", "--code", "LTAP").exit_code == 0
    res = cli("curate", "simulate", "--db", str(db), "--data-root", str(root), "--curators", "2", "--error-rate", "0")
    assert res.exit_code == 0, res.output
    assert "SIMULATED" in res.output
    st = json.loads(cli("curate", "status", "--db", str(db), "--json").output)
    assert st["states"][PENDING] == 0 and st["labelled"] == 12
    truth = world_truth(root)
    with LabelQueue.open(db) as q:
        for it in q.items():
            if it.labeller and it.labeller.startswith("simulated"):
                assert it.label == truth[it.token]  # error rate 0: the ground truth
    # export: NAVSIM scene filter + categories for `navsafe eval --categories` + datasheet
    res = cli("curate", "export", "--db", str(db), "--out", str(tmp_path / "split"))
    assert res.exit_code == 0, res.output
    sf = read_scene_filter(tmp_path / "split" / "navsafe_split.yaml")
    cats = read_category_map(tmp_path / "split" / "categories.csv")
    assert set(sf.tokens) == set(cats) and "none" not in set(cats.values()) and len(cats) > 0
    assert all(truth[t] != "none" for t in cats if t != claimed[0])
    sheet = (tmp_path / "split" / "datasheet.md").read_text()
    assert "SYNTHETIC" in sheet and "simulated curator" in sheet
    # the next cycle leaves out the clips with labels
    left_out, added = cycle(db, cur / "ranking.parquet", 5)
    with LabelQueue.open(db) as q:
        new = [it for it in q.items([PENDING])]
        labelled_logs = {it.log_name for it in q.items() if it.label}
    assert added == len(new) and left_out == len(labelled_logs)
    assert not {it.log_name for it in new} & labelled_logs


def _queue_of_the_human_run(world, cur: Path):
    """The human run ranked into ``cur`` and its 6 weakest frames queued; the ranking."""
    from curation.rank import write_ranking

    r = rank([read_run(world["runs"]["human"])])
    write_ranking(r, cur, {}, 0.0)
    q, _ = queue_from_ranking(cur / "queue.db", cur / "ranking.parquet", 6)
    q.close()
    return r


def test_import_checks_every_row_before_writing(world, tmp_path):
    cur = tmp_path / "cur"
    r = _queue_of_the_human_run(world, cur)
    tokens = list(r.frames["token"][:3])
    bad = tmp_path / "bad.csv"
    pd.DataFrame({"token": tokens, "category": ["RDBT", "Yielding", "NOPE"]}).to_csv(bad, index=False)
    with pytest.raises(QueueError, match="line 4.*unknown category"):
        import_labels(cur / "queue.db", bad, "team")
    with LabelQueue.open(cur / "queue.db") as q:
        assert not q.items([LABELLED])  # nothing written
    # a token repeated within the file, or a curator name with a terminal escape: refused whole
    rep = tmp_path / "repeat.csv"
    pd.DataFrame({"token": [tokens[0], tokens[1], tokens[0]], "category": ["RDBT", "RDBT", "YLD"]}).to_csv(rep, index=False)
    with pytest.raises(QueueError, match="line 4: token .* repeats line 2; nothing was imported"):
        import_labels(cur / "queue.db", rep, "team")
    esc = tmp_path / "escape.csv"
    pd.DataFrame({"token": tokens[:1], "category": ["RDBT"], "curator": ["\x1b[2Jmallory"]}).to_csv(esc, index=False)
    with pytest.raises(QueueError, match="give a printable name"):
        import_labels(cur / "queue.db", esc, "team")
    with LabelQueue.open(cur / "queue.db") as q:
        assert not q.items([LABELLED])
    good = tmp_path / "good.csv"
    pd.DataFrame({"token": tokens[:2], "category": ["RDBT", "Yielding"]}).to_csv(good, index=False)
    res = cli("curate", "import", str(good), "--db", str(cur / "queue.db"), "--curator", "team")
    assert res.exit_code == 0, res.output
    with LabelQueue.open(cur / "queue.db") as q:
        assert [q.item(t).label for t in tokens[:2]] == ["RDBT", "YLD"]
    # a ranking of another split is refused by the queue
    other = r.frames.assign(split="trainval")
    other_dir = tmp_path / "other"
    other_dir.mkdir()
    other.to_parquet(other_dir / "ranking.parquet")
    res = cli("curate", "queue", "--db", str(cur / "queue.db"), "--from", str(other_dir / "ranking.parquet"))
    assert res.exit_code == 1 and "split 'trainval'" in res.output


def test_nhtsa_search_cli():
    res = cli("curate", "nhtsa", "search", "left turn across oncoming traffic", "--top", "2")
    assert res.exit_code == 0
    assert {int(line.split()[0]) for line in res.output.strip().splitlines()} == {27, 29}


def test_repopulate_moves_the_nearest_frames_in_clip_space_to_the_front(world, tmp_path):
    from curation.clip_embed import read_embeddings
    from curation.rank import write_ranking

    emb_dir = tmp_path / "emb"
    res = cli("curate", "embed", "--data-root", str(world["root"]), "--model", "navsafe-tiny-test", "--pretrained",
              "random", "--out", str(emb_dir), "--cache", str(tmp_path / "clip_cache"))
    assert res.exit_code == 0, res.output
    cur = tmp_path / "cur"
    write_ranking(rank([read_run(world["runs"]["human"])]), cur, {}, 0.0)
    q, _ = queue_from_ranking(cur / "queue.db", cur / "ranking.parquet", 8)  # the rest of the split is not queued
    seed = q.claim("alice", 1)[0].token
    q.submit(seed, "alice", "UNPL")
    q.close()
    res = cli("curate", "repopulate", "--db", str(cur / "queue.db"), "--embeddings", str(emb_dir), "--category",
              "UNPL", "--n", "4")
    assert res.exit_code == 0, res.output
    emb, x, _ = read_embeddings(emb_dir)
    tokens = list(emb["token"])
    dist = 1.0 - x @ x[tokens.index(seed)]
    nearest = [tokens[i] for i in np.argsort(dist, kind="stable") if tokens[i] != seed][:4]
    with LabelQueue.open(cur / "queue.db") as q:
        front = [it.token for it in q.claim("bob", 4)]
    assert front == nearest  # queued first (added if they were not queued), nearest first
    res = cli("curate", "repopulate", "--db", str(cur / "queue.db"), "--embeddings", str(emb_dir), "--category",
              "RDBT", "--n", "4")
    assert res.exit_code == 1 and "no labelled token" in res.output


def test_export_neutralises_formulas_and_leaves_no_half_written_files(world, tmp_path):
    from curation.workflow import export_split

    cur = tmp_path / "cur"
    r = _queue_of_the_human_run(world, cur)
    csv = tmp_path / "labels.csv"
    pd.DataFrame({"token": list(r.frames["token"][:2]), "category": ["RDBT", "YLD"],
                  "curator": ["=HYPERLINK(\"x\")", "@SUM(1)"]}).to_csv(csv, index=False)
    import_labels(cur / "queue.db", csv, "team")
    res = export_split(cur / "queue.db", tmp_path / "split")
    cells = pd.read_csv(res.categories, dtype=str)["curators"].tolist()
    assert sorted(cells) == sorted(["'=HYPERLINK(\"x\")", "'@SUM(1)"])
    assert sorted(p.name for p in (tmp_path / "split").iterdir()) == ["categories.csv", "datasheet.md",
                                                                     "navsafe_split.yaml"]
