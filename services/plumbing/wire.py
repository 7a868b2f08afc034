"""The wire format: the one place where bytes crossing a process are made and read.

Every message of the actor-learner service (docs/design.md, "Wire format") is one safetensors
blob: named arrays plus string metadata (schema version, message kind, run name, the kind's
scalar fields); nothing is pickled. It carries the transitions (s, a, r, s') Deep ADFQ learns from
(thesis ch. 5, Alg. 2), sampled mini-batches, priorities, network weights and JSON stats.

A message kind is one `@message_kind` dataclass whose fields each declare a rule (`Meta`,
`Array`, `Tensors`, `Rows`): that table is all the one codec knows of it. Transition batches
travel as one TensorDict in the loss's layout (`TRANSITION_COLUMNS`), flattened into named
arrays and decoded straight back into a TensorDict. `decode` lets the safetensors
loader check the layout (sizes, offsets, dtypes) and then checks, once, what only this module
knows: run, kind, fields, array names, dtypes, shapes, finite values, ranges; `encode` runs the
same checks, so whatever encodes also decodes. Every problem raises `WireError`, whose `kind` (a
`Problem`) says what was wrong; services hand each one to a `RejectCounter`, which counts it for
the service's stats and logs the first of each kind, so bad input is dropped and the service
keeps running.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import threading
from collections.abc import Mapping
from dataclasses import dataclass
from enum import StrEnum
from typing import TYPE_CHECKING, Any, ClassVar, TypeVar, dataclass_transform, overload

import numpy as np
from safetensors.numpy import load as _load_numpy
from safetensors.numpy import save as _save_numpy

from adfq.batches import rows_of

if TYPE_CHECKING:
    import torch
    from tensordict import TensorDict

SCHEMA_VERSION = 2
"""Version of this wire format; a message with another version is rejected (2: transition
batches and sampled batches are TensorDicts in the loss layout, `TRANSITION_COLUMNS`)."""

DEFAULT_MAX_BYTES = 64 * 1024 * 1024
"""Largest payload `decode` accepts unless told otherwise (64 MiB)."""

_STATS_MAX_DEPTH = 4
_NP = {"BOOL", "U8", "I8", "U16", "I16", "U32", "I32", "U64", "I64", "F16", "F32", "F64"}
"""Safetensors dtypes numpy holds (BF16 and the float8s can only be `Tensors`)."""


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


class RejectCounter:
    """Counts rejected messages per `Problem` and logs the first of each kind once.

    Thread-safe: a service's receive threads may share one counter.

    Args:
        logger: where the first reject of each kind is logged (warning level);
            default the `services.plumbing.wire` logger.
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


# --- the rules a message kind's table is made of --------------------------------------------------


@dataclass(frozen=True)
class Meta:
    """A metadata field: a non-empty `str`, an `int` >= `low`, or a JSON object (`dict`)."""

    type: type
    low: int = 0

    def dump(self, value: Any) -> str:
        return json.dumps(value, allow_nan=False) if self.type is dict else str(value)

    def load(self, name: str, text: str) -> Any:
        try:
            return text if self.type is str else int(text) if self.type is int else json.loads(text)
        except (ValueError, RecursionError) as exc:
            what = "an integer" if self.type is int else "JSON"
            raise WireError(Problem.METADATA, f"metadata field {name!r} is not {what}") from exc

    def check(self, name: str, value: Any) -> None:
        if self.type is dict:
            _check_json_object(name, value, depth=0)
        elif self.type is str and (not isinstance(value, str) or not value):
            raise WireError(Problem.VALUE, f"{name} must be a non-empty string (got {value!r})")
        elif self.type is int and (
            isinstance(value, bool) or not isinstance(value, int | np.integer) or value < self.low
        ):
            raise WireError(
                Problem.VALUE, f"{name} must be an integer >= {self.low} (got {value!r})"
            )


TEXT, COUNT, JSON = Meta(str), Meta(int), Meta(dict)
"""A non-empty string; an integer >= 0; a JSON object (str keys; finite numbers, str, bool, None,
or nested objects of the same, at most 4 levels deep)."""


@dataclass(frozen=True)
class Array:
    """A batch array, `[N, *tail]` or (`obs`) `[N, *obs_shape]`; a message's arrays share N >= 1.

    Attributes:
        dtypes: the dtypes allowed.
        obs: an observation; a message's observations share shape, dtype and `obs_shape`.
        nonneg: entries must be >= 0 (float arrays must always be finite).
        tail: the shape of one entry (`(1,)` for TorchRL's `[N, 1]` rewards and flags).
    """

    dtypes: tuple[np.dtype, ...]
    obs: bool = False
    nonneg: bool = False
    tail: tuple[int, ...] = ()


@dataclass(frozen=True)
class Rows:
    """A TensorDict `[N]` whose flattened keys (`td.flatten_keys(".")`) are exactly `columns`.

    On the wire each column is one safetensors array named by its flattened key; `decode`
    checks them as `Array`s and hands back the nested TensorDict (`next.reward` ->
    `td["next", "reward"]`), sharing memory with the decoded arrays. `encode` also takes the
    flat columns themselves (a `str -> numpy array` dict), which a torch-free actor builds.
    """

    columns: Mapping[str, Array]


@dataclass(frozen=True)
class Tensors:
    """All of a message's arrays as a flat `name -> torch.Tensor` dict (non-empty, finite);
    `decode(..., numpy_tensors=True)` gives numpy arrays instead and never imports torch."""


def rule(spec: Meta | Array | Tensors | Rows, doc: str) -> Any:
    """Declare a message field: its wire rule and a one-line doc (required, no default)."""
    return dataclasses.field(metadata={"wire": spec, "doc": doc})


@dataclass(frozen=True)
class _Layout:
    meta: tuple[tuple[str, Meta], ...]
    arrays: tuple[tuple[str, Array], ...]
    tensors: str | None
    rows: tuple[str, Rows] | None
    columns: tuple[tuple[str, Array], ...]
    """The arrays on the wire: the `Array` fields, or the columns of the `Rows` field."""


_CLASSES: dict[str, type] = {}
_LAYOUTS: dict[type, _Layout] = {}
_T = TypeVar("_T")


@dataclass_transform(frozen_default=True, field_specifiers=(rule,))
def message_kind(cls: type[_T]) -> type[_T]:
    """Make `cls` a frozen dataclass and register it as the message kind `cls.KIND`.

    Its fields, each declared with `rule`, are the whole table: adding a kind is one class.
    Their docs are appended to the class docstring.
    """
    made: Any = dataclass(frozen=True, eq=False)(cls)
    if made.KIND in _CLASSES:
        raise ValueError(f"message kind {made.KIND!r} is taken by {_CLASSES[made.KIND].__name__}")
    fields = dataclasses.fields(made)
    specs = [(f.name, f.metadata["wire"]) for f in fields]
    arrays = tuple((n, s) for n, s in specs if isinstance(s, Array))
    rows = next(((n, s) for n, s in specs if isinstance(s, Rows)), None)
    _LAYOUTS[made] = _Layout(
        meta=tuple((n, s) for n, s in specs if isinstance(s, Meta)),
        arrays=arrays,
        tensors=next((n for n, s in specs if isinstance(s, Tensors)), None),
        rows=rows,
        columns=tuple(rows[1].columns.items()) if rows is not None else arrays,
    )
    _CLASSES[made.KIND] = made
    docs = "".join(f"\n        {f.name}: {f.metadata['doc']}" for f in fields)
    made.__doc__ = f"{made.__doc__ or ''}\n\n    Attributes:{docs}\n"
    return made


_F32, _I64, _BOOL = np.dtype(np.float32), np.dtype(np.int64), np.dtype(np.bool_)
_OBS = (_F32, np.dtype(np.uint8))
_FLAG = Array((_BOOL,), tail=(1,))
_INDEX = Array((_I64,), nonneg=True)

TRANSITION_COLUMNS: dict[str, Array] = {
    "observation": Array(_OBS, obs=True),
    "action": _INDEX,
    "next.observation": Array(_OBS, obs=True),
    "next.reward": Array((_F32,), tail=(1,)),
    "next.done": _FLAG,
    "next.terminated": _FLAG,
    "next.truncated": _FLAG,
    "weights_version": Array((_I64,), nonneg=True),
}
"""The one transition layout, actor -> replay -> loss (TorchRL's, flattened keys): observations
`[N, *obs_shape]` float32 or uint8, `action` `[N]` int64 >= 0, `next.reward` `[N, 1]` float32,
`next.done` / `next.terminated` / `next.truncated` `[N, 1]` bool (done = terminated or
truncated; only terminated stops the bootstrap), `weights_version` `[N]` int64, the version
that chose each action."""


SAMPLE_COLUMNS: dict[str, Array] = {
    **TRANSITION_COLUMNS,
    "priority_weight": Array((_F32,), nonneg=True),
    "index": _INDEX,
}
"""A sampled batch: the transition layout plus `priority_weight` `[B]` float32 importance
weights (1 if uniform) and `index` `[B]` int64 replay indices (TorchRL's sampled-batch keys)."""


# --- messages -------------------------------------------------------------------------------------


@message_kind
class TransitionBatch:
    """A batch of N transitions from one actor (key `transitions/<actor>`)."""

    KIND: ClassVar[str] = "transitions"

    actor_id: str = rule(TEXT, "the actor that produced the batch")
    incarnation: str = rule(TEXT, "new at each actor (re)start, so replay tells one from losses")
    seq: int = rule(COUNT, "per-incarnation sequence number 0, 1, ...; gaps mean lost batches")
    weights_version: int = rule(COUNT, "oldest weights version the actor acted with")
    env_id: str = rule(TEXT, "gymnasium id of the environment")
    data: TensorDict | dict[str, np.ndarray] = rule(
        Rows(TRANSITION_COLUMNS), "`[N]` in `TRANSITION_COLUMNS` layout (or its flat columns)"
    )

    def __len__(self) -> int:
        if isinstance(self.data, dict):
            return int(next(iter(self.data.values())).shape[0])
        return int(self.data.batch_size[0])


@message_kind
class SampleRequest:
    """The learner asks replay for a batch (query payload on `replay/sample`)."""

    KIND: ClassVar[str] = "sample_request"

    request_id: int = rule(COUNT, "chosen by the learner, echoed in the reply")
    batch_size: int = rule(Meta(int, low=1), "transitions per batch, >= 1")
    batches: int = rule(
        Meta(int, low=1),
        "batches wanted; replay sends 1 to this many in one reply, as its rate "
        "limiter allows, so the per-message cost is shared",
    )


@message_kind
class SampleReply:
    """Sampled batches from replay, `k x batch_size` rows (k <= the request's `batches`): what
    the loss reads, and the indices priorities go to."""

    KIND: ClassVar[str] = "sample_reply"

    request_id: int = rule(COUNT, "the `SampleRequest.request_id` answered")
    data: TensorDict = rule(Rows(SAMPLE_COLUMNS), "`[B]` in `SAMPLE_COLUMNS` layout")

    def __len__(self) -> int:
        return int(self.data.batch_size[0])


@message_kind
class NotReady:
    """Replay's answer when it cannot sample yet (too few transitions, rate limiter)."""

    KIND: ClassVar[str] = "not_ready"

    request_id: int = rule(COUNT, "the `SampleRequest.request_id` answered")
    reason: str = rule(TEXT, 'a short sentence, e.g. "replay holds 120 < min_size 1000"')


@message_kind
class InsertAck:
    """Replay's acknowledgement to one actor (key `replay/acks/<actor>`): flow control.

    Every batch of the incarnation up to `seq` is in replay, so it may leave the actor's outbox.
    """

    KIND: ClassVar[str] = "insert_ack"

    actor_id: str = rule(TEXT, "the actor it answers")
    incarnation: str = rule(TEXT, "the actor incarnation the sequence number belongs to")
    seq: int = rule(Meta(int, -1), "highest seq inserted (or a dropped duplicate); -1: none yet")
    pending: int = rule(COUNT, "that actor's messages replay holds back for the rate limiter")


@message_kind
class PriorityUpdate:
    """New priorities for sampled replay indices (key `replay/priorities`)."""

    KIND: ClassVar[str] = "priorities"

    index: np.ndarray = rule(_INDEX, "`[N]` int64 replay indices, >= 0")
    priority: np.ndarray = rule(Array((_F32,), nonneg=True), "`[N]` float32, finite and >= 0")

    def __len__(self) -> int:
        return int(self.index.shape[0])


@message_kind
class Weights:
    """The learner's network weights (key `weights`)."""

    KIND: ClassVar[str] = "weights"

    version: int = rule(COUNT, "monotonically increasing weights version, >= 0")
    learner_step: int = rule(COUNT, "learner update count when the weights were taken, >= 0")
    state_dict: dict[str, torch.Tensor] | dict[str, np.ndarray] = rule(
        Tensors(), "`module.state_dict()`; decoded on CPU"
    )


@message_kind
class Stats:
    """A service's stats or metrics snapshot (keys `stats/<role>/<id>`, `metrics/eval`)."""

    KIND: ClassVar[str] = "stats"

    role: str = rule(TEXT, 'the service role ("actor", "replay", "learner", "evaluator", ...)')
    service_id: str = rule(TEXT, "the service's id within its role")
    time_ns: int = rule(COUNT, "wall-clock time of the snapshot, ns since the Unix epoch")
    values: dict[str, Any] = rule(JSON, "a JSON object (see `JSON`)")


@message_kind
class EvalFrame:
    """One picture of an evaluation's episode (key `metrics/frame`): a PNG for the dashboard."""

    KIND: ClassVar[str] = "eval_frame"

    version: int = rule(COUNT, "the weights version evaluated")
    env_steps: int = rule(COUNT, "the run's env step at the evaluation")
    time_ns: int = rule(COUNT, "wall-clock time of the evaluation, ns since the Unix epoch")
    caption: str = rule(TEXT, "what the picture shows (set, episode, outcome)")
    png: np.ndarray = rule(Array((np.dtype(np.uint8),)), "`[N]` uint8: the PNG file's bytes")


Message = (
    (
        TransitionBatch
        | SampleReply
        | PriorityUpdate
        | SampleRequest
        | NotReady
        | InsertAck
        | Weights
    )
    | Stats
    | EvalFrame
)
"""Any message this module encodes."""

M = TypeVar("M", bound=Message)


def _row_arrays(td: Any) -> dict[str, np.ndarray]:
    """The numpy views of a TensorDict's flattened columns (shared memory, CPU), or the flat
    columns a torch-free actor gave as they are."""
    if isinstance(td, dict) and all(isinstance(v, np.ndarray) for v in td.values()):
        return td
    from tensordict import TensorDictBase

    if not isinstance(td, TensorDictBase):
        raise WireError(Problem.DTYPE, f"batch is a {type(td).__name__}, not a TensorDict")
    return {key: value.detach().cpu().numpy() for key, value in td.flatten_keys(".").items()}


# --- the codec ------------------------------------------------------------------------------------


def encode(msg: Message, run: str) -> bytes:
    """Encode a message for run `run` (non-empty), validated exactly as `decode` will.

    Raises:
        WireError: the message would not pass `decode` (wrong dtype, shape, NaN, ...).
    """
    TEXT.check("run", run)
    layout = _LAYOUTS.get(type(msg))
    if layout is None:
        raise WireError(Problem.KIND, f"{type(msg).__name__} is not a wire message")
    for name, spec in layout.meta:
        spec.check(name, getattr(msg, name))
    meta = {"schema": str(SCHEMA_VERSION), "kind": msg.KIND, "run": run}
    meta |= {name: spec.dump(getattr(msg, name)) for name, spec in layout.meta}
    if layout.tensors is not None:
        from safetensors.torch import save as save_torch

        state_dict = getattr(msg, layout.tensors)
        _check_tensors(state_dict)
        return save_torch(_unshared(state_dict), metadata=meta)
    if layout.rows is not None:
        arrays = _row_arrays(getattr(msg, layout.rows[0]))
        _check_names(arrays, layout.columns)
    else:
        arrays = {name: getattr(msg, name) for name, _ in layout.columns}
    if arrays:
        _check_arrays(arrays, layout.columns, None, None)
    return _save_numpy({k: np.ascontiguousarray(v) for k, v in arrays.items()}, metadata=meta)


def _unshared(state_dict: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """CPU, contiguous tensors; tied ones are copied, since safetensors refuses shared memory."""
    tensors: dict[str, torch.Tensor] = {}
    seen: set[int] = set()
    for name, value in state_dict.items():
        tensor = value.detach().cpu().contiguous()
        if tensor.untyped_storage().data_ptr() in seen:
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
    obs_dtype: np.dtype | None = ...,
    numpy_tensors: bool = ...,
) -> M: ...
@overload
def decode(
    data: bytes | bytearray,
    expected: tuple[type[Any], ...],
    run: str,
    *,
    max_bytes: int = ...,
    obs_shape: tuple[int, ...] | None = ...,
    obs_dtype: np.dtype | None = ...,
    numpy_tensors: bool = ...,
) -> Message: ...
def decode(
    data: bytes | bytearray,
    expected: type[Any] | tuple[type[Any], ...],
    run: str,
    *,
    max_bytes: int = DEFAULT_MAX_BYTES,
    obs_shape: tuple[int, ...] | None = None,
    obs_dtype: np.dtype | None = None,
    numpy_tensors: bool = False,
) -> Message:
    """Decode and validate a message of (one of) the class(es) `expected` for run `run`.

    This is the one place a batch is checked: what it returns is trusted downstream.

    Args:
        expected: a message class, or a tuple of them (`(SampleReply, NotReady)`).
        max_bytes: payloads longer than this are rejected before parsing.
        obs_shape: if given, the observations' shape `obs.shape[1:]` must equal it.
        obs_dtype: if given, the observations' dtype must equal it.
        numpy_tensors: a `Tensors` field (weights) comes back as numpy arrays, without
            importing torch; tensors numpy cannot hold (bfloat16) are rejected as malformed.

    Raises:
        WireError: with `kind` saying what was wrong; nothing else is raised for any bytes.
    """
    header, meta = _read_header(data, max_bytes)
    if meta["run"] != run:
        raise WireError(Problem.RUN, f"message is for run {meta['run']!r}, expected {run!r}")
    cls = _CLASSES[meta["kind"]]
    classes = expected if isinstance(expected, tuple) else (expected,)
    if cls not in classes:
        wanted = " or ".join(repr(c.KIND) for c in classes)
        raise WireError(Problem.KIND, f"message kind is {meta['kind']!r}, expected {wanted}")
    layout = _LAYOUTS[cls]
    fields: dict[str, Any] = {}
    for name, spec in layout.meta:
        if name not in meta:
            raise WireError(Problem.METADATA, f"metadata field {name!r} is missing")
        fields[name] = spec.load(name, meta[name])
        spec.check(name, fields[name])
    if layout.tensors is None:
        _check_names(header, layout.columns)
        _check_header_dtypes(header)
    try:  # the loader checks what it reads: header size, offsets, lengths, dtypes
        if layout.tensors is None:
            arrays = _load_numpy(bytes(data))
        elif numpy_tensors:
            fields[layout.tensors] = _load_numpy(bytes(data))
        else:
            from safetensors.torch import load as load_torch

            fields[layout.tensors] = load_torch(bytes(data))
    except Exception as exc:
        raise WireError(Problem.MALFORMED, f"safetensors could not load the arrays: {exc}") from exc
    if layout.tensors is not None and numpy_tensors:
        _check_numpy_tensors(fields[layout.tensors])
    elif layout.tensors is not None:
        _check_tensors(fields[layout.tensors])
    elif layout.rows is not None:
        _check_arrays(arrays, layout.columns, obs_shape, obs_dtype)
        fields[layout.rows[0]] = rows_of(arrays)
    else:
        if arrays:
            _check_arrays(arrays, layout.columns, obs_shape, obs_dtype)
        fields |= arrays
    return cls(**fields)


def _read_header(data: bytes | bytearray, max_bytes: int) -> tuple[dict[str, Any], dict[str, str]]:
    """The header's array entries and its metadata (with a known schema, kind, and a run)."""
    if not isinstance(data, bytes | bytearray):
        raise WireError(Problem.MALFORMED, f"payload is {type(data).__name__}, expected bytes")
    if len(data) > max_bytes:
        raise WireError(Problem.OVERSIZED, f"payload is {len(data)} bytes > max_bytes {max_bytes}")
    size = int.from_bytes(data[:8], "little")
    try:  # a header cut short fails here; the loader checks the rest of the layout
        header = json.loads(bytes(data[8 : 8 + size]))
    except (ValueError, RecursionError) as exc:
        raise WireError(Problem.MALFORMED, f"header is not JSON: {exc}") from exc
    if not isinstance(header, dict):
        raise WireError(Problem.MALFORMED, "header is not a JSON object")
    meta = header.pop("__metadata__", None)
    if not isinstance(meta, dict) or not all(isinstance(v, str) for v in meta.values()):
        raise WireError(Problem.METADATA, "no string metadata in the safetensors header")
    for field in ("schema", "kind", "run"):
        if field not in meta:
            raise WireError(Problem.METADATA, f"metadata field {field!r} is missing")
    if meta["schema"] != str(SCHEMA_VERSION):
        raise WireError(Problem.SCHEMA, f"schema {meta['schema']!r}, this reads {SCHEMA_VERSION}")
    if meta["kind"] not in _CLASSES:
        raise WireError(Problem.KIND, f"unknown message kind {meta['kind']!r}")
    return header, meta


def _check_names(present: Mapping[str, Any], specs: tuple[tuple[str, Array], ...]) -> None:
    """`present` holds exactly the kind's arrays (the header's entries, or a batch's columns)."""
    names = [name for name, _ in specs]
    missing = [name for name in names if name not in present]
    if missing:
        raise WireError(Problem.MISSING, f"arrays {missing} are missing")
    extra = sorted(set(present) - set(names))
    if extra:
        raise WireError(Problem.UNEXPECTED, f"arrays {extra} are not part of this message kind")


def _check_header_dtypes(header: dict[str, Any]) -> None:
    """Every array of the header is in a dtype numpy can hold."""
    odd = sorted(k for k, v in header.items() if isinstance(v, dict) and v.get("dtype") not in _NP)
    if odd:
        raise WireError(Problem.DTYPE, f"arrays {odd} have a dtype numpy cannot hold")


# --- validation, the same on both sides of the wire -----------------------------------------------


def _check_arrays(
    arrays: Mapping[str, Any],
    specs: tuple[tuple[str, Array], ...],
    obs_shape: tuple[int, ...] | None,
    obs_dtype: np.dtype | None,
) -> None:
    """Dtypes and shapes, one batch size N >= 1, observations alike, floats finite, ranges."""
    for name, spec in specs:
        arr = arrays[name]
        if not isinstance(arr, np.ndarray) or arr.dtype not in spec.dtypes:
            got = arr.dtype if isinstance(arr, np.ndarray) else type(arr).__name__
            wanted = " or ".join(str(d) for d in spec.dtypes)
            raise WireError(Problem.DTYPE, f"{name} is {got}, expected a {wanted} array")
        if arr.ndim < 2 if spec.obs else arr.shape[1:] != spec.tail:
            rank = "[N, ...]" if spec.obs else f"[N{''.join(f', {d}' for d in spec.tail)}]"
            raise WireError(Problem.SHAPE, f"{name} must be {rank} (got shape {arr.shape})")
    first, n = specs[0][0], arrays[specs[0][0]].shape[0]
    for name, _ in specs:
        if arrays[name].shape[0] != n:
            got = arrays[name].shape[0]
            raise WireError(Problem.SHAPE, f"{name} has batch size {got}, {first} has {n}")
    if n == 0:
        raise WireError(Problem.SHAPE, "empty batch (N = 0)")
    observations = [(name, arrays[name]) for name, spec in specs if spec.obs]
    for name, arr in observations:  # alike, and as the reader expects
        ref = observations[0][1]
        shape = ref.shape[1:] if obs_shape is None else tuple(obs_shape)
        dtype = ref.dtype if obs_dtype is None else obs_dtype
        if arr.shape[1:] != shape or arr.dtype != dtype:
            wanted = f"{shape} {dtype} (as {observations[0][0]}, obs_shape {obs_shape})"
            raise WireError(Problem.SHAPE, f"{name} is {arr.shape[1:]} {arr.dtype}, not {wanted}")
    for name, spec in specs:
        if arrays[name].dtype.kind == "f" and not np.isfinite(arrays[name]).all():
            raise WireError(Problem.NONFINITE, f"{name} holds NaN or inf")
        if spec.nonneg and (arrays[name] < 0).any():
            raise WireError(Problem.VALUE, f"{name} has negative entries")


def _check_tensors(state_dict: Any) -> None:
    """A non-empty `str -> torch.Tensor` dict whose float tensors are finite."""
    import torch

    if not isinstance(state_dict, dict) or not state_dict:
        raise WireError(Problem.MISSING, "state_dict is empty")
    numpy_floats = (torch.float16, torch.float32, torch.float64)
    for name, tensor in state_dict.items():
        TEXT.check("state_dict key", name)
        if not isinstance(tensor, torch.Tensor):
            raise WireError(Problem.DTYPE, f"state_dict[{name!r}] is a {type(tensor).__name__}")
        tensor = tensor.detach()
        if tensor.device.type == "cpu" and tensor.dtype in numpy_floats:
            finite = bool(np.isfinite(tensor.numpy()).all())  # ~20x faster than torch.isfinite
        else:
            finite = not tensor.is_floating_point() or bool(torch.isfinite(tensor).all())
        if not finite:
            raise WireError(Problem.NONFINITE, f"state_dict[{name!r}] holds NaN or inf")


def _check_numpy_tensors(state_dict: dict[str, np.ndarray]) -> None:
    """The numpy twin of `_check_tensors`, for a decoded `Tensors` field."""
    if not state_dict:
        raise WireError(Problem.MISSING, "state_dict is empty")
    for name, array in state_dict.items():
        TEXT.check("state_dict key", name)
        if array.dtype.kind == "f" and not np.isfinite(array).all():
            raise WireError(Problem.NONFINITE, f"state_dict[{name!r}] holds NaN or inf")


def _check_json_object(where: str, value: Any, depth: int) -> None:
    if not isinstance(value, dict):
        raise WireError(Problem.VALUE, f"{where} is a {type(value).__name__}, not a JSON object")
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
                Problem.VALUE, f"{where}.{key} is a {type(item).__name__}, not a scalar"
            )
