"""Bad input, third pass (issue 31): whatever one reply holds, it can cost the server that reply, never the round.

Replies are real Flower ``FitRes`` objects whose parameter bytes are crafted ``.npy`` (Flower's ndarray encoding),
so a header may declare any dtype and shape over any payload.
"""

from __future__ import annotations

import logging
import struct

import numpy as np
import pytest
from flwr.common import (
    Code,
    FitRes,
    GetPropertiesRes,
    Parameters,
    Status,
    ndarray_to_bytes,
    parameters_to_ndarrays,
)
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from common.algorithm.learner import initial_vectors
from common.algorithm.packing import parameter_count
from common.algorithm.report import METRIC_FIELDS, is_usable_name, wire_key
from common.runs.server import FederatedServer
from fedora_server.strategy import FedoraStrategy
from tests.strategy_rounds import SPEC, NamedProxy, logged_messages, make_strategy, reply

LENGTHS = (parameter_count(SPEC.actor()), parameter_count(SPEC.critic()))
VECTORS = initial_vectors(SPEC, 1)


def npy_bytes(header: str, payload: bytes, version: tuple[int, int] = (1, 0)) -> bytes:
    """An ``.npy`` file with any header text, written the way numpy.lib.format lays one out."""
    length_format = "<H" if version == (1, 0) else "<I"
    text = header.encode()  # numpy writes latin-1 (utf-8 in 3.0): any bytes are fair here
    padding = -(6 + 2 + struct.calcsize(length_format) + len(text) + 1) % 64
    text += b" " * padding + b"\n"
    return b"\x93NUMPY" + bytes(version) + struct.pack(length_format, len(text)) + text + payload


def npy_header(descr, shape, fortran_order: bool = False) -> str:
    return repr({"descr": descr, "fortran_order": fortran_order, "shape": shape})


def with_tensors(sent: tuple[NamedProxy, FitRes], tensors: list[bytes]) -> tuple[NamedProxy, FitRes]:
    proxy, fit_res = sent
    fit_res.parameters = Parameters(tensors=tensors, tensor_type="numpy.ndarray")
    return proxy, fit_res


def test_a_header_declaring_a_terabyte_drops_that_reply_not_the_round(tmp_path, caplog):
    """Before: np.load allocated what the header declared, and MemoryError (3.64 TiB) escaped aggregate_fit."""
    strategy = make_strategy(tmp_path)
    actor, critic = initial_vectors(SPEC, 1)
    terabyte = npy_bytes(npy_header("<f4", (10**12,)), b"\0" * 16)
    liar = with_tensors(reply("liar", actor, critic, 5.0), [terabyte, ndarray_to_bytes(critic)])
    with caplog.at_level(logging.WARNING):
        parameters, _ = strategy.aggregate_fit(1, [reply("honest", actor, critic, 1.0), liar], [])
    np.testing.assert_array_equal(parameters_to_ndarrays(parameters)[0], actor)
    row = strategy.server.recorder.rows[-1]
    assert row["clients_used"] == 1 and row["dropped_clients"] == "liar"
    assert "dropping the reply of liar" in caplog.text and "shape (1000000000000,)" in caplog.text


# --- client names: bounded where they enter, escaped where they are logged ----------------------------------

BAD_NAMES = ["x" * 5_000_000, "evil\nround  9/9 | forged line", "a,b", "../up", "node-7", "caf\u00e9", "x" * 65]


def test_an_unusable_client_name_is_replaced_by_the_node_id_and_never_splits_a_log_line(tmp_path):
    """Before: a 5 MB name became a metrics.csv column and a name with a newline split the server's log line."""
    strategy = make_strategy(tmp_path)
    actor, critic = VECTORS
    sent = [reply("honest", actor, critic, 1.0)]
    for index, name in enumerate(BAD_NAMES):
        sent.append(reply(name, actor, critic, 1.0))
        sent[-1][0].cid = f"n{index}"
    with logged_messages() as messages:
        strategy.aggregate_fit(1, sent, [RuntimeError("client said:\nforged line")])
    row = strategy.server.recorder.rows[-1]
    assert row["clients_used"] == len(sent)
    assert {key.split("/", 1)[1] for key in row if key.startswith("actor_weight/")} == {
        "honest",
        *(f"node-n{index}" for index in range(len(BAD_NAMES))),
    }
    assert max(len(line) for line in (tmp_path / "metrics.csv").read_text().splitlines()) < 10_000
    assert all("\n" not in message and len(message) < 1000 for message in messages), messages
    assert sum("claims the client name" in message for message in messages) == len(BAD_NAMES)


class PropertiesProxy(NamedProxy):
    def __init__(self, cid: str, name: str) -> None:
        super().__init__(cid)
        self.name = name

    def get_properties(self, *args, **kwargs) -> GetPropertiesRes:
        return GetPropertiesRes(Status(Code.OK, ""), {"client-name": self.name})


def test_an_unusable_name_a_node_answers_when_asked_is_replaced_too(tmp_path):
    strategy = make_strategy(tmp_path)
    strategy.learn_names([PropertiesProxy("n1", "a\nb"), PropertiesProxy("n2", "client-002")], 1)
    actor, critic = VECTORS
    sent = [reply("client-001", actor, critic, 1.0), reply("client-002", actor, critic, 1.0)]
    sent[0][0].cid, sent[1][0].cid = "n1", "n2"
    strategy.aggregate_fit(1, sent, [])
    row = strategy.server.recorder.rows[-1]
    assert {key.split("/", 1)[1] for key in row if key.startswith("actor_weight/")} == {"node-n1", "client-002"}


# --- the property: random headers, shapes, dtypes, payloads and metrics --------------------------------------

DESCRS = [
    "<f4",
    ">f4",
    "<f8",
    "<f2",
    "|u1",
    "<i4",
    "<i8",
    "|b1",
    "<c8",
    "<U4",
    "|S3",
    "|V8",
    "|O",
    "<M8[s]",
    [("a", "<f4"), ("b", "<i8")],
]
scalars = st.one_of(
    st.floats(),
    st.integers(min_value=-(10**400), max_value=10**400),
    st.booleans(),
    st.text(max_size=12),
    st.binary(max_size=8),
)
names = st.one_of(
    st.sampled_from(["a", "b", "honest", "node-honest", "x" * 65, "a\nb", "a,b", "../up"]), st.text(max_size=80)
)
METRIC_KEYS = [wire_key(name) for name in METRIC_FIELDS] + ["actor-fingerprint", "critic-fingerprint", "other"]


@st.composite
def vector_bytes(draw, length: int) -> bytes:
    """One parameter tensor: a well-formed vector (maybe with NaN/Inf), a crafted header, or any bytes."""
    kind = draw(st.sampled_from(["vector", "header", "bytes"]))
    if kind == "vector":
        values = np.random.default_rng(draw(st.integers(0, 2**32))).uniform(-1, 1, length).astype(np.float32)
        values *= draw(st.sampled_from([1.0, 1e30, 3.4e38]))
        values[draw(st.integers(0, length - 1))] = draw(st.sampled_from([0.0, np.nan, np.inf, -np.inf]))
        return ndarray_to_bytes(values)
    if kind == "bytes":
        return draw(st.binary(max_size=200))
    shape = draw(
        st.one_of(
            st.just((length,)),
            st.tuples(st.integers(-5, 10**13)),
            st.lists(st.integers(0, 10**6), max_size=4).map(tuple),
        )
    )
    payload = draw(st.one_of(st.binary(max_size=64), st.just(b"\0" * 4 * length)))
    version = draw(st.sampled_from([(1, 0), (2, 0), (3, 0)]))
    header = draw(
        st.one_of(st.builds(npy_header, st.sampled_from(DESCRS), st.just(shape), st.booleans()), st.text(max_size=40))
    )
    return npy_bytes(header, payload, version)


@st.composite
def hostile_reply(draw, index: int) -> tuple[NamedProxy, FitRes]:
    actor, critic = VECTORS
    proxy, fit_res = reply(
        draw(names), actor, critic, draw(st.floats(-1e300, 1e300)), size=draw(st.integers(-10, 10**400))
    )
    proxy.cid = f"node{index}"
    tensors = [draw(vector_bytes(length)) for length in LENGTHS]
    fit_res.parameters = Parameters(
        tensors=draw(st.sampled_from([tensors, tensors[:1], [*tensors, b""]])), tensor_type="numpy.ndarray"
    )
    fit_res.metrics.update(draw(st.dictionaries(st.sampled_from(METRIC_KEYS), scalars, max_size=3)))
    for key in draw(st.sets(st.sampled_from(METRIC_KEYS + ["client-name"]), max_size=2)):
        fit_res.metrics.pop(key, None)
    return proxy, fit_res


@pytest.fixture(scope="module")
def server(tmp_path_factory) -> FederatedServer:
    """One server for every example (building one costs more than a round): no example reaches the last round
    or an evaluation."""
    return make_strategy(tmp_path_factory.mktemp("run"), rounds=10**5, eval_every=10**5).server


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_any_replies_complete_the_round_and_the_weights_of_the_accepted_sum_to_one(server, data):
    count = data.draw(st.integers(1, 4))
    hostile = [data.draw(hostile_reply(index)) for index in range(count)]
    actor, critic = VECTORS
    strategy = FedoraStrategy(server)  # a fresh name registry each example
    strategy.connected = {"honest", *(proxy.cid for proxy, _ in hostile)}
    with logged_messages() as messages:
        parameters, _ = strategy.aggregate_fit(1, [reply("honest", actor, critic, 1.0), *hostile], [])
    assert all("\n" not in message and len(message) < 1000 for message in messages), messages
    assert parameters is not None
    new_actor, new_critic = parameters_to_ndarrays(parameters)
    assert new_actor.shape == (LENGTHS[0],) and new_critic.shape == (LENGTHS[1],)
    assert np.all(np.isfinite(new_actor)) and np.all(np.isfinite(new_critic))
    row = strategy.server.recorder.rows[-1]
    assert row["clients_used"] + row["clients_dropped"] == count + 1
    assert "actor_weight/honest" in row  # the honest reply, first in, keeps its name and its place
    recorded = {key.split("/", 1)[1] for key in row if "/" in key} | set(row["dropped_clients"].split())
    assert all(is_usable_name(name) or name.startswith("node-") for name in recorded), recorded
    for kind in ("actor_weight", "critic_weight"):
        weights = [value for key, value in row.items() if key.startswith(f"{kind}/")]
        assert len(weights) == row["clients_used"] and abs(sum(weights) - 1.0) < 1e-9
