"""CLIP embeddings of a split's front-camera frames, cached by image content.

One embedding per scene token: the ``CAM_F0`` image of the token's current frame (the last
history frame), through an open_clip image tower, L2-normalised, float32 ``(D,)``.

Models (:func:`resolve_clip`):

* an open_clip model with a pretrained tag (``ViT-B-32`` / ``laion2b_s34b_b79k`` by default),
  read from the Hugging Face cache. Nothing is downloaded when the weights are not there and
  ``HF_HUB_OFFLINE`` is set or the hub cannot be reached: a one-line ``ValueError`` says what to do;
* a local checkpoint (``--checkpoint FILE``: an open_clip state dict, ``.pt``/``.bin`` read with
  ``torch.load(weights_only=True)`` or ``.safetensors``), its sha256 in every manifest;
* random weights, only when asked for (``pretrained="random"``), seeded (seed 0): every output
  then says that the embeddings carry no learned meaning;
* ``navsafe-tiny-test``: a tiny ViT (image 64 px, patch 16, width 64, 2 layers, embedding 32) with
  random weights, for tests and demos (milliseconds per image on a CPU).

Cache: ``CACHE/<model_key>/<sha[:2]>/<sha>.npy``, one float32 ``(D,)`` array per image, keyed by
the sha256 of the image file's bytes (``np.save``, no pickle; written to a temporary file then
``os.replace``), so a rerun computes nothing and a changed image is recomputed alone.

Output of :func:`embed_to_folder`: ``OUT/embeddings.parquet`` (columns ``token``, ``log_name``,
``image_sha256`` (strings) and ``embedding``, ``fixed_size_list<float32>[D]``, unit norm) and
``OUT/manifest.json`` (:data:`EMBEDDINGS_FILE`, :data:`MANIFEST_FILE`).
"""

from __future__ import annotations

import difflib
import json
import logging
import os
import socket
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from urllib.parse import urlparse

import numpy as np
import pandas as pd

from navsafe.errors import NavsafeError

ProgressCallback = Callable[[int, int, str], None]

EMBEDDINGS_FILE = "embeddings.parquet"
MANIFEST_FILE = "manifest.json"
CAMERA = "CAM_F0"

RANDOM = "random"
"""The ``pretrained`` value that asks for randomly initialised weights."""
RANDOM_SEED = 0
RANDOM_NOTE = "RANDOM WEIGHTS: the embeddings come from an untrained model and carry no learned meaning"

DEFAULT_TAGS: dict[str, str] = {"ViT-B-32": "laion2b_s34b_b79k"}
"""The pretrained tag used when none is given (else the model's first open_clip tag)."""

TINY_TEST_MODEL = "navsafe-tiny-test"
TINY_TEST_CONFIG: dict[str, Any] = {
    "embed_dim": 32,
    "vision_cfg": {"image_size": 64, "layers": 2, "width": 64, "patch_size": 16, "head_width": 32},
    "text_cfg": {"context_length": 16, "vocab_size": 1000, "width": 32, "heads": 2, "layers": 1},
}
"""A tiny open_clip config (random weights only) for tests and demos."""


# ------------------------------------------------------------------------------------ models
@dataclass(frozen=True)
class ClipSpec:
    """Which weights an embedding run uses; :func:`resolve_clip` builds and validates it.

    ``pretrained``: the open_clip tag (also only naming the preprocessing when a checkpoint is
    given), ``"random"``, or None (a checkpoint with open_clip's default preprocessing);
    ``weights_file``: the file the weights are read from (a cached tag or the checkpoint), None
    for random weights."""

    model: str
    pretrained: str | None
    checkpoint: Path | None = None
    checkpoint_sha256: str | None = None
    weights_file: Path | None = None

    @property
    def random_weights(self) -> bool:
        return self.weights_file is None

    @property
    def key(self) -> str:
        """Names the embedding function (model + weights): the cache folder name."""
        if self.random_weights:
            weights = f"random-seed{RANDOM_SEED}"
        elif self.checkpoint_sha256 is not None:
            weights = f"sha256-{self.checkpoint_sha256[:16]}"
        else:
            weights = str(self.pretrained)
        return "".join(c if c.isalnum() or c in "._@-" else "_" for c in f"{self.model}@{weights}")

    def describe(self) -> str:
        """One line for outputs: model and weights."""
        if self.random_weights:
            return f"{self.model}, random weights (seed {RANDOM_SEED})"
        if self.checkpoint is not None:
            return f"{self.model}, checkpoint {self.checkpoint} (sha256 {self.checkpoint_sha256[:16]})"
        return f"{self.model}/{self.pretrained}"

    def manifest(self) -> dict[str, Any]:
        return {"model": self.model, "pretrained": self.pretrained,
                "checkpoint": None if self.checkpoint is None else str(self.checkpoint),
                "checkpoint_sha256": self.checkpoint_sha256, "model_key": self.key,
                "random_weights": self.random_weights, "weights": self.describe(),
                "note": RANDOM_NOTE if self.random_weights else None}


class MissingWeights(NavsafeError):
    """The named pretrained weights are neither cached nor downloadable (offline, no network, a
    failed download); the message says what to do."""


def register_tiny_test_model() -> None:
    """Make ``navsafe-tiny-test`` an open_clip model name (idempotent). open_clip has no public
    call to register a config from a dict (``add_model_config`` wants a file), so its registry
    dict is filled directly."""
    from open_clip import factory

    factory._MODEL_CONFIGS.setdefault(TINY_TEST_MODEL, json.loads(json.dumps(TINY_TEST_CONFIG)))


def _missing_weights_message(model: str, tag: str) -> str:
    return (f"no cached weights for {model}/{tag} (this machine is offline or HF_HUB_OFFLINE is set): run once "
            f"with internet access to download {model}/{tag} into the Hugging Face cache, or pass "
            f"--checkpoint FILE (an open_clip .pt/.bin/.safetensors state dict)")


def _offline() -> bool:
    if os.environ.get("HF_HUB_OFFLINE", "").strip().lower() in {"1", "true", "yes", "on"}:
        return True
    try:
        from huggingface_hub import constants

        return bool(constants.HF_HUB_OFFLINE)
    except ImportError:  # pragma: no cover - huggingface_hub comes with open_clip
        return False


def _hub_cache_dir() -> str:
    """The Hugging Face hub cache, read from the environment at call time."""
    if os.environ.get("HF_HUB_CACHE"):
        return os.environ["HF_HUB_CACHE"]
    home = os.environ.get("HF_HOME") or os.path.join(os.path.expanduser("~"), ".cache", "huggingface")
    return os.path.join(home, "hub")


def _cached_weights(cfg: dict[str, Any]) -> Path | None:
    """The cached weights file of an open_clip pretrained config, without touching the network."""
    from huggingface_hub import try_to_load_from_cache
    from open_clip.constants import HF_SAFE_WEIGHTS_NAME, HF_WEIGHTS_NAME

    if cfg.get("file"):
        return Path(cfg["file"]) if Path(cfg["file"]).is_file() else None
    hub = cfg.get("hf_hub", "")
    if hub:
        repo, filename = os.path.split(hub)
        names = [filename] if filename else [HF_SAFE_WEIGHTS_NAME, HF_WEIGHTS_NAME]
        if filename.endswith((".bin", ".pth")):
            names.insert(0, filename[:-4] + ".safetensors")
        for name in names:
            found = try_to_load_from_cache(repo, name, cache_dir=_hub_cache_dir())
            if isinstance(found, str) and os.path.isfile(found):
                return Path(found)
    url = cfg.get("url", "")
    if url:
        path = Path(os.path.expanduser("~/.cache/clip")) / os.path.basename(url)
        if path.is_file():
            return path
    return None


def _hub_reachable(timeout_s: float = 3.0) -> bool:
    """Whether the Hugging Face endpoint answers a TCP connection (a DNS failure fails at once;
    without this probe huggingface_hub retries for ~25 s before giving up)."""
    host = urlparse(os.environ.get("HF_ENDPOINT", "https://huggingface.co")).hostname or "huggingface.co"
    try:
        with socket.create_connection((host, 443), timeout=timeout_s):
            return True
    except OSError:
        return False


def file_sha256(path: str | Path) -> str:
    """SHA-256 of a file's bytes (re-read only when its size or modification time changes)."""
    from navsafe.data.loader import file_digest

    return file_digest(path)


def resolve_clip(model: str = "ViT-B-32", pretrained: str | None = None, checkpoint: Path | None = None,
                 download: bool = True) -> ClipSpec:
    """Validate a model / weights choice and find the weights file (see the module docstring).

    ``pretrained=None`` without a checkpoint means the model's default tag (random weights for
    ``navsafe-tiny-test``). A tag not in the cache is downloaded only when ``download`` and the
    hub is reachable and ``HF_HUB_OFFLINE`` is not set; otherwise a one-line ``ValueError``."""
    import open_clip

    register_tiny_test_model()
    models = open_clip.list_models()
    if model not in models:
        close = difflib.get_close_matches(model, models, n=3)
        raise NavsafeError(f"--model {model}: not an open_clip model" + (f"; did you mean {', '.join(close)}?" if close
                                                                       else f" (see open_clip.list_models(); "
                                                                            f"{TINY_TEST_MODEL} for tests)"))
    tags = list(open_clip.list_pretrained_tags_by_model(model))
    if pretrained == RANDOM:
        if checkpoint is not None:
            raise NavsafeError(f"--pretrained random and --checkpoint {checkpoint}: choose one")
        return ClipSpec(model, RANDOM)
    if pretrained is not None and not open_clip.get_pretrained_cfg(model, pretrained):
        raise NavsafeError(f"--pretrained {pretrained}: not a pretrained tag of {model} (tags: {', '.join(tags) or 'none'}"
                         f"; or 'random', or --checkpoint FILE)")
    if checkpoint is not None:
        checkpoint = Path(checkpoint)
        if not checkpoint.is_file():
            raise NavsafeError(f"{checkpoint}: no such checkpoint file (--checkpoint)")
        return ClipSpec(model, pretrained, checkpoint, file_sha256(checkpoint), checkpoint)
    if model == TINY_TEST_MODEL:
        return ClipSpec(model, RANDOM)
    tag = pretrained or DEFAULT_TAGS.get(model) or (tags[0] if tags else None)
    if tag is None:
        raise NavsafeError(f"--model {model}: open_clip lists no pretrained weights for it; pass --checkpoint FILE "
                         f"or --pretrained random")
    cfg = open_clip.get_pretrained_cfg(model, tag)
    found = _cached_weights(cfg)
    if found is None:
        if not download or _offline() or not _hub_reachable():
            raise MissingWeights(_missing_weights_message(model, tag))
        from open_clip.pretrained import download_pretrained

        try:
            found = Path(download_pretrained(cfg))
        except Exception as exc:  # noqa: BLE001 - whatever the download raises, the user gets one line
            raise MissingWeights(f"{_missing_weights_message(model, tag)} (download failed: {type(exc).__name__})") from None
    return ClipSpec(model, tag, weights_file=found)


def load_clip_spec(spec: ClipSpec, device: str = "cpu") -> tuple[Any, Callable[[Any], Any], str]:
    """``(model, preprocess, model_key)`` of a resolved spec: an ``eval()`` open_clip model on
    ``device`` and its validation transform (PIL image -> ``(3, S, S)`` float tensor)."""
    import open_clip
    import torch

    register_tiny_test_model()
    if spec.random_weights:
        factory_log = logging.getLogger("open_clip.factory")
        level = factory_log.level
        factory_log.setLevel(logging.ERROR)  # its "initialized randomly" warning: our outputs say so already
        try:
            with torch.random.fork_rng(devices=[]):
                torch.manual_seed(RANDOM_SEED)
                model, _, preprocess = open_clip.create_model_and_transforms(spec.model, pretrained=None,
                                                                             device=device)
        finally:
            factory_log.setLevel(level)
    else:
        kwargs: dict[str, Any] = {}
        cfg = open_clip.get_pretrained_cfg(spec.model, spec.pretrained) if spec.pretrained else {}
        if cfg:  # the tag's preprocessing and activation, as open_clip applies them for the tag
            kwargs = {"image_mean": cfg.get("mean"), "image_std": cfg.get("std"),
                      "image_interpolation": cfg.get("interpolation"), "image_resize_mode": cfg.get("resize_mode"),
                      "force_quick_gelu": bool(cfg.get("quick_gelu", False))}
        try:
            model, _, preprocess = open_clip.create_model_and_transforms(
                spec.model, pretrained=str(spec.weights_file), device=device, **kwargs)
        except Exception as exc:  # noqa: BLE001 - a bad file raises RuntimeError/KeyError/...: one line
            first = str(exc).strip().splitlines()[0][:200] if str(exc).strip() else ""
            raise NavsafeError(f"{spec.weights_file}: cannot load as {spec.model} weights "
                             f"({type(exc).__name__}: {first})") from None
    model.eval()
    return model, preprocess, spec.key


def load_clip(model: str = "ViT-B-32", pretrained: str | None = None, checkpoint: Path | None = None,
              device: str = "cpu") -> tuple[Any, Callable[[Any], Any], str]:
    """``(model, preprocess, model_key)``: :func:`resolve_clip` then :func:`load_clip_spec`."""
    return load_clip_spec(resolve_clip(model, pretrained, checkpoint), device)


# ------------------------------------------------------------------------------------- cache
class EmbeddingCache:
    """One ``.npy`` per image under ``root/<model_key>/<sha[:2]>/<sha>.npy``: float32 ``(D,)``."""

    def __init__(self, root: str | Path, model_key: str) -> None:
        self.dir = Path(root) / model_key

    def path(self, sha256: str) -> Path:
        return self.dir / sha256[:2] / f"{sha256}.npy"

    def get(self, sha256: str) -> np.ndarray | None:
        """The cached embedding, or None (absent, unreadable or not a finite float32 vector)."""
        path = self.path(sha256)
        try:
            vec = np.load(path, allow_pickle=False)
        except (OSError, ValueError):
            return None
        if vec.ndim != 1 or vec.dtype != np.float32 or not np.isfinite(vec).all():
            return None
        return vec

    def put(self, sha256: str, vec: np.ndarray) -> Path:
        """Write atomically: a temporary file in the same folder, then ``os.replace``."""
        path = self.path(sha256)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.name}.{os.getpid()}.{uuid.uuid4().hex[:8]}.tmp")
        try:
            with open(tmp, "wb") as fh:
                np.save(fh, np.ascontiguousarray(vec, dtype=np.float32), allow_pickle=False)
            os.replace(tmp, path)
        finally:
            tmp.unlink(missing_ok=True)
        return path


# ------------------------------------------------------------------------------------ images
def frame_images(loader) -> pd.DataFrame:
    """``token, log_name, image_path``: the ``CAM_F0`` file of each token's current frame (the last
    history frame). A token without one is a one-line ``ValueError`` naming the token and file."""
    h = loader.scene_filter.num_history_frames
    log_paths = {info.name: info.path for info in loader.logs()}
    rows = []
    for token in loader.tokens():
        log_name = loader.log_of(token)
        current = loader.frame_dicts(token)[h - 1]
        cams = current.get("cams")
        info = cams.get(CAMERA) if isinstance(cams, dict) else None
        rel = info.get("data_path") if isinstance(info, dict) else None
        if not rel:
            raise NavsafeError(f"token {token}: {log_paths.get(log_name, log_name)} has no {CAMERA} image for its "
                             f"current frame (field cams.{CAMERA}.data_path)")
        path = loader.sensor_blobs_dir / str(rel)
        if not path.is_file():
            raise NavsafeError(f"token {token}: {CAMERA} image {path} does not exist")
        rows.append((token, log_name, str(path)))
    return pd.DataFrame(rows, columns=["token", "log_name", "image_path"])


def _encode(model, preprocess, paths: list[str], device: str) -> np.ndarray:
    """``(B, D)`` float32 unit-norm embeddings of the images at ``paths`` (one forward pass)."""
    import torch
    from PIL import Image

    from navsafe.data.sensors import read_image

    batch = torch.stack([preprocess(Image.fromarray(read_image(p))) for p in paths]).to(device)
    with torch.inference_mode():
        feats = model.encode_image(batch).float().cpu().numpy().astype(np.float32)
    norms = np.linalg.norm(feats, axis=1, keepdims=True)
    if not (norms > 0).all():
        raise NavsafeError(f"{paths[int(np.argmin(norms[:, 0]))]}: the model gives a zero embedding")
    return (feats / norms).astype(np.float32)


_ENCODER: dict[str, Any] = {}


def _init_encoder(spec: ClipSpec, device: str) -> None:
    """Per worker (process or Ray task host): load the model once."""
    import torch

    torch.set_num_threads(1)
    model, preprocess = load_clip_spec(spec, device)[:2]
    _ENCODER.update(model=model, preprocess=preprocess, device=device)


def _encode_chunk(task: tuple[list[str], list[str]]) -> tuple[list[str], np.ndarray]:
    shas, paths = task
    return shas, _encode(_ENCODER["model"], _ENCODER["preprocess"], paths, _ENCODER["device"])


def embed_split(loader, model, preprocess, model_key: str, cache_dir: Path, batch_size: int = 32,
                progress: ProgressCallback | None = None, spec: ClipSpec | None = None, backend: str = "local",
                workers: int = 1, device: str = "cpu") -> pd.DataFrame:
    """Embed the ``CAM_F0`` current-frame image of every token of ``loader``.

    Returns ``token, log_name, image_sha256, embedding`` (one float32 ``(D,)`` unit-norm row of an
    ``(N, D)`` array per token; :func:`embedding_matrix` stacks them), in ``loader.tokens()``
    order. Images already in the cache of ``model_key`` are not decoded and not run through the
    model; ``model`` may be None when all of them are cached. ``attrs``: ``n_computed`` (images
    run through the model), ``n_cached``, ``n_unique_images``, ``dim``.
    ``progress(done, total, what)`` counts tokens. ``backend`` ``process`` or ``ray`` (with ``spec``):
    the batches are encoded by ``workers`` processes or Ray tasks, each loading the model once; the
    cache is written here, by one writer."""
    if batch_size < 1:
        raise NavsafeError(f"--batch-size must be >= 1, got {batch_size}")
    images = frame_images(loader)
    if images.empty:
        raise NavsafeError(f"split '{loader.split}' selects 0 tokens under {loader.logs_dir}: nothing to embed")
    cache = EmbeddingCache(cache_dir, model_key)
    shas = [file_sha256(p) for p in images["image_path"]]
    path_of = dict(zip(shas, images["image_path"]))
    vectors: dict[str, np.ndarray] = {}
    missing: list[str] = []
    for sha in path_of:
        vec = cache.get(sha)
        if vec is None:
            missing.append(sha)
        else:
            vectors[sha] = vec
    n_tokens = len(images)
    uses = pd.Series(shas).value_counts()
    done = int(uses[list(vectors)].sum()) if vectors else 0
    if progress is not None:
        progress(done, n_tokens, f"{done} from the cache")
    chunks = [missing[start : start + batch_size] for start in range(0, len(missing), batch_size)]
    if backend != "local" and missing:
        if spec is None:
            raise NavsafeError(f"embed_split: backend {backend!r} needs the model spec")
        from navsafe.parallel import map_tokens

        results = map_tokens(_encode_chunk, [(c, [path_of[x] for x in c]) for c in chunks], backend=backend,
                             workers=workers, initializer=_init_encoder, initargs=(spec, device))
    else:
        if missing and model is None:
            raise NavsafeError(f"{len(missing)} images are not in the cache {cache.dir} and no model was loaded")
        dev = str(next(model.parameters()).device) if missing else "cpu"
        results = ((c, _encode(model, preprocess, [path_of[x] for x in c], dev)) for c in chunks)
    n_embedded = 0
    for chunk, feats in results:
        for sha, vec in zip(chunk, feats):
            cache.put(sha, vec)
            vectors[sha] = vec
        done += int(uses[chunk].sum())
        n_embedded += len(chunk)
        if progress is not None:
            progress(done, n_tokens, f"{n_embedded}/{len(missing)} embedded")
    dims = {v.shape[0] for v in vectors.values()}
    if len(dims) != 1:
        raise NavsafeError(f"{cache.dir}: cached embeddings of different sizes {sorted(dims)}; delete that folder")
    matrix = np.stack([vectors[s] for s in shas]).astype(np.float32)
    out = pd.DataFrame({"token": images["token"], "log_name": images["log_name"], "image_sha256": shas})
    out["embedding"] = list(matrix)
    out.attrs.update(n_computed=len(missing), n_cached=len(path_of) - len(missing), n_unique_images=len(path_of),
                     dim=int(matrix.shape[1]))
    return out


def embedding_matrix(emb: pd.DataFrame) -> np.ndarray:
    """``(N, D)`` float32: the ``embedding`` column of an embeddings table, stacked."""
    if "embedding" not in emb.columns:
        raise NavsafeError("embeddings table has no column 'embedding'")
    if emb.empty:
        return np.zeros((0, 0), dtype=np.float32)
    return np.stack(emb["embedding"].to_numpy()).astype(np.float32)


# ------------------------------------------------------------------------------------- files
def _atomic_write_bytes(path: Path, data: bytes) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_bytes(data)
    os.replace(tmp, path)
    return path


def write_json_atomic(path: Path, data: dict[str, Any]) -> Path:
    return _atomic_write_bytes(Path(path), (json.dumps(data, indent=2, sort_keys=True, default=str) + "\n").encode())


def write_embeddings(emb: pd.DataFrame, out: Path, manifest: dict[str, Any]) -> tuple[Path, Path]:
    """``OUT/embeddings.parquet`` (explicit schema, see the module docstring) and ``OUT/manifest.json``."""
    import io

    import pyarrow as pa
    import pyarrow.parquet as pq

    out = Path(out)
    matrix = embedding_matrix(emb)
    dim = matrix.shape[1]
    schema = pa.schema([("token", pa.string()), ("log_name", pa.string()), ("image_sha256", pa.string()),
                        ("embedding", pa.list_(pa.float32(), dim))])
    table = pa.table({"token": pa.array(emb["token"].astype(str), pa.string()),
                      "log_name": pa.array(emb["log_name"].astype(str), pa.string()),
                      "image_sha256": pa.array(emb["image_sha256"].astype(str), pa.string()),
                      "embedding": pa.FixedSizeListArray.from_arrays(pa.array(matrix.ravel(), pa.float32()), dim)},
                     schema=schema)
    buf = io.BytesIO()
    pq.write_table(table, buf)
    parquet = _atomic_write_bytes(out / EMBEDDINGS_FILE, buf.getvalue())
    return parquet, write_json_atomic(out / MANIFEST_FILE, manifest)


def read_embeddings(path: str | Path) -> tuple[pd.DataFrame, np.ndarray, dict[str, Any] | None]:
    """``(table, (N, D) float32 matrix, manifest or None)`` from an embed folder or its Parquet."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    path = Path(path)
    parquet = path / EMBEDDINGS_FILE if path.is_dir() else path
    if not parquet.is_file():
        raise NavsafeError(f"{parquet}: no embeddings file (run navsafe curate embed first)")
    try:
        table = pq.read_table(parquet)
    except (OSError, pa.ArrowException) as exc:
        raise NavsafeError(f"{parquet}: not a readable Parquet file ({exc})") from None
    missing = {"token", "log_name", "image_sha256", "embedding"} - set(table.column_names)
    if missing:
        raise NavsafeError(f"{parquet}: missing column(s) {', '.join(sorted(missing))}")
    col = table.column("embedding").combine_chunks()
    if not pa.types.is_fixed_size_list(col.type):
        raise NavsafeError(f"{parquet}: field embedding is {col.type}, expected fixed_size_list<float32>[D]")
    dim = col.type.list_size
    matrix = col.flatten().to_numpy(zero_copy_only=False).astype(np.float32).reshape(len(table), dim)
    emb = table.drop(["embedding"]).to_pandas()
    emb["embedding"] = list(matrix)
    manifest_path = parquet.with_name(MANIFEST_FILE)
    manifest = json.loads(manifest_path.read_text()) if manifest_path.is_file() else None
    return emb, matrix, manifest


# --------------------------------------------------------------------------------------- run
@dataclass(frozen=True)
class EmbedReport:
    out: Path
    parquet: Path
    manifest: dict[str, Any]
    n_tokens: int
    n_computed: int
    n_cached: int
    seconds: float
    model_loaded: bool


def embed_to_folder(loader, spec: ClipSpec, out: Path, cache_dir: Path, batch_size: int = 32,
                    device: str = "cpu", scene_filter: Path | None = None,
                    progress: ProgressCallback | None = None, backend: str = "local", workers: int = 1) -> EmbedReport:
    """Embed a loader's split with ``spec`` and write ``OUT/embeddings.parquet`` + manifest. The
    model is loaded only when some image is not in the cache (a rerun does not load it)."""
    import open_clip
    import torch

    import navsafe
    from navsafe.data.root import synthetic_label

    t0 = time.monotonic()
    images = frame_images(loader)
    cache = EmbeddingCache(cache_dir, spec.key)
    need_model = any(cache.get(file_sha256(p)) is None for p in dict.fromkeys(images["image_path"]))
    local = backend == "local"
    model, preprocess = (load_clip_spec(spec, device)[:2]) if need_model and local else (None, None)
    emb = embed_split(loader, model, preprocess, spec.key, cache_dir, batch_size, progress, spec=spec, backend=backend,
                      workers=workers, device=device)
    seconds = time.monotonic() - t0
    label = synthetic_label(loader.data_root)
    manifest = {
        "kind": "navsafe.curation.embeddings",
        "navsafe_version": navsafe.__version__, "open_clip_version": open_clip.__version__,
        "torch_version": torch.__version__,
        **spec.manifest(),
        "embedding_dim": emb.attrs["dim"],
        "embedding_column": "embedding: fixed_size_list<float32>[embedding_dim], L2-normalised (unit norm)",
        "image": f"{CAMERA} of each token's current frame (the last history frame)",
        "data_root": str(loader.data_root), "split": loader.split,
        "scene_filter": None if scene_filter is None else str(scene_filter),
        "scene_filter_sha256": None if scene_filter is None else file_sha256(scene_filter),
        "n_tokens": len(emb), "n_unique_images": emb.attrs["n_unique_images"],
        "n_computed": emb.attrs["n_computed"], "n_cached": emb.attrs["n_cached"],
        "cache_dir": str(cache.dir), "device": device, "batch_size": batch_size, "backend": backend,
        "synthetic": label, "seconds": round(seconds, 3),
    }
    parquet, _ = write_embeddings(emb, out, manifest)
    return EmbedReport(Path(out), parquet, manifest, len(emb), emb.attrs["n_computed"], emb.attrs["n_cached"],
                       seconds, need_model)
