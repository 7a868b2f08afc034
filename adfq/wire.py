"""The wire format: the one place where bytes crossing a process are made and read.

Every message of the distributed actor-learner service (DESIGN.md, "Data flow") is one
safetensors blob: named arrays plus a string metadata dict that carries the schema version,
the message kind, the run name and the kind's scalar fields (actor id, sequence number,
weights version, ...). Nothing is ever pickled. The service moves the experience tuples
(s, a, r, s') that Deep ADFQ learns from (thesis ch. 5, Alg. 2: actors' transitions, the
replay's sampled mini-batches with importance weights, the learner's new priorities and its
network weights), plus JSON stats.

`encode` runs the same validation as `decode`, so whatever encodes also decodes. `decode`
validates before it trusts: every problem raises one exception type, `WireError`, whose
`kind` (a `Problem`) says what was wrong; `RejectCounter` counts rejected messages per kind
and logs the first of each kind once, so a service drops bad input and keeps running.
"""

from __future__ import annotations

import json
import logging
import math
import threading
from collections.abc import Mapping
from dataclasses import dataclass
from enum import StrEnum
from typing import TYPE_CHECKING, Any, ClassVar, TypeVar, overload

import numpy as np
from safetensors.numpy import load as _load_numpy
from safetensors.numpy import save as _save_numpy

if TYPE_CHECKING:
    import torch

SCHEMA_VERSION = 1
"""Version of this wire format; a message with another version is rejected."""

DEFAULT_MAX_BYTES = 64 * 1024 * 1024
"""Largest payload `decode` accepts unless told otherwise (64 MiB)."""

_STATS_MAX_DEPTH = 4
_OBS_DTYPES = (np.dtype(np.float32), np.dtype(np.uint8))
_NP_DTYPES = {
    "BOOL": np.dtype(np.bool_),
    "U8": np.dtype(np.uint8),
    "I8": np.dtype(np.int8),
    "I16": np.dtype(np.int16),
    "I32": np.dtype(np.int32),
    "I64": np.dtype(np.int64),
    "F16": np.dtype(np.float16),
    "F32": np.dtype(np.float32),
    "F64": np.dtype(np.float64),
}
# Byte sizes of every dtype a header may name; BF16 exists only for weights (torch side).
_ITEMSIZE = {name: dt.itemsize for name, dt in _NP_DTYPES.items()} | {"BF16": 2}


class Problem(StrEnum):
    """What was wrong with a rejected message (the `kind` of a `WireError`)."""

    MALFORMED = "malformed"
    """Truncated or garbage bytes, or a safetensors header that does not add up."""
    OVERSIZED = "oversized"
    """Payload longer than the reader's `max_bytes`."""
    METADATA = "metadata"
    """Metadata missing, or a field missing or not parseable."""
    SCHEMA = "schema_version"
    """Written with another wire schema version."""
    KIND = "kind"
    """Another message kind than the reader expects."""
    RUN = "run"
    """Belongs to another run."""
    MISSING = "missing_array"
    """A required array is absent."""
    UNEXPECTED = "unexpected_array"
    """An array the kind does not define is present."""
    DTYPE = "dtype"
    """An array has the wrong dtype (or is not an array)."""
    SHAPE = "shape"
    """Wrong or inconsistent shapes (batch sizes differ, obs shape not the expected one)."""
    NONFINITE = "nonfinite"
    """NaN or inf in a float array or a stats value."""
    VALUE = "value"
    """A value out of its range (negative index, priority, version, empty id, ...)."""


class WireError(ValueError):
    """A message that cannot be trusted: raised by `decode` (and by `encode` on bad input).

    Attributes:
        kind: the `Problem`, used by `RejectCounter` to count and log once per kind.
        detail: a sentence a person can act on (which field, what was wrong).
    """

    def __init__(self, kind: Problem, detail: str) -> None:
        super().__init__(f"{kind.value}: {detail}")
        self.kind = kind
        self.detail = detail


# --- messages -------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class TransitionBatch:
    """A batch of N transitions from one actor (key `transitions/<actor>`).

    Attributes:
        actor_id: the actor that produced the batch.
        incarnation: changes every time the actor (re)starts, so replay tells a restart
            from lost messages.
        seq: per-incarnation sequence number, 0, 1, 2, ...; gaps mean lost batches.
        weights_version: version of the network weights the actor acted with.
        env_id: gymnasium id of the environment.
        obs: `[N, *obs_shape]` float32 or uint8.
        action: `[N]` int64, >= 0.
        reward: `[N]` float32.
        next_obs: same shape and dtype as `obs`.
        terminated: `[N]` bool, the episode ended in a terminal state (no bootstrap).
        truncated: `[N]` bool, the episode was cut by a time limit (bootstrap).
    """

    KIND: ClassVar[str] = "transitions"

    actor_id: str
    incarnation: str
    seq: int
    weights_version: int
    env_id: str
    obs: np.ndarray
    action: np.ndarray
    reward: np.ndarray
    next_obs: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray

    def __len__(self) -> int:
        return int(self.action.shape[0])

    @classmethod
    def from_tensors(
        cls,
        data: Mapping[str, Any],
        *,
        actor_id: str,
        incarnation: str,
        seq: int,
        env_id: str,
        weights_version: int | None = None,
    ) -> TransitionBatch:
        """Build a batch from the project's batch dict (as `services/actor` makes it).

        Args:
            data: torch tensors or numpy arrays under `observation` [N, ...], `action` [N],
                `reward` [N], `next_observation` [N, ...], `terminated` [N], `truncated` [N],
                and optionally `weights_version` [N]. Observations that are not uint8 are
                cast to float32, rewards to float32, actions to int64, flags to bool.
            actor_id, incarnation, seq, env_id: the message fields.
            weights_version: the policy version; default the oldest entry of
                `data["weights_version"]` (so lag is never under-estimated), 0 if absent.

        Returns:
            The batch (validated when encoded).

        Raises:
            WireError: a key is missing.
        """
        arrays = _arrays_from(data, TENSOR_KEYS)
        if weights_version is None:
            versions = data.get("weights_version")
            weights_version = 0 if versions is None else int(_to_numpy(versions).min())
        return cls(
            actor_id=actor_id,
            incarnation=incarnation,
            seq=seq,
            weights_version=weights_version,
            env_id=env_id,
            **arrays,
        )

    def to_tensors(self) -> dict[str, torch.Tensor]:
        """The project's batch dict of torch tensors (what `services/replay` stores).

        Returns:
            `observation`, `action`, `reward`, `next_observation`, `terminated`,
            `truncated` ([N, ...] as in the batch) and `weights_version` [N] int64.
        """
        import torch

        out = {TENSOR_KEYS[name]: torch.from_numpy(getattr(self, name)) for name in TENSOR_KEYS}
        out["weights_version"] = torch.full((len(self),), self.weights_version, dtype=torch.int64)
        return out


@dataclass(frozen=True, eq=False)
class SampleRequest:
    """The learner asks replay for a batch (query payload on `replay/sample`).

    Attributes:
        request_id: chosen by the learner, echoed in the reply.
        batch_size: number of transitions wanted, >= 1.
    """

    KIND: ClassVar[str] = "sample_request"

    request_id: int
    batch_size: int


@dataclass(frozen=True, eq=False)
class SampleReply:
    """A sampled batch from replay, with what the learner needs for priority updates.

    Attributes:
        request_id: the `SampleRequest.request_id` answered.
        obs, action, reward, next_obs, terminated, truncated: as in `TransitionBatch`, `[N, ...]`.
        index: `[N]` int64 replay indices, sent back in a `PriorityUpdate`.
        weights: `[N]` float32 importance weights (all 1 for uniform sampling), >= 0.
        weights_version: `[N]` int64, the policy version that produced each transition
            (the learner measures policy lag with it).
    """

    KIND: ClassVar[str] = "sample_reply"

    request_id: int
    obs: np.ndarray
    action: np.ndarray
    reward: np.ndarray
    next_obs: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    index: np.ndarray
    weights: np.ndarray
    weights_version: np.ndarray

    def __len__(self) -> int:
        return int(self.action.shape[0])

    @classmethod
    def from_tensors(cls, request_id: int, data: Mapping[str, Any], index: Any) -> SampleReply:
        """Build a reply from a replay sample in the project's batch-dict layout.

        Args:
            request_id: the request answered.
            data: as `TransitionBatch.from_tensors` takes, plus `weights_version` [N] and
                optionally `priority_weight` [N] (default all ones).
            index: [N] replay indices (tensor or array).

        Raises:
            WireError: a key is missing.
        """
        arrays = _arrays_from(data, TENSOR_KEYS)
        if "weights_version" not in data:
            raise WireError(Problem.MISSING, "sample lacks 'weights_version'")
        n = len(arrays["action"])
        weights = data.get("priority_weight")
        return cls(
            request_id=request_id,
            index=_to_numpy(index).astype(np.int64, copy=False),
            weights=(
                np.ones(n, np.float32)
                if weights is None
                else _to_numpy(weights).astype(np.float32, copy=False)
            ),
            weights_version=_to_numpy(data["weights_version"]).astype(np.int64, copy=False),
            **arrays,
        )

    def to_tensors(self) -> tuple[dict[str, torch.Tensor], torch.Tensor]:
        """The learner's batch dict and the replay indices.

        Returns:
            (`observation`, `action`, `reward`, `next_observation`, `terminated`,
            `truncated`, `priority_weight` [N] float32, `weights_version` [N] int64;
            `index` [N] int64) as torch tensors.
        """
        import torch

        out = {TENSOR_KEYS[name]: torch.from_numpy(getattr(self, name)) for name in TENSOR_KEYS}
        out["priority_weight"] = torch.from_numpy(self.weights)
        out["weights_version"] = torch.from_numpy(self.weights_version)
        return out, torch.from_numpy(self.index)


@dataclass(frozen=True, eq=False)
class NotReady:
    """Replay's answer when it cannot sample yet (too few transitions, rate limiter).

    Attributes:
        request_id: the `SampleRequest.request_id` answered.
        reason: a short sentence, e.g. "replay holds 120 < min_size 1000".
    """

    KIND: ClassVar[str] = "not_ready"

    request_id: int
    reason: str


@dataclass(frozen=True, eq=False)
class InsertAck:
    """Replay's acknowledgement to one actor (key `replay/acks/<actor>`): flow control.

    Attributes:
        actor_id: the actor it answers.
        incarnation: the actor incarnation the sequence number belongs to.
        seq: the highest sequence number of that incarnation replay has inserted (or dropped as
            a duplicate), i.e. everything up to it may leave the actor's outbox; -1 for none.
        pending: that actor's messages replay holds but the rate limiter has not let in yet.
    """

    KIND: ClassVar[str] = "insert_ack"

    actor_id: str
    incarnation: str
    seq: int
    pending: int


@dataclass(frozen=True, eq=False)
class PriorityUpdate:
    """New priorities for sampled replay indices (key `replay/priorities`).

    Attributes:
        index: `[N]` int64 replay indices, >= 0.
        priority: `[N]` float32, finite and >= 0.
    """

    KIND: ClassVar[str] = "priorities"

    index: np.ndarray
    priority: np.ndarray

    def __len__(self) -> int:
        return int(self.index.shape[0])


@dataclass(frozen=True, eq=False)
class Weights:
    """The learner's network weights (key `weights`).

    Attributes:
        version: monotonically increasing weights version, >= 0.
        learner_step: learner update count when the weights were taken, >= 0.
        state_dict: flat `name -> torch.Tensor` (as `module.state_dict()` gives); float
            tensors must be finite. Decoded tensors are CPU tensors.
    """

    KIND: ClassVar[str] = "weights"

    version: int
    learner_step: int
    state_dict: dict[str, torch.Tensor]


@dataclass(frozen=True, eq=False)
class Stats:
    """A service's stats or metrics snapshot (keys `stats/<role>/<id>`, `metrics/eval`).

    Attributes:
        role: the service role ("actor", "replay", "learner", "evaluator", ...).
        service_id: the service's id within its role.
        time_ns: wall-clock time of the snapshot, ns since the Unix epoch.
        values: JSON object: str keys; values are finite numbers, str, bool, None, or
            nested objects of the same (at most 4 levels deep).
    """

    KIND: ClassVar[str] = "stats"

    role: str
    service_id: str
    time_ns: int
    values: dict[str, Any]


Message = (
    TransitionBatch
    | SampleRequest
    | SampleReply
    | NotReady
    | InsertAck
    | PriorityUpdate
    | Weights
    | Stats
)
"""Any message this module encodes."""

M = TypeVar(
    "M",
    TransitionBatch,
    SampleRequest,
    SampleReply,
    NotReady,
    InsertAck,
    PriorityUpdate,
    Weights,
    Stats,
)

_CLASSES: dict[str, type] = {cls.KIND: cls for cls in M.__constraints__}

TENSOR_KEYS = {
    "obs": "observation",
    "action": "action",
    "reward": "reward",
    "next_obs": "next_observation",
    "terminated": "terminated",
    "truncated": "truncated",
}
"""Wire array name -> key in the project's batch dicts (`services/*/core.py`, `adfq.losses`)."""

_TRANSITION_ARRAYS = tuple(TENSOR_KEYS)
_SAMPLE_ARRAYS = (*_TRANSITION_ARRAYS, "index", "weights", "weights_version")


# --- public functions -----------------------------------------------------------------------------


def encode(msg: Message, run: str) -> bytes:
    """Encode a message for run `run`.

    Args:
        msg: any `Message`; its arrays are validated exactly as `decode` will.
        run: the run name stamped into the metadata (non-empty).

    Returns:
        The safetensors bytes.

    Raises:
        WireError: the message would not pass `decode` (wrong dtype, shape, NaN, ...).
    """
    _check_text("run", run)
    _validate(msg, obs_shape=None)
    meta = {"schema": str(SCHEMA_VERSION), "kind": msg.KIND, "run": run, **_fields_to_meta(msg)}
    if isinstance(msg, Weights):
        from safetensors.torch import save as save_torch

        return save_torch(_unshared(msg.state_dict), metadata=meta)
    arrays = {name: np.ascontiguousarray(getattr(msg, name)) for name in _array_names(msg)}
    return _save_numpy(arrays, metadata=meta)


def _unshared(state_dict: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """CPU, contiguous tensors; tied ones are copied, since safetensors refuses shared memory."""
    tensors: dict[str, torch.Tensor] = {}
    seen: set[int] = set()
    for name, value in state_dict.items():
        tensor = value.detach().cpu().contiguous()
        storage = tensor.untyped_storage().data_ptr()
        if storage in seen:
            tensor = tensor.clone()
        seen.add(tensor.untyped_storage().data_ptr())
        tensors[name] = tensor
    return tensors


@overload
def decode(
    data: bytes | bytearray,
    expected: type[M],
    run: str,
    *,
    max_bytes: int = ...,
    obs_shape: tuple[int, ...] | None = ...,
) -> M: ...
@overload
def decode(
    data: bytes | bytearray,
    expected: tuple[type[Any], ...],
    run: str,
    *,
    max_bytes: int = ...,
    obs_shape: tuple[int, ...] | None = ...,
) -> Message: ...
def decode(
    data: bytes | bytearray,
    expected: type[Any] | tuple[type[Any], ...],
    run: str,
    *,
    max_bytes: int = DEFAULT_MAX_BYTES,
    obs_shape: tuple[int, ...] | None = None,
) -> Message:
    """Decode and validate a message.

    Args:
        data: the payload bytes.
        expected: the message class wanted, or a tuple of classes (e.g.
            `(SampleReply, NotReady)` for a sample query's answer).
        run: the run name the message must carry.
        max_bytes: payloads longer than this are rejected before parsing.
        obs_shape: if given, `obs.shape[1:]` of a `TransitionBatch` or `SampleReply` must
            equal it.

    Returns:
        The message, an instance of (one of) `expected`.

    Raises:
        WireError: with `kind` saying what was wrong; nothing else is raised for any bytes.
    """
    classes = expected if isinstance(expected, tuple) else (expected,)
    meta, entries = _read_header(data, max_bytes)
    if meta["run"] != run:
        raise WireError(Problem.RUN, f"message is for run {meta['run']!r}, expected {run!r}")
    kind = meta["kind"]
    if kind not in {cls.KIND for cls in classes}:
        wanted = " or ".join(repr(cls.KIND) for cls in classes)
        raise WireError(Problem.KIND, f"message kind is {kind!r}, expected {wanted}")
    cls = _CLASSES[kind]
    if cls is not Weights:
        bad = sorted(name for name, (dtype, _) in entries.items() if dtype not in _NP_DTYPES)
        if bad:
            raise WireError(Problem.DTYPE, f"arrays {bad} have a dtype numpy cannot hold")
    try:
        if cls is Weights:
            from safetensors.torch import load as load_torch

            arrays: dict[str, Any] = load_torch(bytes(data))
        else:
            arrays = _load_numpy(bytes(data))
    except Exception as exc:  # the header checks passed, so this is a corrupt body
        raise WireError(Problem.MALFORMED, f"safetensors could not load the arrays: {exc}") from exc
    msg = _build(cls, meta, arrays)
    _validate(msg, obs_shape=obs_shape)
    return msg


class RejectCounter:
    """Counts rejected messages per `Problem` and logs the first of each kind once.

    Thread-safe: a service's receive threads may share one counter.

    Args:
        logger: where the first reject of each kind is logged (warning level);
            default the `adfq.wire` logger.
        what: what the counter guards, used in the log line (e.g. "transitions").
    """

    def __init__(self, logger: logging.Logger | None = None, what: str = "message") -> None:
        self._logger = logger if logger is not None else logging.getLogger("adfq.wire")
        self._what = what
        self._counts: dict[str, int] = {}
        self._lock = threading.Lock()

    def reject(self, err: WireError, source: str | None = None) -> None:
        """Count `err`; log it if it is the first reject of its kind.

        Args:
            err: the error `decode` raised.
            source: where the message came from (e.g. the key expression), for the log.
        """
        with self._lock:
            count = self._counts.get(err.kind.value, 0) + 1
            self._counts[err.kind.value] = count
        if count == 1:
            origin = f" from {source}" if source else ""
            self._logger.warning(
                "dropped a %s%s (%s): %s; further %r rejects are only counted",
                self._what,
                origin,
                err.kind.value,
                err.detail,
                err.kind.value,
            )

    @property
    def counts(self) -> dict[str, int]:
        """Rejects so far per problem kind (`Problem` value -> count); a copy."""
        with self._lock:
            return dict(self._counts)

    @property
    def total(self) -> int:
        """All rejects so far."""
        with self._lock:
            return sum(self._counts.values())


def _to_numpy(value: Any) -> np.ndarray:
    if hasattr(value, "detach"):  # a torch tensor; torch is not imported for numpy users
        return value.detach().cpu().numpy()
    return np.asarray(value)


def _arrays_from(data: Mapping[str, Any], keys: Mapping[str, str]) -> dict[str, np.ndarray]:
    """Wire arrays from a batch dict, cast to the wire dtypes."""
    missing = [key for key in keys.values() if key not in data]
    if missing:
        raise WireError(Problem.MISSING, f"batch dict lacks {missing}")
    arrays = {name: _to_numpy(data[key]) for name, key in keys.items()}
    for name in ("obs", "next_obs"):
        if arrays[name].dtype != np.uint8:
            arrays[name] = arrays[name].astype(np.float32, copy=False)
    casts = {
        "action": np.int64,
        "reward": np.float32,
        "terminated": np.bool_,
        "truncated": np.bool_,
    }
    for name, dtype in casts.items():
        arrays[name] = arrays[name].astype(dtype, copy=False)
    return arrays


# --- header ---------------------------------------------------------------------------------------


def _read_header(
    data: bytes | bytearray, max_bytes: int
) -> tuple[dict[str, str], dict[str, tuple[str, tuple[int, ...]]]]:
    """Parse and check the safetensors header without trusting it.

    Returns the metadata and `name -> (dtype, shape)` of every array; raises WireError.
    """
    if not isinstance(data, bytes | bytearray):
        raise WireError(Problem.MALFORMED, f"payload is {type(data).__name__}, expected bytes")
    size = len(data)
    if size > max_bytes:
        raise WireError(Problem.OVERSIZED, f"payload is {size} bytes > max_bytes {max_bytes}")
    if size < 8:
        raise WireError(Problem.MALFORMED, f"truncated: {size} bytes, no room for the header size")
    header_len = int.from_bytes(data[:8], "little")
    if header_len > size - 8:
        raise WireError(
            Problem.MALFORMED,
            f"truncated or garbage: header claims {header_len} bytes, payload has {size - 8}",
        )
    try:
        header = json.loads(bytes(data[8 : 8 + header_len]).decode("utf-8"))
    except (UnicodeDecodeError, ValueError, RecursionError) as exc:
        raise WireError(Problem.MALFORMED, f"header is not JSON: {exc}") from exc
    if not isinstance(header, dict):
        raise WireError(Problem.MALFORMED, "header is not a JSON object")
    meta = header.pop("__metadata__", None)
    if not isinstance(meta, dict) or not all(
        isinstance(k, str) and isinstance(v, str) for k, v in meta.items()
    ):
        raise WireError(Problem.METADATA, "no string metadata in the safetensors header")
    for field in ("schema", "kind", "run"):
        if field not in meta:
            raise WireError(Problem.METADATA, f"metadata field {field!r} is missing")
    if meta["schema"] != str(SCHEMA_VERSION):
        raise WireError(
            Problem.SCHEMA,
            f"schema version {meta['schema']!r}, this reader speaks {SCHEMA_VERSION}",
        )
    if meta["kind"] not in _CLASSES:
        raise WireError(Problem.KIND, f"unknown message kind {meta['kind']!r}")
    entries = _check_entries(header, size - 8 - header_len)
    return meta, entries


def _check_entries(header: dict[str, Any], body_len: int) -> dict[str, tuple[str, tuple[int, ...]]]:
    """Check dtype, shape and offsets of every array so that loading cannot misread."""
    entries: dict[str, tuple[str, tuple[int, ...]]] = {}
    spans: list[tuple[int, int, str]] = []
    for name, info in header.items():
        if not isinstance(info, dict):
            raise WireError(Problem.MALFORMED, f"header entry {name!r} is not an object")
        dtype, shape, offsets = info.get("dtype"), info.get("shape"), info.get("data_offsets")
        if dtype not in _ITEMSIZE:
            raise WireError(Problem.MALFORMED, f"array {name!r}: unknown dtype {dtype!r}")
        if not isinstance(shape, list) or not all(_is_nonneg_int(d) for d in shape):
            raise WireError(Problem.MALFORMED, f"array {name!r}: bad shape {shape!r}")
        if (
            not isinstance(offsets, list)
            or len(offsets) != 2
            or not all(_is_nonneg_int(o) for o in offsets)
        ):
            raise WireError(Problem.MALFORMED, f"array {name!r}: bad data_offsets {offsets!r}")
        begin, end = offsets
        if end - begin != math.prod(shape) * _ITEMSIZE[dtype]:
            raise WireError(Problem.MALFORMED, f"array {name!r}: offsets do not match its shape")
        entries[name] = (dtype, tuple(shape))
        spans.append((begin, end, name))
    position = 0
    for begin, end, name in sorted(spans):
        if begin != position:
            raise WireError(Problem.MALFORMED, f"array {name!r}: data not contiguous")
        position = end
    if position != body_len:
        raise WireError(
            Problem.MALFORMED,
            f"truncated or padded: arrays need {position} bytes, body has {body_len}",
        )
    return entries


def _is_nonneg_int(x: Any) -> bool:
    return isinstance(x, int) and not isinstance(x, bool) and x >= 0


# --- metadata fields ------------------------------------------------------------------------------


def _array_names(msg: Message) -> tuple[str, ...]:
    if isinstance(msg, TransitionBatch):
        return _TRANSITION_ARRAYS
    if isinstance(msg, SampleReply):
        return _SAMPLE_ARRAYS
    if isinstance(msg, PriorityUpdate):
        return ("index", "priority")
    return ()


def _fields_to_meta(msg: Message) -> dict[str, str]:
    if isinstance(msg, TransitionBatch):
        return {
            "actor_id": msg.actor_id,
            "incarnation": msg.incarnation,
            "seq": str(msg.seq),
            "weights_version": str(msg.weights_version),
            "env_id": msg.env_id,
        }
    if isinstance(msg, SampleRequest):
        return {"request_id": str(msg.request_id), "batch_size": str(msg.batch_size)}
    if isinstance(msg, SampleReply):
        return {"request_id": str(msg.request_id)}
    if isinstance(msg, NotReady):
        return {"request_id": str(msg.request_id), "reason": msg.reason}
    if isinstance(msg, InsertAck):
        return {
            "actor_id": msg.actor_id,
            "incarnation": msg.incarnation,
            "seq": str(msg.seq),
            "pending": str(msg.pending),
        }
    if isinstance(msg, Weights):
        return {"version": str(msg.version), "learner_step": str(msg.learner_step)}
    if isinstance(msg, Stats):
        return {
            "role": msg.role,
            "service_id": msg.service_id,
            "time_ns": str(msg.time_ns),
            "values": json.dumps(msg.values, allow_nan=False),
        }
    return {}


def _meta_int(meta: Mapping[str, str], field: str) -> int:
    text = meta.get(field)
    if text is None:
        raise WireError(Problem.METADATA, f"metadata field {field!r} is missing")
    try:
        return int(text)
    except ValueError as exc:
        raise WireError(
            Problem.METADATA, f"metadata field {field!r}={text!r} is not an integer"
        ) from exc


def _meta_str(meta: Mapping[str, str], field: str) -> str:
    text = meta.get(field)
    if text is None:
        raise WireError(Problem.METADATA, f"metadata field {field!r} is missing")
    return text


def _build(cls: type, meta: dict[str, str], arrays: dict[str, Any]) -> Message:
    """Make a message from checked metadata and loaded arrays (validated afterwards)."""
    if cls is Weights:
        return Weights(_meta_int(meta, "version"), _meta_int(meta, "learner_step"), arrays)
    if cls is Stats:
        text = _meta_str(meta, "values")
        try:
            values = json.loads(text)
        except (ValueError, RecursionError) as exc:
            raise WireError(Problem.METADATA, f"stats values are not JSON: {exc}") from exc
        return Stats(
            _meta_str(meta, "role"),
            _meta_str(meta, "service_id"),
            _meta_int(meta, "time_ns"),
            values,
        )
    if cls is SampleRequest:
        _take_arrays(arrays, ())
        return SampleRequest(_meta_int(meta, "request_id"), _meta_int(meta, "batch_size"))
    if cls is NotReady:
        _take_arrays(arrays, ())
        return NotReady(_meta_int(meta, "request_id"), _meta_str(meta, "reason"))
    if cls is InsertAck:
        _take_arrays(arrays, ())
        return InsertAck(
            _meta_str(meta, "actor_id"),
            _meta_str(meta, "incarnation"),
            _meta_int(meta, "seq"),
            _meta_int(meta, "pending"),
        )
    if cls is PriorityUpdate:
        return PriorityUpdate(**_take_arrays(arrays, ("index", "priority")))
    if cls is SampleReply:
        return SampleReply(_meta_int(meta, "request_id"), **_take_arrays(arrays, _SAMPLE_ARRAYS))
    return TransitionBatch(
        actor_id=_meta_str(meta, "actor_id"),
        incarnation=_meta_str(meta, "incarnation"),
        seq=_meta_int(meta, "seq"),
        weights_version=_meta_int(meta, "weights_version"),
        env_id=_meta_str(meta, "env_id"),
        **_take_arrays(arrays, _TRANSITION_ARRAYS),
    )


def _take_arrays(arrays: dict[str, Any], names: tuple[str, ...]) -> dict[str, Any]:
    missing = [n for n in names if n not in arrays]
    if missing:
        raise WireError(Problem.MISSING, f"arrays {missing} are missing")
    extra = sorted(set(arrays) - set(names))
    if extra:
        raise WireError(Problem.UNEXPECTED, f"arrays {extra} are not part of this message kind")
    return {n: arrays[n] for n in names}


# --- validation -----------------------------------------------------------------------------------


def _validate(msg: Message, obs_shape: tuple[int, ...] | None) -> None:
    """Raise WireError unless `msg` is well-formed (same checks on both sides of the wire)."""
    if isinstance(msg, TransitionBatch):
        for field in ("actor_id", "incarnation", "env_id"):
            _check_text(field, getattr(msg, field))
        _check_nonneg("seq", msg.seq)
        _check_nonneg("weights_version", msg.weights_version)
        _check_batch(msg, _TRANSITION_ARRAYS, obs_shape)
    elif isinstance(msg, SampleReply):
        _check_nonneg("request_id", msg.request_id)
        _check_batch(msg, _SAMPLE_ARRAYS, obs_shape)
    elif isinstance(msg, PriorityUpdate):
        _check_batch(msg, ("index", "priority"), None)
    elif isinstance(msg, SampleRequest):
        _check_nonneg("request_id", msg.request_id)
        _check_nonneg("batch_size", msg.batch_size)
        if msg.batch_size < 1:
            raise WireError(Problem.VALUE, "batch_size must be >= 1 (got 0)")
    elif isinstance(msg, NotReady):
        _check_nonneg("request_id", msg.request_id)
        _check_text("reason", msg.reason)
    elif isinstance(msg, InsertAck):
        _check_text("actor_id", msg.actor_id)
        _check_text("incarnation", msg.incarnation)
        _check_nonneg("pending", msg.pending)
        if not isinstance(msg.seq, int) or isinstance(msg.seq, bool) or msg.seq < -1:
            raise WireError(Problem.VALUE, f"seq must be an integer >= -1 (got {msg.seq!r})")
    elif isinstance(msg, Weights):
        _check_nonneg("version", msg.version)
        _check_nonneg("learner_step", msg.learner_step)
        _check_state_dict(msg.state_dict)
    elif isinstance(msg, Stats):
        _check_text("role", msg.role)
        _check_text("service_id", msg.service_id)
        _check_nonneg("time_ns", msg.time_ns)
        _check_json_object("values", msg.values, depth=0)
    else:
        raise WireError(Problem.KIND, f"{type(msg).__name__} is not a wire message")


# Per array: allowed dtypes (None: the obs dtypes) and whether it is [N] (else [N, ...]).
_ARRAY_SPECS: dict[str, tuple[tuple[np.dtype, ...] | None, bool]] = {
    "obs": (None, False),
    "next_obs": (None, False),
    "action": ((np.dtype(np.int64),), True),
    "reward": ((np.dtype(np.float32),), True),
    "terminated": ((np.dtype(np.bool_),), True),
    "truncated": ((np.dtype(np.bool_),), True),
    "index": ((np.dtype(np.int64),), True),
    "weights": ((np.dtype(np.float32),), True),
    "weights_version": ((np.dtype(np.int64),), True),
    "priority": ((np.dtype(np.float32),), True),
}
_NONNEG_ARRAYS = ("action", "index", "weights", "weights_version", "priority")


def _check_batch(msg: Any, names: tuple[str, ...], obs_shape: tuple[int, ...] | None) -> None:
    arrays: dict[str, np.ndarray] = {}
    for name in names:
        arr = getattr(msg, name)
        if not isinstance(arr, np.ndarray):
            raise WireError(
                Problem.DTYPE, f"{name} must be a numpy array (got {type(arr).__name__})"
            )
        dtypes, flat = _ARRAY_SPECS[name]
        allowed = _OBS_DTYPES if dtypes is None else dtypes
        if arr.dtype not in allowed:
            wanted = " or ".join(str(d) for d in allowed)
            raise WireError(Problem.DTYPE, f"{name} has dtype {arr.dtype}, expected {wanted}")
        if flat and arr.ndim != 1:
            raise WireError(Problem.SHAPE, f"{name} must be [N] (got shape {arr.shape})")
        if not flat and arr.ndim < 2:
            raise WireError(Problem.SHAPE, f"{name} must be [N, ...] (got shape {arr.shape})")
        arrays[name] = arr
    n = arrays[names[0]].shape[0]
    for name, arr in arrays.items():
        if arr.shape[0] != n:
            raise WireError(
                Problem.SHAPE, f"{name} has batch size {arr.shape[0]}, {names[0]} has {n}"
            )
    if n == 0:
        raise WireError(Problem.SHAPE, "empty batch (N = 0)")
    if "obs" in arrays:
        obs, next_obs = arrays["obs"], arrays["next_obs"]
        if next_obs.shape != obs.shape or next_obs.dtype != obs.dtype:
            raise WireError(
                Problem.SHAPE,
                f"next_obs {next_obs.shape} {next_obs.dtype} differs from obs "
                f"{obs.shape} {obs.dtype}",
            )
        if obs_shape is not None and obs.shape[1:] != tuple(obs_shape):
            raise WireError(
                Problem.SHAPE, f"obs shape {obs.shape[1:]} differs from expected {tuple(obs_shape)}"
            )
    for name, arr in arrays.items():
        if arr.dtype.kind == "f" and not np.isfinite(arr).all():
            raise WireError(Problem.NONFINITE, f"{name} holds NaN or inf")
    for name in _NONNEG_ARRAYS:
        if name in arrays and (arrays[name] < 0).any():
            raise WireError(Problem.VALUE, f"{name} has negative entries")


def _check_state_dict(state_dict: Any) -> None:
    import torch

    if not isinstance(state_dict, dict) or not state_dict:
        raise WireError(Problem.MISSING, "state_dict is empty")
    for name, tensor in state_dict.items():
        _check_text("state_dict key", name)
        if not isinstance(tensor, torch.Tensor):
            raise WireError(
                Problem.DTYPE, f"state_dict[{name!r}] is {type(tensor).__name__}, not a tensor"
            )
        if tensor.is_floating_point() and not bool(torch.isfinite(tensor).all()):
            raise WireError(Problem.NONFINITE, f"state_dict[{name!r}] holds NaN or inf")


def _check_json_object(where: str, value: Any, depth: int) -> None:
    if not isinstance(value, dict):
        raise WireError(
            Problem.VALUE, f"{where} must be a JSON object (got {type(value).__name__})"
        )
    if depth >= _STATS_MAX_DEPTH:
        raise WireError(Problem.VALUE, f"{where} nests deeper than {_STATS_MAX_DEPTH} levels")
    for key, item in value.items():
        if not isinstance(key, str):
            raise WireError(Problem.VALUE, f"{where} has a non-string key {key!r}")
        if isinstance(item, dict):
            _check_json_object(f"{where}.{key}", item, depth + 1)
        elif isinstance(item, float) and not math.isfinite(item):
            raise WireError(Problem.NONFINITE, f"{where}.{key} is {item}")
        elif item is not None and not isinstance(item, str | int | float):
            raise WireError(
                Problem.VALUE, f"{where}.{key} is {type(item).__name__}, not a number/str/bool"
            )


def _check_text(field: str, value: Any) -> None:
    if not isinstance(value, str) or not value:
        raise WireError(Problem.VALUE, f"{field} must be a non-empty string (got {value!r})")


def _check_nonneg(field: str, value: Any) -> None:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 0:
        raise WireError(Problem.VALUE, f"{field} must be an integer >= 0 (got {value!r})")
