"""Checkpoint IO: safetensors files (no code execution on load) with an integrity hash.

A checkpoint holds the network's tensors plus the normalisation tensors ``norm.*``
(input scale, target mean/std), and string metadata: format version, architecture
(``kind``, ``n_features``, ``hidden``, ``max_segment``, optionally ``n_stats_cols`` and
``stats_hidden`` for the segment-statistics sub-pipeline, ``readout_modes`` (the mode names)
for the mode-gated linear readout, ``readout_release`` (bool) for its release branch,
``n_release_cols`` for the release block and ``release_pitch`` (bool, v12) for its pitch row),
training summary, and
``sha256`` over the tensors (names, dtypes, shapes, bytes). :func:`load_checkpoint`
refuses a file that is not safetensors, whose hash does not match (tampered), or whose
tensors do not fit the architecture its metadata names (wrong shape).
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from monitor.contact.model import Ref27Net, TwoBranchCNN

__all__ = ["FORMAT", "CheckpointError", "LoadedModel", "save_checkpoint", "load_checkpoint", "tensor_digest"]

FORMAT = "slipmon-contact-v1"


class CheckpointError(ValueError):
    """A checkpoint file is unreadable, tampered with or does not fit its architecture."""


@dataclass(frozen=True)
class LoadedModel:
    """A network in eval mode, its normalisation tensors and metadata."""

    net: torch.nn.Module
    kind: str
    input_scale: torch.Tensor  # CNN: (12,) per-channel scale; ref27: (5,) std
    input_mean: torch.Tensor  # CNN: (12,) zeros; ref27: (5,) mean
    target_mean: torch.Tensor  # (3,) [mm]
    target_std: torch.Tensor  # (3,) [mm]
    meta: Mapping[str, Any]


def tensor_digest(tensors: Mapping[str, torch.Tensor]) -> str:
    h = hashlib.sha256()
    for name in sorted(tensors):
        t = tensors[name].detach().contiguous().cpu()
        h.update(name.encode())
        h.update(str(t.dtype).encode())
        h.update(str(tuple(t.shape)).encode())
        h.update(t.numpy().tobytes())
    return h.hexdigest()


def _build(kind: str, meta: Mapping[str, Any]) -> torch.nn.Module:
    if kind == "two_branch_cnn":
        from monitor.contact.features import SEGMENT_STATS_COLS, STATS_COLS

        n_stats = int(meta.get("n_stats_cols", 0))
        if n_stats not in (0, SEGMENT_STATS_COLS, STATS_COLS):
            raise CheckpointError(
                f"n_stats_cols must be 0, {SEGMENT_STATS_COLS} or {STATS_COLS} (the feature layouts), got {n_stats}"
            )
        readout = meta.get("readout_modes", [])
        if not isinstance(readout, list) or not all(isinstance(m, str) for m in readout):
            raise CheckpointError(f"readout_modes must be a list of mode names, got {readout!r}")
        if readout and not n_stats:
            raise CheckpointError("a readout needs the segment statistics (n_stats_cols > 0)")
        release = meta.get("readout_release", False)
        if not isinstance(release, bool) or (release and not readout):
            raise CheckpointError(f"readout_release must be a boolean (true only with readout_modes), got {release!r}")
        from monitor.contact.features import RELEASE_COLS

        n_rel = meta.get("n_release_cols", 0)
        if n_rel not in (0, RELEASE_COLS) or isinstance(n_rel, bool):
            raise CheckpointError(f"n_release_cols must be 0 or {RELEASE_COLS} (the release block), got {n_rel!r}")
        if n_rel and n_stats != STATS_COLS:
            raise CheckpointError(f"the release block needs the full statistics (n_stats_cols = {STATS_COLS})")
        pitch = meta.get("release_pitch", False)
        if not isinstance(pitch, bool) or (pitch and not n_rel):
            raise CheckpointError(f"release_pitch must be a boolean (true only with n_release_cols), got {pitch!r}")
        return TwoBranchCNN(
            int(meta["n_features"]),
            hidden=int(meta["hidden"]),
            n_stats_cols=n_stats,
            stats_hidden=int(meta.get("stats_hidden", 64)),
            readout_modes=len(readout),
            readout_release=release,
            n_release_cols=int(n_rel),
            release_pitch=pitch,
        )
    if kind == "ref27":
        return Ref27Net(hidden=int(meta["hidden"]))
    raise CheckpointError(f"unknown model kind {kind!r}")


def save_checkpoint(
    path: str | Path,
    net: torch.nn.Module,
    kind: str,
    *,
    input_scale: torch.Tensor,
    input_mean: torch.Tensor,
    target_mean: torch.Tensor,
    target_std: torch.Tensor,
    meta: Mapping[str, Any],
) -> None:
    """Write ``net`` and its normalisation as safetensors with JSON-encoded metadata.

    A network whose release block has the pitch row (``release_pitch``, v12) gets
    ``release_pitch: true`` in its metadata whatever ``meta`` says (the estimator builds its
    input from it).
    """
    from safetensors.torch import save_file

    if getattr(net, "release_pitch", False):
        meta = {**dict(meta), "release_pitch": True}

    tensors = {f"net.{k}": v.detach().contiguous().cpu().float() for k, v in net.state_dict().items()}
    tensors.update(
        {
            "norm.input_scale": input_scale.float().contiguous(),
            "norm.input_mean": input_mean.float().contiguous(),
            "norm.target_mean": target_mean.float().contiguous(),
            "norm.target_std": target_std.float().contiguous(),
        }
    )
    md = {
        "format": FORMAT,
        "kind": kind,
        "meta": json.dumps(dict(meta), sort_keys=True),
        "sha256": tensor_digest(tensors),
    }
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    save_file(tensors, str(path), metadata=md)
    Path(path).chmod(0o644)


def load_checkpoint(path: str | Path) -> LoadedModel:
    """Load a checkpoint written by :func:`save_checkpoint`; raises :class:`CheckpointError`."""
    from safetensors import SafetensorError, safe_open

    p = Path(path)
    if not p.is_file():
        raise CheckpointError(f"{p}: checkpoint not found")
    try:
        with safe_open(str(p), framework="pt") as f:
            md = f.metadata() or {}
            tensors = {k: f.get_tensor(k) for k in f.keys()}
    except (SafetensorError, OSError, ValueError, RuntimeError) as e:
        raise CheckpointError(f"{p}: not a readable safetensors checkpoint ({e})") from e
    if md.get("format") != FORMAT:
        raise CheckpointError(f"{p}: not a {FORMAT} checkpoint (format={md.get('format')!r})")
    if tensor_digest(tensors) != md.get("sha256"):
        raise CheckpointError(
            f"{p}: integrity check failed (tensors do not match their sha256): the file was modified or damaged"
        )
    try:
        meta = json.loads(md.get("meta", "{}"))
    except json.JSONDecodeError as e:
        raise CheckpointError(f"{p}: bad metadata ({e})") from e
    kind = md.get("kind", "")
    try:
        net = _build(kind, meta)
    except (KeyError, TypeError, ValueError) as e:
        raise CheckpointError(f"{p}: metadata does not describe a {kind} network ({e})") from e
    state = {k[4:]: v for k, v in tensors.items() if k.startswith("net.")}
    expected = net.state_dict()
    if set(state) != set(expected):
        raise CheckpointError(
            f"{p}: tensor names do not match a {kind} network "
            f"(missing {sorted(set(expected) - set(state))[:3]}, "
            f"unexpected {sorted(set(state) - set(expected))[:3]})"
        )
    for k, v in expected.items():
        if tuple(state[k].shape) != tuple(v.shape):
            raise CheckpointError(
                f"{p}: tensor {k} has shape {tuple(state[k].shape)}, the network needs {tuple(v.shape)}"
            )
    net.load_state_dict(state, strict=True)
    net.eval()
    norm = {}
    for k, n in (("input_scale", None), ("input_mean", None), ("target_mean", 3), ("target_std", 3)):
        t = tensors.get(f"norm.{k}")
        if t is None or t.ndim != 1 or (n is not None and t.shape[0] != n):
            raise CheckpointError(f"{p}: normalisation tensor norm.{k} missing or of the wrong shape")
        norm[k] = t
    n_in = 12 if kind == "two_branch_cnn" else 5
    if norm["input_scale"].shape[0] != n_in or norm["input_mean"].shape[0] != n_in:
        raise CheckpointError(f"{p}: input normalisation must have {n_in} entries")
    if not bool(torch.all(norm["input_scale"] > 0)) or not bool(torch.all(norm["target_std"] > 0)):
        raise CheckpointError(f"{p}: normalisation scales must be positive")
    return LoadedModel(net=net, kind=kind, meta=meta, **norm)
