"""Built-in token lists shipped as package data (``navsafe/resources/splits/``).

``navsafe_v2``: the public NAVSIM-v2 navsafe scene filters (real navtest tokens, **no category
labels**); see ``navsafe/resources/splits/navsafe_v2/SOURCE.md``.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

from navsafe.data.scene_filter import SceneFilter, read_scene_filter
from navsafe.errors import NotFoundError

_FILTERS = {
    "navsafe_two_stage": "scene_filter_navsafe_two_stage.yaml",
    "warmup_navsafe_two_stage_extended": "scene_filter_warmup_navsafe_two_stage_extended.yaml",
}


def _split_dir() -> Path:
    return Path(str(resources.files("navsafe") / "resources" / "splits" / "navsafe_v2"))


def builtin_filter_names() -> list[str]:
    return sorted(_FILTERS)


def builtin_filter_path(name: str) -> Path:
    """The packaged YAML of a shipped filter (``navsafe_two_stage``, ...)."""
    if name not in _FILTERS:
        raise NotFoundError(f"unknown built-in filter {name!r}; known: {', '.join(builtin_filter_names())}")
    return _split_dir() / _FILTERS[name]


def builtin_scene_filter(name: str) -> SceneFilter:
    """A shipped NAVSIM scene filter by name (``navsafe_two_stage``, ...)."""
    if name not in _FILTERS:
        raise NotFoundError(f"unknown built-in filter {name!r}; known: {', '.join(builtin_filter_names())}")
    return read_scene_filter(_split_dir() / _FILTERS[name])


def navsafe_first_stage_tokens() -> list[str]:
    """The 164 real navtest tokens of NAVSIM v2's navsafe filter (sorted, no labels)."""
    text = (_split_dir() / "navsafe_first_stage_tokens_derived.txt").read_text()
    return [line.strip() for line in text.splitlines() if line.strip()]
