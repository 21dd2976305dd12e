"""Experiment config: YAML + overrides into typed dataclasses, presets, clear errors."""

from __future__ import annotations

import pytest

from common.runs.config import ConfigError, from_json, load_config, to_json


def test_defaults_are_the_papers_hyper_parameters():
    config = load_config()
    assert config.hidden_sizes == (256, 256)
    assert (config.actor_lr, config.critic_lr, config.batch_size) == (3e-4, 3e-4, 256)
    assert (config.discount, config.tau, config.td3bc_alpha) == (0.99, 0.005, 2.5)
    assert (config.actor_temperature, config.critic_temperature, config.decay_rate) == (0.1, 0.1, 0.995)
    assert config.local_epochs == 20
    assert (config.policy_noise, config.noise_clip, config.policy_delay) == (0.2, 0.5, 2)


def test_fedora_preset_turns_every_component_on():
    config = load_config()
    assert config.weighting == "fedora" and config.federate_critic and config.optimistic_critic
    assert config.federated_proximal == 1.0 and config.previous_proximal == 1.0 and config.local_decay


@pytest.mark.parametrize(
    "algorithm, critic, weighting, proximal",
    [
        ("fed-a", False, "dataset-size", 0.0),
        ("fed-ac", True, "dataset-size", 0.0),
        ("fed-ac-prox", True, "dataset-size", 0.25),
    ],
)
def test_baseline_presets(algorithm, critic, weighting, proximal):
    config = load_config(None, [f"algorithm={algorithm}", "fedprox_mu=0.25"])
    assert config.federate_critic is critic and config.weighting == weighting
    assert config.federated_proximal == proximal and not config.optimistic_critic and not config.local_decay


def test_explicit_switch_beats_the_preset():
    config = load_config(None, ["optimistic_critic=false", "weighting=uniform"])
    assert config.optimistic_critic is False and config.weighting == "uniform"
    assert config.local_decay is True


def test_yaml_file_and_overrides(tmp_path):
    path = tmp_path / "exp.yaml"
    path.write_text("rounds: 7\nclient_mix: {expert: 1, random: 2}\nhidden-sizes: [32, 32]\n")
    config = load_config(path, ["rounds=9", "clients_per_round=2"])
    assert config.rounds == 9 and config.client_mix == {"expert": 1, "random": 2}
    assert config.hidden_sizes == (32, 32) and config.num_clients == 3


def test_unknown_key_lists_the_valid_ones(tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text("roundz: 3\n")
    with pytest.raises(ConfigError, match=r"bad.yaml: unknown field\(s\) roundz; valid fields: name, task"):
        load_config(path)
    with pytest.raises(ConfigError, match=r"--set: unknown field\(s\) nope"):
        load_config(None, ["nope=1"])


@pytest.mark.parametrize(
    "override, field",
    [
        ("rounds=two", "rounds"),
        ("rounds=0", "rounds"),
        ("algorithm=fedavg", "algorithm"),
        ("decay_rate=1.5", "decay_rate"),
        ("clients_per_round=99", "clients_per_round"),
        ("optimistic_critic=maybe", "optimistic_critic"),
    ],
)
def test_bad_values_name_the_field(override, field):
    with pytest.raises(ConfigError, match=f"field '{field}'"):
        load_config(None, [override])


def test_bf16_is_refused_where_it_would_silently_run_fp32():
    with pytest.raises(ConfigError, match="field 'precision'.*engine batched"):
        load_config(None, ["precision=bf16"])
    for algorithm in ("td3bc-rb", "cql"):  # their learners have no bf16 path
        with pytest.raises(ConfigError, match=f"field 'precision'.*fp32 for algorithm {algorithm}"):
            load_config(None, ["precision=bf16", "engine=batched", f"algorithm={algorithm}"])
    for algorithm in ("fedora", "fed-ac", "centralized", "individual"):
        assert load_config(None, ["precision=bf16", "engine=batched", f"algorithm={algorithm}"]).precision == "bf16"


@pytest.mark.parametrize("native", [True, False])
def test_auto_precision_is_bf16_only_where_the_host_computes_it_natively(monkeypatch, native):
    import common.runs.config as config_module

    monkeypatch.setattr(config_module, "has_native_bf16", lambda device: native)
    assert load_config(None, ["precision=auto", "engine=batched"]).precision == ("bf16" if native else "fp32")
    assert load_config(None, ["precision=auto"]).precision == "fp32"  # the Flower engine's single learner
    centralized = load_config(None, ["precision=auto", "engine=batched", "algorithm=centralized"])
    assert centralized.precision == ("bf16" if native else "fp32")  # the batched learner, one member
    assert load_config(None, ["precision=auto", "engine=batched", "algorithm=td3bc-rb"]).precision == "fp32"


def test_emulated_bf16_is_refused_in_one_line_unless_chosen(monkeypatch):
    import torch

    import common.runs.datasets as datasets

    config = load_config(None, ["precision=bf16", "engine=batched", "task=pendulum"])
    monkeypatch.setattr(datasets, "has_native_bf16", lambda device: False)
    with pytest.raises(ConfigError, match="'precision' = 'bf16'.*no native bfloat16.*emulated_bf16: true") as error:
        datasets.check_precision(config, torch.device("cpu"))
    assert "\n" not in str(error.value)
    datasets.check_precision(
        load_config(None, ["precision=bf16", "engine=batched", "emulated_bf16=true"]), torch.device("cpu")
    )
    monkeypatch.setattr(datasets, "has_native_bf16", lambda device: True)
    datasets.check_precision(config, torch.device("cpu"))


def test_not_a_mapping(tmp_path):
    path = tmp_path / "list.yaml"
    path.write_text("- 1\n- 2\n")
    with pytest.raises(ConfigError, match="list.yaml: expected a mapping"):
        load_config(path)


def test_json_round_trip_keeps_client_order():
    config = load_config(None, ["client_mix={random: 1, expert: 2}"])
    again = from_json(to_json(config))
    assert again == config and list(again.client_mix) == ["random", "expert"]


def test_every_field_is_a_flower_run_config_key_declared_in_pyproject():
    import tomllib
    from pathlib import Path

    from fedora_server.launch import RUN_CONFIG_DEFAULTS

    pyproject = tomllib.loads((Path(__file__).resolve().parent.parent / "pyproject.toml").read_text())
    assert pyproject["tool"]["flwr"]["app"]["config"] == RUN_CONFIG_DEFAULTS


def test_run_config_keys_override_the_config_file_like_set(tmp_path):
    from fedora_server.app import experiment_from_run_config
    from fedora_server.launch import RUN_CONFIG_DEFAULTS

    config_file = tmp_path / "c.yaml"
    config_file.write_text("task: pendulum\nclient_mix: {expert: 2}\nrounds: 30\nseed: 4\n")
    run_config = {
        **RUN_CONFIG_DEFAULTS,
        "config-file": str(config_file),
        "rounds": 2,
        "hidden-sizes": "32,32",
        "value-guard": True,
    }
    config = experiment_from_run_config(run_config)
    assert (config.rounds, config.seed, config.hidden_sizes, config.value_guard) == (2, 4, (32, 32), True)
    assert config.task == "pendulum"  # a key left at its default keeps the file's value
    with pytest.raises(ConfigError, match="field 'rounds'"):
        experiment_from_run_config({**RUN_CONFIG_DEFAULTS, "rounds": -1})
    with pytest.raises(ConfigError, match="unknown key"):
        experiment_from_run_config({**RUN_CONFIG_DEFAULTS, "roundz": 3})
