"""``navsafe curate``: the curation sub-app, contributed through the ``navsafe.cli`` entry point.

Commands print one-line errors (exit 1) for bad input and leave the queue unchanged then; every
queue command takes ``--db``. ``navsafe label`` (the keyboard-driven labelling screen) is a
separate top-level command: :mod:`curation.label_cli`.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import typer

import curation
from curation.clip_cli import cluster_command, embed_command
from navsafe.clikit import DataRootOption, console, domain_errors, progress_bar, styled
from navsafe.errors import NavsafeError
from navsafe.safe_text import terminal

app = typer.Typer(help=(curation.__doc__ or "").split("\n")[0], no_args_is_help=True)
category_app = typer.Typer(help="The categories of a queue: list them, add one (e.g. from the NHTSA typology).",
                           no_args_is_help=True)
nhtsa_app = typer.Typer(help="The NHTSA pre-crash typology (37 scenarios): search it.", no_args_is_help=True)
app.add_typer(category_app, name="category")
app.add_typer(nhtsa_app, name="nhtsa")
app.command("embed")(embed_command)
app.command("cluster")(cluster_command)

DbOption = typer.Option(..., "--db", help="The label queue (an SQLite file, e.g. cur/queue.db).")
CuratorOption = typer.Option(..., "--curator", help="Your name, as the queue records it.")


@app.command("about")
def about() -> None:
    """Say what this package holds."""
    typer.echo((curation.__doc__ or "").strip())


def _label_line(data_label: str) -> None:
    if data_label.startswith("SYNTHETIC"):
        console.print(styled((data_label, "bold yellow")))


# ------------------------------------------------------------------------------- rank
@app.command("rank")
@domain_errors
def rank_command(
    more_runs: list[Path] = typer.Argument(None, metavar="[RUNS]...", help="More run folders (--runs A B C works)."),
    data_root: Path = DataRootOption,
    runs: list[Path] = typer.Option(None, "--runs", help="Finished `navsafe eval` run folders (one split); repeat "
                                    "or list them: --runs runs/A runs/B."),
    out: Path = typer.Option(Path("cur"), "--out", help="Folder for ranking.parquet, clips.parquet, ranking.md."),
    difficulty: bool = typer.Option(False, "--difficulty/--no-difficulty",
                                    help="Also score the vocabulary on every frame (share reaching PDMS 0.8)."),
    weight: float = typer.Option(0.5, "--weight", help="With both signals: w x P(PDMS) + (1 - w) x P(difficulty)."),
    split: str = typer.Option(None, "--split", help="Split to rank by difficulty alone (default: the runs')."),
    scene_filter: Path = typer.Option(None, "--filter", help="Scene filter of the split ranked by difficulty alone."),
    vocab: str = typer.Option("hydra_mdp_8192", "--vocab", help="Vocabulary of the difficulty."),
    workers: int = typer.Option(1, "--workers", min=1, help="Processes scoring the difficulty."),
    cache: Path = typer.Option(None, "--cache", help="Metric cache folder (default: the runs', else eval's default)."),
) -> None:
    """Rank clips and frames weakest first by the runs' mean PDMS and/or the vocabulary difficulty."""
    from curation.rank import DIFFICULTY, category_recall, rank, read_run, vocabulary_difficulty, write_ranking
    from navsafe.data.loader import SceneLoader, resolve_data_root
    from navsafe.data.root import synthetic_label

    t0 = time.perf_counter()
    runs = [*(runs or []), *(more_runs or [])]
    infos = [read_run(r) for r in runs]
    root = resolve_data_root(data_root) if (difficulty or data_root is not None) else None
    the_split = infos[0].split if infos else split
    if difficulty and the_split is None:
        raise NavsafeError("--difficulty without --runs needs --split")
    diff = None
    logs = None
    if difficulty:
        if infos:
            tokens = sorted(set.intersection(*(set(i.results.index) for i in infos)))
        else:
            from navsafe.data.scene_filter import read_scene_filter

            loader = SceneLoader(root, the_split, read_scene_filter(scene_filter) if scene_filter else None)
            tokens = loader.tokens()
            logs = {t: loader.log_of(t) for t in tokens}
        with progress_bar("vocabulary difficulty") as bar:
            diff = vocabulary_difficulty(root, the_split, tokens, out / DIFFICULTY, vocab=vocab, workers=workers,
                                         progress=bar, metric_cache=cache or next(
                                             (i.metric_cache for i in infos if i.metric_cache), None))
    label = synthetic_label(root) if root is not None else None
    ranking = rank(infos, diff, weight, split=the_split,
                   data_label=label or (infos[0].data_label if infos else "real (not synthetic)"), logs=logs)
    paths = write_ranking(ranking, out, {"runs": [str(r) for r in (runs or [])], "difficulty": difficulty,
                                         "vocab": vocab if difficulty else None}, time.perf_counter() - t0)
    _label_line(ranking.data_label)
    console.print(f"{len(ranking.clips)} clips, {len(ranking.frames)} frames of split {ranking.split} ranked "
                  f"weakest first -> {paths['ranking']}, {paths['markdown']}")
    if root is not None:
        from navsafe.data.root import DataRoot

        truth = DataRoot(root).token_categories()
        if truth is not None:
            recall = category_recall(ranking, truth)
            lines = ["| weakest clips | clips | frames held | recall of category frames | precision |", "|---|---|---|---|---|"]
            def pct(x: float, digits: int = 1) -> str:  # a share of nothing (no category frames) is no number
                return "-" if x is None or x != x else f"{100 * x:.{digits}f} %"

            lines += [f"| {pct(r.weakest_clips, 0)} | {r.clips} | {pct(r.frames_share)} | {pct(r.recall)} | "
                      f"{pct(r.precision)} |" for r in recall.itertuples()]
            text = (f"# Recall of the world's category frames by this ranking\n\n_{label}_\n\n"
                    f"Ranking: {paths['markdown'].name}; the world's manifest is the ground truth.\n\n"
                    + "\n".join(lines) + "\n")
            (out / "recall.md").write_text(text)
            console.print("\n".join(lines))


# ------------------------------------------------------------------------------- queue
@app.command("queue")
@domain_errors
def queue_command(
    db: Path = DbOption,
    source: Path = typer.Option(..., "--from", help="ranking.parquet of `navsafe curate rank` (or its folder)."),
    top: int = typer.Option(200, "--top", min=1, help="Queue the weakest TOP frames not queued yet."),
    target: int = typer.Option(None, "--target", help="Labels wanted (for the progress line); default: all queued."),
) -> None:
    """Create the label queue (or add to it) from a ranking, weakest clips first."""
    from curation.workflow import queue_from_ranking

    queue, added = queue_from_ranking(db, source, top, target)
    with queue:
        st = queue.status()
    _label_line(st["data_label"])
    console.print(f"{db}: {added} frames queued ({st['items']} in all, split {st['split']})")


@app.command("cycle")
@domain_errors
def cycle_command(
    db: Path = DbOption,
    source: Path = typer.Option(..., "--from", help="A ranking (rank again first to re-sort with new runs)."),
    top: int = typer.Option(200, "--top", min=1, help="Frames to queue for the next round."),
) -> None:
    """The next round: leave out the clips that hold a labelled frame and queue the next weakest."""
    from curation.workflow import cycle

    left_out, added = cycle(db, source, top)
    console.print(f"{db}: {left_out} clips with labels left out; {added} frames queued for the next round")


@app.command("status")
@domain_errors
def status_command(db: Path = DbOption, as_json: bool = typer.Option(False, "--json", help="Print JSON.")) -> None:
    """Counts per state, per curator and per category; progress to the target."""
    from curation.queue import LabelQueue

    with LabelQueue.open(db, read_only=True) as queue:
        st = queue.status()
    if as_json:
        typer.echo(json.dumps(st, indent=2, sort_keys=True))
        return
    _label_line(st["data_label"])
    console.print(f"{db} (split {st['split']}): {st['items']} items; "
                  + ", ".join(f"{k} {v}" for k, v in st["states"].items()))
    console.print(f"progress: {st['labelled']} / {st['target']} labelled ({100 * st['progress']:.1f} %), "
                  f"{st['safety_critical']} safety-critical")
    for who, c in sorted(st["curators"].items()):  # names from an older file may hold escapes: shown, not run
        console.print(f"  {terminal(who)}: {c['labels']} labels, {c['verdicts']} verdicts, {c['held']} held, {c['skips']} skips")
    console.print("  " + ", ".join(f"{terminal(k)} {v}" for k, v in st["categories"].items()))


@app.command("claim")
@domain_errors
def claim_command(db: Path = DbOption, curator: str = CuratorOption,
                  n: int = typer.Option(1, "--n", min=1, help="Items to claim."),
                  lease_s: float = typer.Option(600.0, "--lease-s", help="Lease of each claim [s]."),
                  verify: bool = typer.Option(False, "--verify", help="Claim labelled items to verify instead.")) -> None:
    """Claim up to N items; prints one token per line (nothing when the queue is empty)."""
    from curation.queue import LabelQueue

    with LabelQueue.open(db) as queue:
        items = queue.claim_verification(curator, n, lease_s) if verify else queue.claim(curator, n, lease_s)
    for it in items:
        typer.echo(it.token)


@app.command("submit")
@domain_errors
def submit_command(db: Path = DbOption, curator: str = CuratorOption,
                   token: str = typer.Option(..., "--token", help="The item."),
                   category: str = typer.Option(..., "--category", help="A category code (RDBT ... or none)."),
                   verify: bool = typer.Option(False, "--verify", help="A second opinion on a labelled item.")) -> None:
    """Label (or, with --verify, check) one item; exits 0 only once the label is committed."""
    from curation.queue import LabelQueue

    with LabelQueue.open(db) as queue:
        it = queue.verify(token, curator, category) if verify else queue.submit(token, curator, category)
    typer.echo(f"{it.token} {it.state} {it.verify_label if verify else it.label}")


@app.command("skip")
@domain_errors
def skip_command(db: Path = DbOption, curator: str = CuratorOption, token: str = typer.Option(..., "--token"),
                 reason: str = typer.Option(..., "--reason")) -> None:
    """Give a claimed item back with a reason."""
    from curation.queue import LabelQueue

    with LabelQueue.open(db) as queue:
        queue.skip(token, curator, reason)
    typer.echo(f"{token} skipped")


@app.command("undo")
@domain_errors
def undo_command(db: Path = DbOption, curator: str = CuratorOption) -> None:
    """Take back your last label or verdict (while it is not verified); the item is yours again."""
    from curation.queue import LabelQueue

    with LabelQueue.open(db) as queue:
        it = queue.undo(curator)
    typer.echo(f"{it.token} {it.state}")


@app.command("agreement")
@domain_errors
def agreement_command(db: Path = DbOption, as_json: bool = typer.Option(False, "--json")) -> None:
    """Cohen's kappa between first and second labels, overall and per category."""
    from curation.queue import LabelQueue, agreement

    with LabelQueue.open(db, read_only=True) as queue:
        ag = agreement(queue)
    if as_json:
        typer.echo(json.dumps(ag, indent=2, sort_keys=True))
        return
    console.print(f"{ag['pairs']} verified or disputed items, {ag['agreeing']} agreeing; kappa {ag['kappa']:.3f}")
    for code, a in ag["per_category"].items():
        console.print(f"  {code}: kappa {a['kappa']:.3f} (first {a['n_first']}, second {a['n_second']}, both {a['both']})")


@app.command("import")
@domain_errors
def import_command(csv: Path = typer.Argument(..., help="CSV with token, category[, curator]."),
                   db: Path = DbOption, curator: str = typer.Option("import", "--curator")) -> None:
    """Labels from your own tool: every row is checked before any is written."""
    from curation.workflow import import_labels

    n = import_labels(db, csv, curator)
    console.print(f"{n} labels imported into {db}")


@app.command("export")
@domain_errors
def export_command(db: Path = DbOption, out: Path = typer.Option(..., "--out", help="Folder for the split."),
                   verified_only: bool = typer.Option(False, "--verified-only", help="Only confirmed labels.")) -> None:
    """The curated split: NAVSIM scene filter, categories.csv (for `navsafe eval --categories`), datasheet."""
    from curation.workflow import export_split

    res = export_split(db, out, verified_only)
    console.print(f"{res.n_tokens} safety-critical frames -> {res.scene_filter}, {res.categories}, {res.datasheet}")


@app.command("simulate")
@domain_errors
def simulate_command(db: Path = DbOption, data_root: Path = DataRootOption,
                     curators: int = typer.Option(2, "--curators", min=1),
                     error_rate: float = typer.Option(0.05, "--error-rate"),
                     seed: int = typer.Option(0, "--seed"),
                     verify: bool = typer.Option(True, "--verify/--no-verify")) -> None:
    """Label the pending items from the embedded world's ground truth (SIMULATED curators)."""
    from curation.workflow import simulate
    from navsafe.data.loader import resolve_data_root

    root = resolve_data_root(data_root)
    with progress_bar("simulated labelling") as bar:
        rep = simulate(db, root, curators, error_rate, seed, verify, progress=bar)
    console.print(styled(("SIMULATED curators", "bold yellow"), f" ({curators}, error rate {error_rate:g}): "
                         f"{rep.labelled} labelled, {rep.verified} verified, {rep.disputed} disputed; first-label "
                         f"accuracy {100 * rep.label_accuracy:.1f} %, split precision {100 * rep.precision:.1f} %, "
                         f"recall {100 * rep.recall:.1f} %"))


@app.command("repopulate")
@domain_errors
def repopulate_command(db: Path = DbOption,
                       embeddings: Path = typer.Option(..., "--embeddings", help="`navsafe curate embed` output."),
                       category: str = typer.Option(..., "--category", help="A category code."),
                       n: int = typer.Option(20, "--n", min=1)) -> None:
    """Queue first the unlabelled frames nearest in CLIP space to a category's labelled ones."""
    from curation.workflow import repopulate

    picks = repopulate(db, embeddings, category, n)
    console.print(f"{len(picks)} frames near {category} moved to the front of {db}")
    for token, d in picks[:10]:
        console.print(f"  {token}  cosine distance {d:.4f}")


# ------------------------------------------------------------------------------- categories
@category_app.command("list")
@domain_errors
def category_list(db: Path = typer.Option(None, "--db", help="A queue (default: the shipped categories).")) -> None:
    """The categories with their keys' order, codes, names and NHTSA scenarios."""
    from curation.categories import NONE_CATEGORY, builtin_categories
    from curation.queue import LabelQueue

    if db is None:
        cats = [*builtin_categories(), NONE_CATEGORY]
    else:
        with LabelQueue.open(db, read_only=True) as queue:
            cats = queue.categories()
    for c in cats:
        console.print(f"{terminal(c.code):6s} {terminal(c.name)} [{c.source}; NHTSA {', '.join(map(str, c.nhtsa)) or '-'}]: "
                      f"{terminal(c.definition)}")


@category_app.command("add")
@domain_errors
def category_add(db: Path = DbOption, code: str = typer.Option(..., "--code"),
                 from_nhtsa: int = typer.Option(None, "--from-nhtsa", help="NHTSA pre-crash scenario number (1-37)."),
                 name: str = typer.Option(None, "--name"), definition: str = typer.Option(None, "--definition"),
                 curator: str = typer.Option("cli", "--curator")) -> None:
    """Add a category to a queue: from an NHTSA scenario, or your own name and definition."""
    from curation.categories import Category, category_from_nhtsa, validate_code
    from curation.queue import LabelQueue

    if from_nhtsa is not None:
        cat = category_from_nhtsa(from_nhtsa, code, name)
        if definition:
            cat = Category(cat.code, cat.name, definition, cat.nhtsa, cat.source)
    elif name and definition:
        cat = Category(validate_code(code), name, definition, (), "user")
    else:
        raise NavsafeError("category add: give --from-nhtsa ID, or --name and --definition")
    with LabelQueue.open(db) as queue:
        queue.add_category(cat, curator)
    console.print(f"{cat.code} ({cat.name}) added to {db}")


@nhtsa_app.command("search")
@domain_errors
def nhtsa_search(query: str = typer.Argument(..., help="A description, e.g. \"left turn across oncoming traffic\"."),
                 top: int = typer.Option(5, "--top", min=1)) -> None:
    """The pre-crash scenarios most like the description (TF-IDF), with their 2004 frequencies."""
    from curation.categories import search_nhtsa

    for m in search_nhtsa(query, top):
        console.print(f"{m.number:2d}  {m.name}  [{m.group}]  {m.share_percent:.2f} % of crashes "
                      f"({m.annual_crashes:,} / year, GES 2004)  similarity {m.similarity:.2f}")
