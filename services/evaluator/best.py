"""The best version so far: ``checkpoints/best.safetensors`` (weights as ``net.*``, scores in
its metadata) and ``checkpoints/best.json`` (the same scores, readable without torch).

The best is the evaluation with the highest value of its protocol's headline metric; a tie or
a missing/non-finite score keeps the earlier one. Both files are written durably
(``services.plumbing.atomic.write_durably``: fsynced, renamed into place, the previous kept beside
them).
"""

from __future__ import annotations

import json
import logging
import math
from pathlib import Path
from typing import Any

import numpy as np

from services.plumbing.atomic import load_latest, write_durably

__all__ = ["BEST_SCHEMA", "BestCheckpoint", "read_best", "score_of"]

BEST_SCHEMA = "adfq.evaluator.best/1"


def score_of(result: dict[str, Any]) -> float | None:
    """The value of a result's headline metric (None when missing or not finite)."""
    value = result.get(result.get("headline", "return_mean"))
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        return None
    return float(value)


def read_best(path: Path, log: logging.Logger) -> dict[str, Any]:
    """The scores stored with a best checkpoint (its metadata).

    Raises:
        FileNotFoundError: no such file (nor its previous copy).
        ValueError: a file that is not an evaluator best checkpoint.
    """
    from safetensors import safe_open

    def load(p: Path) -> dict[str, Any]:
        with safe_open(str(p), framework="np") as f:
            raw = (f.metadata() or {}).get("meta")
        meta = json.loads(raw) if raw else {}
        if meta.get("schema") != BEST_SCHEMA:
            raise ValueError(f"{p}: not an evaluator best checkpoint")
        return meta

    return load_latest(Path(path), load, log)[0]


class BestCheckpoint:
    """Keeps the best evaluated version of a run.

    Args:
        path: ``RunDir(run_dir).best``; an existing file there is the best to beat (a
            restarted evaluator keeps its run's best).
        log: where a damaged existing file is reported.
    """

    def __init__(self, path: Path, log: logging.Logger) -> None:
        self.path = Path(path)
        self.log = log
        self.score: float | None = None
        self.version: int | None = None
        try:
            meta = read_best(self.path, log)
        except FileNotFoundError:
            return
        except Exception as err:  # unreadable: start over, the next evaluation replaces it
            log.warning("%s does not load (%s); the next evaluation replaces it", self.path, err)
            return
        self.score, self.version = meta.get("score"), meta.get("version")

    def offer(self, result: dict[str, Any], state_dict: dict[str, Any]) -> bool:
        """Keep ``state_dict`` (tensors or numpy arrays) if ``result`` beats the best so far;
        True when it did. The file is the same safetensors either way."""
        score = score_of(result)
        if score is None or (self.score is not None and score <= self.score):
            return False
        self._write(result, score, state_dict)
        return True

    def crown(
        self, result: dict[str, Any], state_dict: dict[str, Any], playoff: dict[str, Any]
    ) -> None:
        """Make ``state_dict`` the best whatever its periodic score (the end-of-run playoff
        found it at least as good); ``result`` is its periodic evaluation, whose score later
        evaluations of a resumed run are compared with, and ``playoff`` is kept beside it."""
        score = score_of(result)
        self._write({**result, "playoff": playoff}, score, state_dict)

    def weights(self) -> dict[str, np.ndarray]:
        """The best version's network weights as numpy arrays (the ``net.`` keys unprefixed).

        Raises:
            FileNotFoundError: no best yet (nor its previous copy).
        """
        from safetensors.numpy import load_file

        tensors = load_latest(self.path, lambda p: load_file(str(p)), self.log)[0]
        return {k.removeprefix("net."): v for k, v in tensors.items() if k.startswith("net.")}

    def _write(self, result: dict[str, Any], score: float | None, state_dict: dict) -> None:
        from safetensors.numpy import save_file

        meta = {
            "schema": BEST_SCHEMA,
            "version": result.get("version"),
            "step": result.get("step"),
            "headline": result.get("headline"),
            "score": score,
            "results": result,
        }
        tensors = {f"net.{k}": _host(v) for k, v in state_dict.items()}
        metadata = {"meta": json.dumps(meta)}
        write_durably(self.path, lambda tmp: save_file(tensors, str(tmp), metadata=metadata))
        sidecar = self.path.with_suffix(".json")
        write_durably(sidecar, lambda tmp: tmp.write_text(json.dumps(meta, indent=1)))
        self.score, self.version = score, result.get("version")


def _host(value: Any) -> np.ndarray:
    """A contiguous numpy copy of a tensor (CPU or not) or array."""
    if hasattr(value, "detach"):
        value = value.detach().cpu().numpy()
    return np.ascontiguousarray(value)
