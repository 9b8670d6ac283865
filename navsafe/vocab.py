"""Planning vocabularies: fixed sets of trajectories a scoring planner chooses from.

A vocabulary is a float32 array ``(K, T, 3)``: for each of K trajectories, T rear-axle poses
(x forward [m], y left [m], heading [rad, left positive]) in the ego frame of the current pose,
at ``interval_s, 2 interval_s, ..., T interval_s`` (t = 0 is not included, as in NAVSIM's
``Trajectory``). The shipped one, ``hydra_mdp_8192``, is Hydra-MDP's 8192 x 40 poses at 10 Hz
(4 s), copied verbatim from NVlabs/GTRS (Apache-2.0; ``navsafe/resources/vocab/SOURCE.md``).

Load by name or by path (:func:`load_vocabulary`); build another by k-means over the human
futures of a train split (:func:`build_vocabulary`, ``navsafe centaur vocab build``). Files are
plain ``.npy`` (read with ``allow_pickle=False``; nothing in them can run code).
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from navsafe.errors import NavsafeError

#: pose spacing of every vocabulary navsafe builds or ships (10 Hz, as Hydra-MDP's)
VOCAB_INTERVAL_S = 0.1
#: NAVSIM's agent output: 8 poses at 0.5 s
NAVSIM_NUM_POSES = 8
NAVSIM_INTERVAL_S = 0.5
#: vocabularies shipped as package data: name -> file under ``navsafe/resources/vocab``
BUILTIN_VOCABULARIES = {"hydra_mdp_8192": "hydra_mdp_8192.npy"}
#: a vocabulary's poses must lie within this distance of the ego (m): the shipped one reaches 59 m
MAX_REACH_M = 200.0


class VocabularyError(NavsafeError):
    """A vocabulary name or file that cannot be used (one line, naming it)."""


@dataclass(frozen=True, eq=False)
class Vocabulary:
    """A planning vocabulary.

    Attributes:
        name: the built-in name, or the file's stem.
        poses: ``(K, T, 3)`` float32, read-only, ego frame (see the module docstring).
        interval_s: pose spacing (s).
        source: where it was read from (``package:<file>`` or a path).
    """

    name: str
    poses: np.ndarray
    interval_s: float = VOCAB_INTERVAL_S
    source: str = ""

    def __post_init__(self) -> None:
        poses = np.ascontiguousarray(self.poses, dtype=np.float32)
        _check_poses(poses, self.source or self.name)
        poses.setflags(write=False)
        object.__setattr__(self, "poses", poses)

    @property
    def size(self) -> int:
        return int(self.poses.shape[0])

    @property
    def num_poses(self) -> int:
        return int(self.poses.shape[1])

    @property
    def horizon_s(self) -> float:
        return self.num_poses * self.interval_s

    @property
    def sha256(self) -> str:
        """Content hash of shape, spacing and pose bytes: what a targets manifest records."""
        h = hashlib.sha256()
        h.update(f"{self.poses.shape}|{self.interval_s:.6f}|".encode())
        h.update(self.poses.tobytes())
        return h.hexdigest()

    def navsim_poses(self) -> np.ndarray:
        """``(K, 8, 3)``: the poses at 0.5, 1.0, ..., 4.0 s (every 5th of a 10 Hz vocabulary), the
        trajectory format NAVSIM agents return."""
        step = NAVSIM_INTERVAL_S / self.interval_s
        idx = np.rint(np.arange(1, NAVSIM_NUM_POSES + 1) * step).astype(int) - 1
        if abs(step - round(step)) > 1e-6 or idx[-1] >= self.num_poses:
            raise VocabularyError(f"vocabulary {self.name}: {self.num_poses} poses at {self.interval_s:g} s "
                                  f"do not contain NAVSIM's 8 poses at 0.5 s")
        return self.poses[:, idx]

    def end_points(self) -> np.ndarray:
        """``(K, 2)``: x, y of each trajectory's last pose (ego frame)."""
        return self.poses[:, -1, :2]


def _check_poses(poses: np.ndarray, where: str) -> None:
    if poses.ndim != 3 or poses.shape[2] != 3 or poses.shape[0] < 1 or poses.shape[1] < 1:
        raise VocabularyError(f"{where}: expected a (K, T, 3) array of poses, got shape {poses.shape}")
    bad = ~np.isfinite(poses)
    if bad.any():
        k, t, c = np.argwhere(bad)[0]
        raise VocabularyError(f"{where}: trajectory {k}, pose {t}: {'xyh'[c]} is not finite")
    reach = np.hypot(poses[..., 0], poses[..., 1])
    if reach.max() > MAX_REACH_M:
        k, t = np.unravel_index(int(reach.argmax()), reach.shape)
        raise VocabularyError(f"{where}: trajectory {k}, pose {t} lies {reach[k, t]:.0f} m from the ego "
                              f"(more than {MAX_REACH_M:.0f} m: not ego-frame metres?)")


def builtin_path(name: str) -> Path:
    """The package file of a shipped vocabulary."""
    if name not in BUILTIN_VOCABULARIES:
        raise VocabularyError(f"unknown vocabulary {name!r}: shipped ones are {', '.join(BUILTIN_VOCABULARIES)}; "
                              "or give the path of a .npy file")
    return Path(str(resources.files("navsafe.resources") / "vocab" / BUILTIN_VOCABULARIES[name]))


def load_vocabulary(name_or_path: str | Path, interval_s: float = VOCAB_INTERVAL_S) -> Vocabulary:
    """A shipped vocabulary by name (``hydra_mdp_8192``) or a ``(K, T, 3)`` ``.npy`` file by path.

    Raises:
        VocabularyError: unknown name, unreadable file, wrong shape, non-finite or absurd poses.
    """
    text = str(name_or_path)
    if text in BUILTIN_VOCABULARIES:
        path, source, name = builtin_path(text), f"package:{BUILTIN_VOCABULARIES[text]}", text
    else:
        path = Path(text)
        if not path.is_file():
            raise VocabularyError(f"{text}: no such vocabulary file, and not a shipped name "
                                  f"({', '.join(BUILTIN_VOCABULARIES)})")
        source, name = str(path), path.stem
    try:
        poses = np.load(path, allow_pickle=False)
    except (ValueError, OSError, EOFError) as exc:
        raise VocabularyError(f"{path}: not a readable .npy array ({exc})") from None
    if not np.issubdtype(poses.dtype, np.floating):
        raise VocabularyError(f"{path}: expected float poses, got dtype {poses.dtype}")
    return Vocabulary(name, poses, interval_s, source)


def save_vocabulary(poses: np.ndarray, path: str | Path) -> Path:
    """Write ``(K, T, 3)`` poses as float32 ``.npy`` (atomically: a temporary file renamed)."""
    arr = np.ascontiguousarray(poses, dtype=np.float32)
    _check_poses(arr, str(path))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    with tmp.open("wb") as fh:
        np.save(fh, arr, allow_pickle=False)
    tmp.replace(path)
    return path


def resample_future(poses_8: np.ndarray, interval_s: float = NAVSIM_INTERVAL_S,
                    out_interval_s: float = VOCAB_INTERVAL_S) -> np.ndarray:
    """Ego-frame futures at ``interval_s`` -> the same span at ``out_interval_s``.

    Args:
        poses_8: ``(N, K, 3)`` poses at ``interval_s, ..., K interval_s`` (NAVSIM: K = 8, 0.5 s).
    Returns:
        ``(N, round(K interval_s / out_interval_s), 3)`` float64: x and y linear in time between the
        given poses (t = 0 is the ego origin, heading 0), heading linear on its unwrapped angle.
    """
    poses = np.asarray(poses_8, dtype=np.float64)
    if poses.ndim == 2:
        poses = poses[None]
    n, k, _ = poses.shape
    t_in = np.arange(0, k + 1) * interval_s
    m = int(round(k * interval_s / out_interval_s))
    t_out = np.arange(1, m + 1) * out_interval_s
    full = np.concatenate([np.zeros((n, 1, 3)), poses], axis=1)
    full[..., 2] = np.unwrap(full[..., 2], axis=1)
    # piecewise-linear interpolation on a shared time grid, vectorised over trajectories
    j = np.clip(np.searchsorted(t_in, t_out, side="right") - 1, 0, k - 1)
    w = ((t_out - t_in[j]) / interval_s)[None, :, None]
    return full[:, j] * (1 - w) + full[:, j + 1] * w


def build_vocabulary(futures: np.ndarray, k: int, seed: int = 0, heading_weight_m: float = 5.0) -> np.ndarray:
    """k-means over future trajectories, as Hydra-MDP built its vocabulary.

    Args:
        futures: ``(N, T, 3)`` ego-frame futures (e.g. :func:`resample_future` of the human
            trajectories of a train split).
        k: vocabulary size (``<= N``).
        seed: k-means initialisation seed (same seed and data -> same vocabulary).
        heading_weight_m: metres one radian of heading counts as in the distance (x, y in metres).
    Returns:
        ``(k, T, 3)`` float32 cluster centres (headings the centres' mean heading), sorted by the
        lateral end point (right to left) so that the order does not depend on k-means' labels.
    """
    from sklearn.cluster import KMeans, MiniBatchKMeans

    x = np.asarray(futures, dtype=np.float64)
    if x.ndim != 3 or x.shape[2] != 3:
        raise VocabularyError(f"futures: expected (N, T, 3), got shape {x.shape}")
    if not 1 <= k <= len(x):
        raise VocabularyError(f"k = {k}: needs 1 <= k <= the number of futures ({len(x)})")
    feats = np.concatenate([x[..., :2], x[..., 2:] * heading_weight_m], axis=2).reshape(len(x), -1)
    algo = (KMeans(n_clusters=k, n_init=1, random_state=seed) if len(x) <= 20_000
            else MiniBatchKMeans(n_clusters=k, n_init=3, random_state=seed, batch_size=4096))
    labels = algo.fit_predict(feats)
    centres = algo.cluster_centers_.reshape(k, x.shape[1], 3)
    centres[..., 2] /= heading_weight_m
    # an empty cluster (possible with mini-batch k-means) keeps its centre; every centre is finite
    order = np.lexsort((centres[:, -1, 0], centres[:, -1, 1]))
    del labels
    return centres[order].astype(np.float32)
