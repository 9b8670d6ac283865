"""A folder of metric caches: ``<cache>/<log_name>/<token>.nsmc`` + ``manifest.json``, built in
parallel, resumable, with input digests (a cache of other data is never used)."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from navsafe import __version__
from navsafe.pdms.cache_build import build_metric_cache
from navsafe.pdms.config import DEFAULT_CONFIG, PDMSConfig
from navsafe.pdms.metric_cache import (
    FORMAT_NAME,
    FORMAT_VERSION,
    MANIFEST,
    SUFFIX,
    MetricCache,
    MetricCacheError,
    ProgressCallback,
    cache_config_hash,
    read_metadata,
)
from navsafe.pdms.pdm_closed import (
    DEFAULT_PDM_CLOSED,
    PDMClosedConfig,
)


@dataclass
class BuildReport:
    """What :meth:`MetricCacheStore.build` did: tokens built, skipped (already cached), failed (reason)."""

    built: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)
    failed: dict[str, str] = field(default_factory=dict)

    @property
    def n_failed(self) -> int:
        return len(self.failed)


# worker state (set once per worker by _init_worker)
_WORKER: dict[str, Any] = {}

#: work done in the worker on each cache it has just built, ``after(cache, loader) -> result`` (a
#: module-level function; must not raise): the result comes back to ``on_after(token, result)``
AfterBuild = Callable[[MetricCache, Any], Any]


class CacheBuilder:
    """The per-token body of a metric-cache build (``navsafe pdms cache``, and ``eval``'s up-front
    pass): load the scene without sensors, run PDM-Closed, write ``<cache_dir>/<log>/<token>.nsmc``
    atomically. Built once per worker; :meth:`build` is what every token costs. The store's
    manifest is not touched (:meth:`MetricCacheStore.build` records what the builders return).

    Args:
        loader: a :class:`navsafe.data.loader.SceneLoader` with a maps root.
        cache_dir: the store's folder.
    """

    def __init__(self, loader: Any, cache_dir: str | Path, config: PDMSConfig = DEFAULT_CONFIG,
                 pdm: PDMClosedConfig = DEFAULT_PDM_CLOSED):
        self.loader, self.cache_dir, self.config, self.pdm = loader, Path(cache_dir), config, pdm
        self.config_hash = cache_config_hash(config, pdm)

    def build(self, token: str) -> tuple[str, str | None, str | None, str | None, str | None]:
        """``(token, log_name, path relative to the cache folder, error, input digest)``; a token
        that fails is reported by its error (``None`` path), never raised."""
        return self.build_cache(token)[0]

    def build_cache(self, token: str) -> tuple[tuple[str, str | None, str | None, str | None, str | None],
                                               MetricCache | None]:
        """:meth:`build`'s row and the cache it wrote (``None`` when it failed)."""
        from navsafe.data.scene import SensorConfig

        log_name = inputs = None
        try:
            log_name = self.loader.log_of(token)
            inputs = input_digest(self.loader, token, self.config_hash)
            scene = self.loader.load(token, sensor_config=SensorConfig.none())
            cache = build_metric_cache(scene, self.config, self.pdm)
            cache.info["inputs"] = inputs
            rel = Path(cache.log_name) / f"{token}{SUFFIX}"
            cache.save(self.cache_dir / rel)
            return (token, cache.log_name, rel.as_posix(), None, inputs), cache
        except Exception as exc:  # noqa: BLE001 - a failed token is reported, never a crash
            return (token, log_name, None, f"{type(exc).__name__}: {exc}", inputs), None


def _init_worker(loader_or_spec: Any, cache_dir: str, config: PDMSConfig, pdm: PDMClosedConfig,
                 after: AfterBuild | None = None) -> None:
    from navsafe.pdms.api import limit_blas_for_process

    limit_blas_for_process()
    if isinstance(loader_or_spec, dict):
        from navsafe.data.loader import SceneLoader

        loader_or_spec = SceneLoader(**loader_or_spec)
    _WORKER["builder"] = CacheBuilder(loader_or_spec, cache_dir, config, pdm)
    _WORKER["after"] = after


def _build_one(token: str) -> tuple[tuple[str, str | None, str | None, str | None, str | None], Any]:
    """One token in a worker: :meth:`CacheBuilder.build`'s row, and the worker's ``after`` on the cache
    just built (``None`` without an ``after`` or when the token failed)."""
    builder, after = _WORKER["builder"], _WORKER["after"]
    row, cache = builder.build_cache(token)
    return row, (None if cache is None or after is None else after(cache, builder.loader))


def input_digest(loader: Any, token: str, config_hash: str) -> str:
    """What a cache entry of ``token`` depends on: the content of its log and map files
    (:meth:`~navsafe.data.loader.SceneLoader.input_digest`), the PDMS / PDM-Closed config hash and
    the navsafe version. An entry recorded with another digest is stale and rebuilt."""
    return hashlib.sha256(f"{loader.input_digest(token)}|{config_hash}|{__version__}".encode()).hexdigest()[:24]


def remove_orphan_tmp_files(cache_dir: Path) -> int:
    """Delete the ``.<name>.<pid>.tmp`` files a killed build left (their process is gone); a file
    of a process still running is another build's, and stays. Returns how many were removed."""
    removed = 0
    if not Path(cache_dir).is_dir():
        return 0
    for path in Path(cache_dir).glob("**/.*.tmp"):
        try:
            pid = int(path.name.rsplit(".", 2)[-2])
        except ValueError:
            continue
        if pid != os.getpid() and not _pid_alive(pid):
            path.unlink(missing_ok=True)
            removed += 1
    return removed


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


class MetricCacheStore:
    """A folder of metric caches: ``<cache_dir>/<log_name>/<token>.nsmc`` + ``manifest.json``.

    The manifest is an index; files on disk are the truth: a finished file always has its final
    name (atomic rename), so on open any ``*.nsmc`` missing from the manifest is added and a manifest
    entry whose file is gone is dropped. Entries built with another config hash count as absent,
    and so does an entry whose recorded input digest (log and map content, config, version; see
    :func:`input_digest`) is not the one the caller's data gives: a cache of other data, or of a
    log or map changed since, is never used.
    """

    def __init__(
        self,
        cache_dir: str | os.PathLike[str],
        config: PDMSConfig = DEFAULT_CONFIG,
        pdm: PDMClosedConfig = DEFAULT_PDM_CLOSED,
    ) -> None:
        self.cache_dir = Path(cache_dir)
        self.config = config
        self.pdm = pdm
        self.config_hash = cache_config_hash(config, pdm)
        self._entries: dict[str, dict[str, Any]] = {}
        self._failed: dict[str, str] = {}
        self._read_manifest()

    # ------------------------------------------------------------------ index
    @property
    def manifest_path(self) -> Path:
        return self.cache_dir / MANIFEST

    def _read_manifest(self) -> None:
        entries: dict[str, dict[str, Any]] = {}
        if self.manifest_path.is_file():
            try:
                data = json.loads(self.manifest_path.read_text())
                entries = dict(data.get("entries", {}))
                self._failed = dict(data.get("failed", {}))
            except (OSError, ValueError):
                entries = {}
        on_disk = {p.stem: p for p in self.cache_dir.glob(f"*/*{SUFFIX}")} if self.cache_dir.is_dir() else {}
        for token, path in on_disk.items():
            rel = path.relative_to(self.cache_dir).as_posix()
            if token in entries and entries[token].get("path") == rel:
                continue
            try:
                meta = read_metadata(path)
            except Exception:  # noqa: BLE001 - unreadable files are rebuilt
                continue
            entries[token] = {
                "log_name": meta.get("log_name"),
                "path": rel,
                "navsafe_version": meta.get("info", {}).get("navsafe_version"),
                "config_hash": meta.get("info", {}).get("config_hash"),
                "inputs": meta.get("info", {}).get("inputs"),
            }
        self._entries = {t: e for t, e in entries.items() if (self.cache_dir / e.get("path", "")).is_file()}

    def _write_manifest(self) -> None:
        self.cache_dir.mkdir(parents=True, exist_ok=True)
        data = {
            "format": FORMAT_NAME,
            "format_version": FORMAT_VERSION,
            "navsafe_version": __version__,
            "config_hash": self.config_hash,
            "entries": dict(sorted(self._entries.items())),
            "failed": dict(sorted(self._failed.items())),
        }
        tmp = self.cache_dir / f".{MANIFEST}.{os.getpid()}.tmp"
        tmp.write_text(json.dumps(data, indent=1, sort_keys=True))
        os.replace(tmp, self.manifest_path)

    def has(self, token: str, inputs: str | None = None) -> bool:
        """Whether a cache of ``token`` built with this store's config is on disk (and, given
        ``inputs``, built from exactly those inputs: :func:`input_digest`)."""
        entry = self._entries.get(token)
        if entry is None or entry.get("config_hash") != self.config_hash:
            return False
        return inputs is None or entry.get("inputs") == inputs

    def inputs_of(self, loader: Any, token: str) -> str:
        """The input digest a cache of ``token`` from ``loader``'s data must carry."""
        return input_digest(loader, token, self.config_hash)

    def tokens(self) -> list[str]:
        """Cached tokens (current config), sorted."""
        return sorted(t for t in self._entries if self.has(t))

    def failures(self) -> dict[str, str]:
        """Tokens whose last build failed, with the reason."""
        return dict(self._failed)

    def path(self, token: str) -> Path:
        if token not in self._entries:
            raise MetricCacheError(f"token {token!r} is not in the metric cache {self.cache_dir}")
        return self.cache_dir / self._entries[token]["path"]

    def load(self, token: str, inputs: str | None = None) -> MetricCache:
        """The cache of ``token``. Raises :class:`MetricCacheError` if absent or stale (another
        config, or, given ``inputs``, other input data)."""
        if not self.has(token, inputs):
            reason = self._failed.get(token)
            hint = f" (last build failed: {reason})" if reason else ""
            raise MetricCacheError(
                f"token {token!r} has no metric cache with config {self.config_hash} in "
                f"{self.cache_dir}{hint}"
            )
        path = self.path(token)
        try:
            return MetricCache.load(path)
        except MetricCacheError as exc:
            # a torn or damaged file (a power cut after the rename, a disk error) is not a cache:
            # removed, so the next build (the next run) makes it again instead of failing forever
            path.unlink(missing_ok=True)
            self._entries.pop(token, None)
            raise MetricCacheError(f"{exc}; removed it, the next run rebuilds it") from None

    # ------------------------------------------------------------------ building
    def build(
        self,
        loader: Any,
        tokens: Iterable[str] | None = None,
        workers: int | None = None,
        backend: str = "process",
        progress: ProgressCallback | None = None,
        force: bool = False,
        after: AfterBuild | None = None,
        on_after: Callable[[str, Any], None] | None = None,
    ) -> BuildReport:
        """Build the missing caches of ``tokens`` (default: all of the loader's).

        Finished tokens are skipped (unless ``force``); every file is written atomically, so a killed
        build resumes where it stopped. Work is spread with
        :func:`navsafe.parallel.map_tokens` (``"process"``, ``"sequential"`` or ``"ray"``).

        Args:
            loader: a :class:`navsafe.data.loader.SceneLoader` with a maps root.
            progress: ``progress(done, total, token)`` after each token.
            after: run in the worker on each cache it has just built, with the worker's loader (e.g. the
                world's filter scores the human and constant velocity there, without reading the file
                back); its result goes to ``on_after(token, result)`` in this process as the token
                finishes, before ``progress``. Not called for tokens that fail or are skipped.
        Returns:
            A :class:`BuildReport`; failed tokens carry their reason (and are recorded in the manifest).
        """
        from navsafe.parallel import map_tokens

        remove_orphan_tmp_files(self.cache_dir)
        wanted = list(dict.fromkeys(loader.tokens() if tokens is None else tokens))
        report = BuildReport()
        todo = []
        for token in wanted:
            if self.has(token, self.inputs_of(loader, token)) and not force:
                report.skipped.append(token)
            else:
                todo.append(token)
        if not todo:
            return report
        if backend == "sequential" or (backend == "process" and (workers == 1 or len(todo) <= 1)):
            spec: Any = loader
        else:
            logs = sorted({loader.log_of(t) for t in todo if t in loader})
            sf = dataclasses.replace(
                loader.scene_filter, log_names=tuple(logs), tokens=tuple(todo), max_scenes=None
            )
            spec = {
                "data_root": str(loader.data_root),
                "split": loader.split,
                "scene_filter": sf,
                "maps_root": None if loader.maps_root is None else str(loader.maps_root),
            }
        done = 0
        last_write = time.monotonic()
        results = map_tokens(
            _build_one,
            todo,
            backend=backend,
            workers=workers,
            initializer=_init_worker,
            initargs=(spec, str(self.cache_dir), self.config, self.pdm, after),
        )
        for (token, log_name, rel, error, inputs), extra in results:
            done += 1
            if error is None:
                self._entries[token] = {
                    "log_name": log_name,
                    "path": rel,
                    "navsafe_version": __version__,
                    "config_hash": self.config_hash,
                    "inputs": inputs,
                }
                self._failed.pop(token, None)
                report.built.append(token)
                if on_after is not None and extra is not None:
                    on_after(token, extra)
            else:
                self._failed[token] = error
                report.failed[token] = error
            if time.monotonic() - last_write > 5.0:
                self._write_manifest()
                last_write = time.monotonic()
            if progress is not None:
                progress(done, len(todo), token)
        self._write_manifest()
        return report
