"""Durable checkpoint/snapshot files: the previous one is kept and a damaged latest falls back."""

from __future__ import annotations

import logging

import pytest
import torch
from safetensors.torch import load_file, save_file

from services.plumbing.atomic import load_latest, previous_path, write_durably


def _save(value: float):
    return lambda tmp: save_file({"x": torch.tensor([value])}, str(tmp))


def _load(path):
    return float(load_file(str(path))["x"][0])


def test_write_keeps_the_previous_file_and_leaves_no_temporary(tmp_path):
    path = tmp_path / "ckpt.safetensors"
    write_durably(path, _save(1.0))
    assert not previous_path(path).exists()
    write_durably(path, _save(2.0))
    assert previous_path(path).name == "ckpt.prev.safetensors"
    assert (_load(path), _load(previous_path(path))) == (2.0, 1.0)
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "ckpt.prev.safetensors",
        "ckpt.safetensors",
    ]


def test_a_damaged_latest_falls_back_to_the_previous(tmp_path, caplog):
    path = tmp_path / "snap.safetensors"
    log = logging.getLogger("test.atomic")
    write_durably(path, _save(1.0))
    with pytest.raises(Exception):  # noqa: B017 - safetensors raises its own error type
        path.write_bytes(path.read_bytes()[:20])
        load_latest(path, _load, log)
    write_durably(path, _save(2.0))
    write_durably(path, _save(3.0))
    path.write_bytes(path.read_bytes()[:20])
    with caplog.at_level(logging.WARNING):
        value, used = load_latest(path, _load, log)
    assert (value, used) == (2.0, previous_path(path))
    assert "does not load" in caplog.text
    path.unlink()
    assert load_latest(path, _load, log) == (2.0, previous_path(path))
    previous_path(path).unlink()
    with pytest.raises(FileNotFoundError):
        load_latest(path, _load, log)
