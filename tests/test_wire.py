"""What crosses the wire in one round: two parameter vectors and scalar metrics, never a dataset row."""

from __future__ import annotations

import numpy as np
from flwr.app import Context, Message, RecordDict
from flwr.common import FitIns, ndarrays_to_parameters
from flwr.common.serde import message_to_proto
from flwr.compat.common.recorddict_compat import fitins_to_recorddict
from flwr.supercore.task_identity import TaskIdentity

from common.algorithm.learner import initial_vectors
from common.data.partitions import client_dataset_path
from common.data.transitions import load_npz
from common.runs.config import load_config, to_json
from common.runs.datasets import ensure_partition
from common.tasks import get_task
from fedora_client.app import app as client_app


def test_one_round_sends_only_two_vectors_and_scalars(tmp_path):
    config = load_config(
        None,
        [
            "task=pendulum",
            "local_epochs=1",
            "transitions_per_client=300",
            "client_mix={expert: 1}",
            "hidden_sizes=16,16",
            "batch_size=64",
            f"data_dir={tmp_path}",
        ],
    )
    partition = ensure_partition(config, progress=lambda _: None)
    dataset_path = client_dataset_path(partition, 0)
    spec = get_task(config.task).model_spec(config.hidden_sizes)
    actor, critic = initial_vectors(spec, 0)
    fit_ins = FitIns(
        ndarrays_to_parameters([actor, critic]),
        {
            "experiment": to_json(config),
            "max-action": spec.max_action,
            "server-round": 1,
            "obs-dim": spec.obs_dim,
            "action-dim": spec.action_dim,
            "actor-fingerprint": spec.actor_fingerprint(),
            "critic-fingerprint": spec.critic_fingerprint(),
            "run-key": "0" * 32,
        },
    )
    # What the server's and the SuperNode's processes set before they make or handle a message.
    TaskIdentity.run_id, TaskIdentity.node_id, TaskIdentity.task_id = 1, 7, 1
    message = Message(content=fitins_to_recorddict(fit_ins, keep_input=True), dst_node_id=7, message_type="train")
    context = Context(
        run_id=1,
        node_id=7,
        node_config={"dataset-path": str(dataset_path), "client-name": "site-a"},
        state=RecordDict(),
        run_config={},
    )

    reply = client_app(message, context)

    assert not reply.has_error(), reply.error
    content = reply.content
    arrays = [array.numpy() for record in content.array_records.values() for array in record.values()]
    assert sorted(a.size for a in arrays) == sorted([actor.size, critic.size])
    assert all(a.dtype == np.float32 and a.ndim == 1 for a in arrays)
    for record in [*content.metric_records.values(), *content.config_records.values()]:
        for key, value in record.items():
            assert isinstance(value, (int, float, str, bool)), f"{key} is {type(value)}"
    wire = message_to_proto(reply).SerializeToString()
    dataset = load_npz(dataset_path)
    for row in range(0, len(dataset), 37):  # no observation or action row, in any of its bytes, is on the wire
        for values in (dataset.observations[row], dataset.actions[row], dataset.next_observations[row]):
            assert values.astype(np.float32).tobytes() not in wire
    assert len(wire) < 8 * (actor.size + critic.size) + 4096  # the vectors, and little else
