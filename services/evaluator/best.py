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

__all__ = ["BEST_SCHEMA", "BestCheckpoint", "read_best"]

BEST_SCHEMA = "adfq.evaluator.best/1"


def _score(result: dict[str, Any]) -> float | None:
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
        from safetensors.numpy import save_file

        score = _score(result)
        if score is None or (self.score is not None and score <= self.score):
            return False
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
        return True


def _host(value: Any) -> np.ndarray:
    """A contiguous numpy copy of a tensor (CPU or not) or array."""
    if hasattr(value, "detach"):
        value = value.detach().cpu().numpy()
    return np.ascontiguousarray(value)
