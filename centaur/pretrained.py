"""Checkpoints shipped with navsafe: small planners trained on the embedded mini world.

``navsafe demo --quick`` plans with them instead of training on a few tokens for seconds (which
gives planners that do not plan). Each lives in ``centaur/resources/checkpoints/<name>/`` as the
folder ``navsafe centaur train`` writes, minus the optimiser state and plots: ``config.json``,
``model.pt`` (a plain state dict, loaded with ``weights_only=True``) and, for hydra, the
vocabulary's average PDMS (``vocab_average.npy``, Centaur's candidates). ``SOURCE.json`` beside them
names the commands that made them, with their seeds, and each file's sha256:
``scripts/build_demo_checkpoints.sh`` runs those commands again and compares.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from dataclasses import dataclass
from pathlib import Path

from navsafe.errors import NavsafeError

ROOT = Path(__file__).resolve().parent / "resources" / "checkpoints"
SOURCE = ROOT / "SOURCE.json"
FILES = ("config.json", "model.pt", "vocab_average.npy")


@dataclass(frozen=True)
class Pretrained:
    """One shipped checkpoint: ``name``, the model family, what it was trained on, the command."""

    name: str
    model: str
    trained_on: str
    command: str
    sha256: dict[str, str]

    @property
    def folder(self) -> Path:
        return ROOT / self.name


def shipped() -> dict[str, Pretrained]:
    """The shipped checkpoints by name (from ``SOURCE.json``)."""
    if not SOURCE.is_file():
        return {}
    data = json.loads(SOURCE.read_text())
    return {name: Pretrained(name, c["model"], c["trained_on"], c["command"], dict(c["sha256"]))
            for name, c in data["checkpoints"].items()}


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def verify(ck: Pretrained) -> None:
    """Refuse a shipped checkpoint whose files differ from the sha256 that ``SOURCE.json`` records."""
    for name, expected in ck.sha256.items():
        path = ck.folder / name
        if not path.is_file() or _sha256(path) != expected:
            raise NavsafeError(f"shipped checkpoint {ck.name}: {path} is missing or differs from its recorded "
                               "sha256 (reinstall navsafe)")


def copy_pretrained(name: str, out: str | Path) -> Path:
    """Copy the shipped checkpoint ``name`` to the folder ``out`` (a checkpoint folder the agents
    read with ``--agent-arg checkpoint=OUT``). An ``out`` that already holds that checkpoint is
    kept; one holding anything else is refused. Written under a temporary name, then renamed."""
    known = shipped()
    if name not in known:
        raise NavsafeError(f"no shipped checkpoint {name!r}; shipped: {', '.join(known) or 'none'}")
    ck = known[name]
    verify(ck)
    out = Path(out)
    if out.exists():
        same = all((out / f).is_file() and _sha256(out / f) == h for f, h in ck.sha256.items())
        if same:
            return out
        raise NavsafeError(f"{out}: exists and is not the shipped checkpoint {name}; choose another --out")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.{os.getpid()}.tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir()
    for f in ck.sha256:
        shutil.copyfile(ck.folder / f, tmp / f)
    os.replace(tmp, out)
    return out
