"""Tests for services/plumbing/wire.py: round trips of every message kind, and rejection of bad
bytes.

Rejections are tested on bytes crafted with safetensors directly (a foreign or buggy writer),
because `encode` itself refuses to produce them.
"""

from __future__ import annotations

import dataclasses
import json
import logging
from typing import ClassVar

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from safetensors.numpy import save as save_numpy
from safetensors.torch import save as save_torch
from tensordict import TensorDict

from services.plumbing import wire
from services.plumbing.wire import (
    EvalFrame,
    InsertAck,
    NotReady,
    PriorityUpdate,
    Problem,
    RejectCounter,
    SampleReply,
    SampleRequest,
    Stats,
    TransitionBatch,
    Weights,
    WireError,
)

RUN = "test-run"


def rows(n: int = 5, obs_shape: tuple[int, ...] = (4,), uint8: bool = False, seed: int = 0):
    """A TensorDict [n] in the transition layout (`wire.TRANSITION_COLUMNS`)."""
    rng = np.random.default_rng(seed)
    if uint8:
        obs = rng.integers(0, 256, size=(n, *obs_shape), dtype=np.uint8)
        next_obs = rng.integers(0, 256, size=(n, *obs_shape), dtype=np.uint8)
    else:
        obs = rng.standard_normal((n, *obs_shape)).astype(np.float32)
        next_obs = rng.standard_normal((n, *obs_shape)).astype(np.float32)
    terminated = torch.from_numpy(rng.random((n, 1)) < 0.3)
    truncated = torch.from_numpy(rng.random((n, 1)) < 0.2)
    return TensorDict(
        {
            "observation": torch.from_numpy(obs),
            "action": torch.from_numpy(rng.integers(0, 2, size=n).astype(np.int64)),
            "next": {
                "observation": torch.from_numpy(next_obs),
                "reward": torch.from_numpy(rng.standard_normal((n, 1)).astype(np.float32)),
                "done": terminated | truncated,
                "terminated": terminated,
                "truncated": truncated,
            },
            "weights_version": torch.full((n,), 3, dtype=torch.int64),
        },
        batch_size=[n],
    )


def transitions(n: int = 5, obs_shape: tuple[int, ...] = (4,), uint8: bool = False, seed: int = 0):
    return TransitionBatch(
        actor_id="actor-1",
        incarnation="a1b2c3",
        seq=17,
        weights_version=3,
        env_id="adfq/StochasticCartPole-v0",
        data=rows(n, obs_shape, uint8, seed),
    )


def sample_reply(n: int = 6, seed: int = 1) -> SampleReply:
    rng = np.random.default_rng(seed)
    data = rows(n, seed=seed)
    data["priority_weight"] = torch.from_numpy(rng.random(n).astype(np.float32))
    data["index"] = torch.from_numpy(rng.integers(0, 1000, size=n).astype(np.int64))
    return SampleReply(request_id=9, data=data)


def weights() -> Weights:
    torch.manual_seed(0)
    net = torch.nn.Sequential(torch.nn.Linear(4, 8), torch.nn.ReLU(), torch.nn.Linear(8, 2))
    state = dict(net.state_dict())
    state["half"] = torch.randn(3, dtype=torch.bfloat16)
    state["steps"] = torch.tensor(12, dtype=torch.int64)
    return Weights(version=4, learner_step=400, state_dict=state)


def all_messages() -> list[wire.Message]:
    return [
        transitions(),
        transitions(3, obs_shape=(3, 8, 8), uint8=True),
        SampleRequest(request_id=2, batch_size=32, batches=4),
        sample_reply(),
        NotReady(request_id=3, reason="replay holds 10 < min_size 100"),
        InsertAck(actor_id="1", incarnation="77", seq=-1, pending=0),
        InsertAck(actor_id="0", incarnation="12", seq=41, pending=3),
        PriorityUpdate(
            index=np.array([1, 5, 7], dtype=np.int64),
            priority=np.array([0.0, 1.5, 3.25], dtype=np.float32),
        ),
        weights(),
        Stats(
            role="actor",
            service_id="0",
            time_ns=1_700_000_000_000_000_000,
            values={
                "steps_per_s": 812.5,
                "episodes": 3,
                "env": "cartpole",
                "ok": True,
                "gaps": {"actor-0": 2},
                "last_eval": None,
            },
        ),
        frame(),
    ]


def frame(png: np.ndarray | None = None) -> EvalFrame:
    """An evaluation picture; its bytes are a PNG's signature and a little more."""
    data = np.frombuffer(b"\x89PNG\r\n\x1a\n" + bytes(range(40)), np.uint8) if png is None else png
    return EvalFrame(
        version=3, env_steps=2000, time_ns=1_700_000_000_000_000_000, caption="nav", png=data
    )


def assert_same(a: wire.Message, b: wire.Message) -> None:
    assert type(a) is type(b)
    for field in dataclasses.fields(a):
        x, y = getattr(a, field.name), getattr(b, field.name)
        if isinstance(x, np.ndarray):
            assert x.dtype == y.dtype and x.shape == y.shape, field.name
            assert x.tobytes() == y.tobytes(), field.name
        elif isinstance(x, TensorDict):
            assert x.batch_size == y.batch_size
            flat_x, flat_y = x.flatten_keys("."), y.flatten_keys(".")
            assert set(flat_x.keys()) == set(flat_y.keys())
            for k in flat_x.keys():
                assert flat_x[k].dtype == flat_y[k].dtype and torch.equal(flat_x[k], flat_y[k]), k
        elif field.name == "state_dict":
            assert x.keys() == y.keys()
            for k in x:
                assert x[k].dtype == y[k].dtype and torch.equal(x[k], y[k]), k
        else:
            assert x == y, field.name


def craft(kind: str, arrays: dict[str, np.ndarray], **meta: str) -> bytes:
    """Bytes from a writer that skips validation; metadata fields given override defaults."""
    base = {"schema": str(wire.SCHEMA_VERSION), "kind": kind, "run": RUN}
    if kind == "transitions":
        base |= {
            "actor_id": "a",
            "incarnation": "i",
            "seq": "0",
            "weights_version": "0",
            "env_id": "e",
        }
    return save_numpy(arrays, metadata={**base, **meta})


def transition_arrays(n: int = 4) -> dict[str, np.ndarray]:
    return {k: v.numpy() for k, v in rows(n).flatten_keys(".").items()}


def expect(problem: Problem, data: bytes, expected=TransitionBatch, **kwargs) -> WireError:
    with pytest.raises(WireError) as info:
        wire.decode(data, expected, RUN, **kwargs)
    assert info.value.kind is problem, str(info.value)
    return info.value


# --- round trips ----------------------------------------------------------------------------------


@pytest.mark.parametrize("msg", all_messages(), ids=lambda m: type(m).__name__)
def test_round_trip_is_bitwise(msg: wire.Message) -> None:
    data = wire.encode(msg, RUN)
    assert isinstance(data, bytes)
    back = wire.decode(data, type(msg), RUN)
    assert_same(msg, back)


def test_decode_accepts_a_tuple_of_kinds_and_checks_obs_shape() -> None:
    reply = wire.encode(NotReady(request_id=1, reason="warming up"), RUN)
    got = wire.decode(reply, (SampleReply, NotReady), RUN)
    assert isinstance(got, NotReady) and got.reason == "warming up"
    batch = wire.encode(transitions(obs_shape=(4,)), RUN)
    assert len(wire.decode(batch, TransitionBatch, RUN, obs_shape=(4,))) == 5
    expect(Problem.SHAPE, batch, obs_shape=(5,))


# --- rejections -----------------------------------------------------------------------------------


def test_truncated_and_random_bytes_are_malformed() -> None:
    data = wire.encode(transitions(), RUN)
    for cut in (0, 3, 8, 20, len(data) // 2, len(data) - 1):
        expect(Problem.MALFORMED, data[:cut])
    rng = np.random.default_rng(5)
    for size in (1, 16, 1000):
        expect(Problem.MALFORMED, rng.bytes(size))
    header = b'{"__metadata__": nope'
    expect(Problem.MALFORMED, len(header).to_bytes(8, "little") + header)


def test_oversized_is_rejected_before_parsing() -> None:
    data = wire.encode(transitions(), RUN)
    expect(Problem.OVERSIZED, data, max_bytes=len(data) - 1)
    assert len(wire.decode(data, TransitionBatch, RUN, max_bytes=len(data))) == 5


def test_wrong_run_schema_and_kind() -> None:
    data = wire.encode(transitions(), "other-run")
    err = expect(Problem.RUN, data)
    assert "other-run" in err.detail
    schema = str(wire.SCHEMA_VERSION + 1)
    expect(Problem.SCHEMA, craft("transitions", transition_arrays(), schema=schema))
    expect(Problem.KIND, wire.encode(transitions(), RUN), expected=Weights)
    expect(Problem.KIND, craft("telepathy", {}))


def test_shapes_must_agree() -> None:
    arrays = transition_arrays(4)
    arrays["next.reward"] = arrays["next.reward"][:3]
    expect(Problem.SHAPE, craft("transitions", arrays))
    arrays = transition_arrays(4)
    arrays["next.observation"] = np.zeros((4, 5), np.float32)
    expect(Problem.SHAPE, craft("transitions", arrays))
    arrays = transition_arrays(4)
    arrays["action"] = arrays["action"].reshape(2, 2)
    expect(Problem.SHAPE, craft("transitions", arrays))
    arrays = transition_arrays(4)
    arrays["next.reward"] = arrays["next.reward"].reshape(4)  # TorchRL's [N, 1], not [N]
    expect(Problem.SHAPE, craft("transitions", arrays))
    bad = transitions(4)
    bad.data["next", "terminated"] = torch.zeros(4, 2, dtype=torch.bool)
    with pytest.raises(WireError) as info:
        wire.encode(bad, RUN)
    assert info.value.kind is Problem.SHAPE


def test_dtypes_must_match() -> None:
    arrays = transition_arrays()
    arrays["action"] = arrays["action"].astype(np.float32)
    err = expect(Problem.DTYPE, craft("transitions", arrays))
    assert "action" in err.detail
    arrays = transition_arrays()
    arrays["observation"] = arrays["observation"].astype(np.float64)
    arrays["next.observation"] = arrays["next.observation"].astype(np.float64)
    expect(Problem.DTYPE, craft("transitions", arrays))
    bad = transitions()
    bad.data["next", "reward"] = bad.data["next", "reward"].double()
    with pytest.raises(WireError) as info:
        wire.encode(bad, RUN)
    assert info.value.kind is Problem.DTYPE
    with pytest.raises(WireError) as info:
        wire.encode(dataclasses.replace(transitions(), data=transitions().data.to_dict()), RUN)
    assert info.value.kind is Problem.DTYPE


def test_nan_and_inf_are_rejected() -> None:
    arrays = transition_arrays()
    arrays["next.reward"][1] = np.nan
    expect(Problem.NONFINITE, craft("transitions", arrays))
    arrays = transition_arrays()
    arrays["next.observation"][0, 2] = np.inf
    expect(Problem.NONFINITE, craft("transitions", arrays))
    stats = craft("stats", {}, role="learner", service_id="0", time_ns="1", values='{"loss": NaN}')
    expect(Problem.NONFINITE, stats, expected=Stats)
    for name in ("0.weight", "half"):  # float32 is checked with numpy, bfloat16 with torch
        w = weights()
        w.state_dict[name].view(-1)[0] = float("nan")
        with pytest.raises(WireError) as info:
            wire.encode(w, RUN)
        assert info.value.kind is Problem.NONFINITE and name in info.value.detail


def test_missing_unexpected_arrays_and_bad_metadata() -> None:
    arrays = transition_arrays()
    del arrays["next.truncated"]
    expect(Problem.MISSING, craft("transitions", arrays))
    bad = transitions()
    del bad.data["weights_version"]
    with pytest.raises(WireError) as info:
        wire.encode(bad, RUN)
    assert info.value.kind is Problem.MISSING
    arrays = transition_arrays()
    arrays["extra"] = np.zeros(4, np.float32)
    expect(Problem.UNEXPECTED, craft("transitions", arrays))
    expect(Problem.METADATA, craft("transitions", transition_arrays(), seq="seventeen"))
    expect(Problem.METADATA, save_numpy(transition_arrays()))
    bad_json = craft("stats", {}, role="r", service_id="0", time_ns="1", values="{not json")
    expect(Problem.METADATA, bad_json, expected=Stats)
    half = {"index": torch.zeros(2, dtype=torch.int64), "priority": torch.ones(2).bfloat16()}
    meta = {"schema": str(wire.SCHEMA_VERSION), "kind": "priorities", "run": RUN}
    expect(Problem.DTYPE, save_torch(half, metadata=meta), expected=PriorityUpdate)


def test_out_of_range_values() -> None:
    upd = craft(
        "priorities",
        {"index": np.array([0, 1], np.int64), "priority": np.array([1.0, -0.5], np.float32)},
    )
    expect(Problem.VALUE, upd, expected=PriorityUpdate)
    expect(Problem.VALUE, craft("transitions", transition_arrays(), seq="-1"))
    with pytest.raises(WireError):
        wire.encode(SampleRequest(request_id=0, batch_size=0, batches=1), RUN)
    with pytest.raises(WireError):
        wire.encode(transitions(), "")


def test_reject_counter_counts_every_reject_and_logs_each_kind_once(caplog) -> None:
    counter = RejectCounter(what="transitions")
    errors = []
    for data in (b"", b"12345678", wire.encode(transitions(), "other")) * 3:
        try:
            wire.decode(data, TransitionBatch, RUN)
        except WireError as err:
            errors.append(err)
    with caplog.at_level(logging.WARNING, logger="adfq.wire"):
        for err in errors:
            counter.reject(err, source="adfq/test-run/transitions/a")
    assert counter.counts == {"malformed": 6, "run": 3}
    assert counter.total == 9
    assert len(caplog.records) == 2
    assert {r.levelno for r in caplog.records} == {logging.WARNING}
    text = caplog.text
    assert "malformed" in text and "run" in text and "transitions/a" in text


# --- fuzz -----------------------------------------------------------------------------------------

VALID = [wire.encode(m, RUN) for m in all_messages()]
KINDS = tuple({type(m) for m in all_messages()})
FUZZ = settings(
    max_examples=300, deadline=None, database=None, suppress_health_check=[HealthCheck.too_slow]
)


def decode_or_wire_error(data: bytes) -> None:
    try:
        wire.decode(data, KINDS, RUN)
    except WireError as err:
        assert isinstance(err.kind, Problem)


@FUZZ
@given(st.binary(max_size=4096))
def test_fuzz_random_bytes_only_raise_wire_error(data: bytes) -> None:
    decode_or_wire_error(data)


@FUZZ
@given(st.binary(max_size=512), st.binary(max_size=256))
def test_fuzz_random_headers_only_raise_wire_error(header: bytes, body: bytes) -> None:
    decode_or_wire_error(len(header).to_bytes(8, "little") + header + body)


@FUZZ
@given(st.sampled_from(VALID), st.data())
def test_fuzz_every_truncation_is_rejected(data: bytes, draw: st.DataObject) -> None:
    cut = draw.draw(st.integers(0, len(data) - 1))
    with pytest.raises(WireError):
        wire.decode(data[:cut], KINDS, RUN)


@FUZZ
@given(st.sampled_from(VALID), st.data())
def test_fuzz_flipped_bytes_decode_or_raise_wire_error(data: bytes, draw: st.DataObject) -> None:
    pos = draw.draw(st.integers(0, len(data) - 1))
    value = draw.draw(st.integers(0, 255))
    decode_or_wire_error(data[:pos] + bytes([value]) + data[pos + 1 :])


def test_json_header_of_a_valid_message_names_kind_and_run() -> None:
    data = wire.encode(transitions(), RUN)
    n = int.from_bytes(data[:8], "little")
    meta = json.loads(data[8 : 8 + n])["__metadata__"]
    assert meta["kind"] == "transitions" and meta["run"] == RUN and meta["seq"] == "17"


def test_tied_weights_are_sent_as_copies() -> None:
    shared = torch.arange(6, dtype=torch.float32).reshape(2, 3)
    msg = Weights(version=1, learner_step=2, state_dict={"a": shared, "b": shared})
    back = wire.decode(wire.encode(msg, RUN), Weights, RUN)
    assert torch.equal(back.state_dict["a"], shared) and torch.equal(back.state_dict["b"], shared)


def test_batches_decode_straight_to_tensordicts_in_the_loss_layout() -> None:
    batch = transitions(6)
    data = wire.encode(batch, RUN)
    header = json.loads(data[8 : 8 + int.from_bytes(data[:8], "little")])
    assert set(header) - {"__metadata__"} == set(wire.TRANSITION_COLUMNS)
    back = wire.decode(data, TransitionBatch, RUN, obs_shape=(4,), obs_dtype=np.dtype("float32"))
    assert isinstance(back.data, TensorDict) and back.data.batch_size == (6,)
    assert back.data["next", "reward"].shape == (6, 1)
    assert torch.equal(back.data["next", "observation"], batch.data["next", "observation"])
    expect(Problem.SHAPE, data, obs_dtype=np.dtype("uint8"))
    reply = sample_reply()
    got = wire.decode(wire.encode(reply, RUN), SampleReply, RUN).data
    assert set(got.flatten_keys(".").keys()) == set(wire.SAMPLE_COLUMNS)
    assert torch.equal(got["index"], reply.data["index"])


def test_an_eval_frame_is_bytes_of_uint8_and_never_empty() -> None:
    meta = {"version": "1", "env_steps": "5", "time_ns": "9", "caption": "c"}
    floats = craft("eval_frame", {"png": np.zeros(4, np.float32)}, **meta)
    expect(Problem.DTYPE, floats, EvalFrame)
    assert wire.decode(craft("eval_frame", {"png": np.ones(4, np.uint8)}, **meta), EvalFrame, RUN)
    with pytest.raises(WireError) as info:
        wire.encode(frame(np.zeros(0, np.uint8)), RUN)
    assert info.value.kind is Problem.SHAPE
    with pytest.raises(WireError) as info:
        wire.encode(frame(np.zeros((2, 2), np.uint8)), RUN)
    assert info.value.kind is Problem.SHAPE


def test_insert_ack_rejects_a_sequence_below_minus_one():
    ok = wire.encode(InsertAck("0", "5", 3, 0), RUN)
    assert wire.decode(ok, InsertAck, RUN).seq == 3
    with pytest.raises(WireError) as err:
        wire.encode(InsertAck("0", "5", -2, 0), RUN)
    assert err.value.kind is Problem.VALUE
    fields = {"actor_id": "0", "incarnation": "5", "pending": "0"}
    expect(Problem.METADATA, craft("insert_ack", {}, seq="x", **fields), InsertAck)
    expect(Problem.VALUE, craft("insert_ack", {}, seq="-7", **fields), InsertAck)


# --- a new message kind is one class --------------------------------------------------------------


@wire.message_kind
class Probe:
    """A test-only kind: this class is all that wire.py learns of it."""

    KIND: ClassVar[str] = "test_probe"

    origin: str = wire.rule(wire.TEXT, "who sent it")
    count: int = wire.rule(wire.Meta(int, low=1), "at least one")
    frame: np.ndarray = wire.rule(wire.Array((np.dtype(np.uint8),), obs=True), "`[N, H, W]` uint8")
    score: np.ndarray = wire.rule(wire.Array((np.dtype(np.float32),), nonneg=True), "`[N]` >= 0")


def probe(n: int = 3) -> Probe:
    rng = np.random.default_rng(n)
    frame = rng.integers(0, 256, size=(n, 2, 5), dtype=np.uint8)
    return Probe(origin="test", count=n, frame=frame, score=rng.random(n).astype(np.float32))


def test_a_new_kind_is_one_class_round_tripped_and_checked_from_its_table() -> None:
    msg = probe()
    assert_same(msg, wire.decode(wire.encode(msg, RUN), Probe, RUN, obs_shape=(2, 5)))
    assert "score: `[N]` >= 0" in (Probe.__doc__ or "")
    arrays = {"frame": msg.frame, "score": msg.score}
    meta = {"origin": "test", "count": "3"}
    expect(Problem.SHAPE, wire.encode(msg, RUN), Probe, obs_shape=(5, 2))
    expect(Problem.VALUE, craft("test_probe", arrays, **{**meta, "count": "0"}), Probe)
    expect(Problem.METADATA, craft("test_probe", arrays, origin="test"), Probe)
    expect(Problem.MISSING, craft("test_probe", {"frame": msg.frame}, **meta), Probe)
    for name, value, problem in [
        ("score", np.array([1.0, -1.0, 0.0], np.float32), Problem.VALUE),
        ("score", np.array([1.0, np.nan, 0.0], np.float32), Problem.NONFINITE),
        ("score", np.ones(2, np.float32), Problem.SHAPE),
        ("frame", msg.frame.astype(np.float32), Problem.DTYPE),
    ]:
        expect(problem, craft("test_probe", {**arrays, name: value}, **meta), Probe)
        with pytest.raises(WireError) as info:
            wire.encode(dataclasses.replace(msg, **{name: value}), RUN)
        assert info.value.kind is problem and name in info.value.detail
    with pytest.raises(dataclasses.FrozenInstanceError):
        msg.count = 4  # type: ignore[misc]
    with pytest.raises(ValueError, match="taken by Weights"):
        wire.message_kind(type("Clash", (), {"KIND": "weights"}))


@FUZZ
@given(st.data())
def test_fuzz_a_new_kind_truncated_or_flipped_only_raises_wire_error(draw: st.DataObject) -> None:
    data = wire.encode(probe(draw.draw(st.integers(1, 4))), RUN)
    pos = draw.draw(st.integers(0, len(data) - 1))
    with pytest.raises(WireError):
        wire.decode(data[:pos], Probe, RUN)
    flipped = data[:pos] + bytes([draw.draw(st.integers(0, 255))]) + data[pos + 1 :]
    try:
        wire.decode(flipped, (Probe, *KINDS), RUN)
    except WireError as err:
        assert isinstance(err.kind, Problem)
