"""Experiment configuration: one flat, typed dataclass, loaded from YAML with CLI overrides.

Defaults are the paper's settings (Appendix "Experimental Setup") on the embedded
default task, the paper's TurtleBot navigation (20 clients, 5 per behaviour, 300
transitions each; ``configs/turtlebot.yaml`` spells it out). The algorithm
preset (``fedora``, ``fed-a``, ...) fills every switch left as ``None``; the
resolved config, with no ``None`` left, is what every run writes next to its
results and what the server sends to clients.
"""

from __future__ import annotations

import dataclasses
import functools
import itertools
import json
import math
import os
import re
import types
import typing
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import yaml

from common.algorithm.batched import PRECISIONS
from common.algorithm.device import has_native_bf16, training_device
from common.algorithm.learner import LocalObjective, local_steps_per_round
from common.algorithm.privacy import DP_MODES
from common.algorithm.robust import ROBUST_AGGREGATIONS
from common.data.normalization import STATE_NORMALIZATIONS

NAME_PATTERN = re.compile(r"[A-Za-z0-9][A-Za-z0-9_-]*")
MAX_HIDDEN_PARAMETERS = 50_000_000  # 200 MB a copy; a client holds about ten copies (targets, Adam, pi_fed, ...)
PACKAGED_CONFIGS = Path(__file__).resolve().parent / "configs"  # package data: configs/<name>.yaml

FEDERATED_ALGORITHMS = ("fedora", "fedora-paper", "fedora-ravg", "fedora-rc", "fed-a", "fed-ac", "fed-ac-prox", "hdafl")
# No federation: trained in one process. cql and iql come from d3rlpy (fedora_tools/d3rlpy_baselines.py).
D3RLPY_ALGORITHMS = ("cql", "iql")
OFFLINE_ALGORITHMS = ("centralized", "td3bc-rb", "individual", *D3RLPY_ALGORITHMS)
# TD3-BC on every client's data together: the baselines that one normalization of the pooled data serves
POOLED_BASELINES = ("centralized", "td3bc-rb")
# the offline baselines engine batched trains on the batched learner (fp32 or bf16); td3bc-rb's return-weighted
# batches and d3rlpy's algorithms stay on their own learners, fp32
BATCHED_BASELINES = ("centralized", "individual")
BATCHED_ALGORITHMS = FEDERATED_ALGORITHMS + BATCHED_BASELINES  # what bf16 (and so precision auto) can run
ALGORITHMS = FEDERATED_ALGORITHMS + OFFLINE_ALGORITHMS
WEIGHTINGS = ("fedora", "dataset-size", "uniform", "reward-average", "reward-normalized")
ENGINES = ("flower", "batched")
ATTACKS = ("none", "scale", "sign-flip", "random")  # common/runs/attacks.py says what each sends


class ConfigError(ValueError):
    """Invalid configuration; the message names the source and the field."""


@dataclass
class ExperimentConfig:
    # --- experiment ---
    name: str = ""  # the summary's label; "" = TASK-ALGORITHM
    task: str = "turtlebot"  # a name in common.tasks.TASKS
    algorithm: str = "fedora"  # one of ALGORITHMS
    seed: int = 0

    # --- clients and their private data ---
    client_mix: dict[str, int] = field(
        default_factory=lambda: {"collides": 5, "fixed-avoid": 5, "partial-avoid": 5, "expert": 5}
    )
    transitions_per_client: int = 300  # |D_i| for every client
    data_dir: str = ""  # where built datasets are cached; "" = $FEDORA_DATA_DIR or ~/.cache/fedora/datasets
    partition_dir: str = ""  # a prebuilt partition (client_000.npz ..., manifest.json); "" = build from client_mix

    # --- federation ---
    rounds: int = 60
    clients_per_round: int = 0  # |N_t|, sampled uniformly from the N clients each round; 0 = all
    local_epochs: int = 20  # K = local_epochs * floor(|D_i| / batch_size) local steps
    round_timeout_s: float = 600.0  # a round closes after this long with whichever replies arrived
    min_fit_clients: int = 1  # a round with fewer usable replies keeps the previous model

    # --- TD3-BC (Fujimoto & Gu 2021) ---
    hidden_sizes: tuple[int, ...] = (256, 256)
    actor_lr: float = 3e-4
    critic_lr: float = 3e-4
    batch_size: int = 256
    discount: float = 0.99  # gamma
    tau: float = 0.005  # target-network soft-update rate
    policy_noise: float = 0.2  # target-policy smoothing noise, times the action bound
    noise_clip: float = 0.5  # clip of that noise, times the action bound
    policy_delay: int = 2  # actor and targets update every policy_delay critic steps
    td3bc_alpha: float = 2.5  # lambda = alpha / mean|Q|
    # none | federated: train and act on (s - mean) / std pooled from every client's per-dimension count, sum
    # and sum of squares (common/data/normalization.py). Unset: none on the paper's tasks, as the authors' FEDORA
    # code; federated on task offline, where it measured better (docs/own-data.md#state-normalization)
    state_normalization: str | None = None

    # --- FEDORA (Rengarajan et al. 2024) and ablation switches; None = as the algorithm defines ---
    actor_temperature: float = 0.1  # beta in w_i ∝ |D_i| exp(beta J_i) for the actor
    critic_temperature: float = 0.1  # beta for the critic
    decay_rate: float = 0.995  # delta: local-loss weight *= delta when J_fed >= J_i
    weighting: str | None = None  # fedora | dataset-size | uniform
    federate_critic: bool | None = None  # False: the critic stays local (Fed-A)
    optimistic_critic: bool | None = None  # target max(local, federated critic)
    federated_proximal: float | None = None  # alpha_fed on ||pi(s) - pi_fed(s)||^2
    previous_proximal: float | None = None  # alpha_prev on ||pi(s) - pi_prev(s)||^2
    local_decay: bool | None = None  # decay the TD3-BC local loss by delta
    personal_actor_layers: int | None = None  # last k actor layers stay client-specific, not federated (HDAFL)
    fedprox_mu: float = 1.0  # proximal weight of the fed-ac-prox baseline

    # --- the offline baselines (centralized, td3bc-rb, individual) ---
    offline_steps: int = 0  # total gradient steps; 0 = a client's K per round, so curves line up with the federation's
    rebalance_temperature: float = 0.1  # td3bc-rb: P(transition) ∝ exp(normalized return of its episode / this)

    # --- trust guard (off by default: plain FEDORA trusts each client's self-reported J_i and |D_i|) ---
    value_guard: bool = False  # bound what self-reported values buy: beta J_i and |D_i| clipped as below
    value_guard_band: float = 3.0  # nats: beta J_i clipped to the round's median ± this
    dataset_size_ratio: float = 10.0  # |D_i| clipped to this times the round's lower-median |D|
    max_client_weight: float = 1.0  # cap on any single w_i; 1.0 = no cap; needs clients_per_round >= 1 / cap

    # --- attack simulation (experiments: the named clients poison their reply; common/runs/attacks.py) ---
    attack: str = "none"  # none | scale | sign-flip | random: what the attackers send as their update
    attack_clients: tuple[int, ...] = ()  # the attackers' indices k (client-00k)
    attack_scale: float = 10.0  # scale: the update times this
    attack_policy_value: float | None = None  # the J_i attackers report instead of theirs; None = the honest one

    # --- robust aggregation, composed with the weights (common/algorithm/robust.py) ---
    robust_aggregation: str = "none"  # none | norm-clip | trimmed-mean | median
    norm_clip_multiple: float = 2.0  # norm-clip: each update to at most this times the round's median norm
    trim_fraction: float = 0.2  # trimmed-mean: int(this * n) values cut from each tail (Flower's beta)

    # --- client-level differential privacy (common/algorithm/privacy.py); needs weighting: uniform ---
    dp: str = "none"  # none | fixed | adaptive clipping
    dp_noise_multiplier: float = 0.0  # z: noise std z C / m on the average; 0 = clipping only, no guarantee
    dp_clipping_norm: float = 1.0  # C on each update's norm (adaptive: its initial value)
    dp_target_quantile: float = 0.5  # adaptive: the quantile of the update norms C tracks (0.5: the median)
    dp_clip_lr: float = 0.2  # adaptive: C's geometric learning rate
    dp_clipped_count_stddev: float | None = None  # adaptive: noise on the clipped count; None = m / 20 (Flower's)
    dp_delta: float = 1e-5  # epsilon is reported at this delta

    # --- evaluation (reporting only: nothing trains from the environment) ---
    eval_every: int = 5  # evaluate the federated policy every k rounds
    eval_episodes: int = 20
    final_eval_episodes: int = 20

    # --- runtime ---
    engine: str = "flower"  # flower: a Flower federation (simulation or processes); batched: one process, no Flower
    # auto | fp32 | bf16 (the batched learner: bf16 runs the matmuls under autocast, state and losses stay fp32;
    # auto is bf16 where this host computes it natively and the run trains on the batched learner, fp32
    # elsewhere, and config.yaml records which; bf16 scored as fp32 within seed noise: docs/performance.md)
    precision: str = "auto"
    emulated_bf16: bool = False  # run bf16 even where it is emulated (many times slower than fp32); recorded
    device: str = "cpu"  # cpu | cuda | auto
    torch_threads: int = 1  # per client process; 2 clients share this 2-core machine
    parallel_clients: int = 2  # simulation: clients trained at the same time
    # batched engine: fewer threads in a round while other processes keep the cores busy (its threads would wait
    # on each other); the threads change the float rounding, so false keeps a run's numbers independent of load
    adaptive_threads: bool = True
    output_dir: str = "runs"

    # --- task: offline (your own data, no simulator; see docs/own-data.md) ---
    observation_dim: int = 0  # 0 = from the clients' files (where the launcher can read them)
    action_low: tuple[float, ...] = ()  # per-dimension bounds; () = from a Minari dataset's action space
    action_high: tuple[float, ...] = ()
    client_datasets: dict[str, str] = field(default_factory=dict)  # client name -> .npz, D4RL .hdf5 or Minari dir
    # client name -> |D_i| an operator declares (an enrolment); a reply of another size is dropped. Empty: no check
    declared_dataset_sizes: dict[str, int] = field(default_factory=dict)
    eval_env: str = ""  # a gymnasium id or module:Class for online evaluation; "" = not evaluated online
    eval_env_kwargs: dict[str, Any] = field(default_factory=dict)
    reference_returns: tuple[float, ...] = ()  # (random, expert) returns for a normalized score; () = none

    @property
    def federated(self) -> bool:
        return self.algorithm in FEDERATED_ALGORITHMS

    @property
    def num_clients(self) -> int:
        return sum(self.client_mix.values())


# Plain TD3-BC clients federated by FedAvg; every algorithm is this with some switches changed.
_TD3_BC: dict[str, Any] = dict(
    weighting="dataset-size",
    federate_critic=False,
    optimistic_critic=False,
    federated_proximal=0.0,
    previous_proximal=0.0,
    local_decay=False,
    personal_actor_layers=0,
)
ALGORITHM_PRESETS: dict[str, dict[str, Any]] = {
    "fedora": {
        **_TD3_BC,
        "weighting": "fedora",
        "federate_critic": True,
        "optimistic_critic": True,
        "federated_proximal": 1.0,
        "previous_proximal": 1.0,
        "local_decay": True,
    },
}
ALGORITHM_PRESETS.update(
    {
        # The paper's actor loss has no pi_prev term; the authors' code adds one (alpha_prev = 1), kept in "fedora".
        "fedora-paper": {**ALGORITHM_PRESETS["fedora"], "previous_proximal": 0.0},
        # Appendix, Fig. 16: FEDORA with only the weighting changed to one from each dataset's mean reward R_i.
        "fedora-ravg": {**ALGORITHM_PRESETS["fedora"], "weighting": "reward-average"},
        "fedora-rc": {**ALGORITHM_PRESETS["fedora"], "weighting": "reward-normalized"},
        "fed-a": _TD3_BC,
        "fed-ac": {**_TD3_BC, "federate_critic": True},
        "fed-ac-prox": {**_TD3_BC, "federate_critic": True, "federated_proximal": "fedprox_mu"},
        # HDAFL (Yang et al. 2020) as the paper extends it: TD3-BC clients, the actor split into a generic body that
        # is federated (FedAvg) and a client-specific output layer that is not; the critic stays local.
        "hdafl": {**_TD3_BC, "personal_actor_layers": 1},
        "centralized": {**_TD3_BC, "weighting": "uniform"},
        # Appendix, Fig. 15: centralized TD3-BC sampling whole-episode-return-weighted batches (Yue et al. 2023)
        "td3bc-rb": {**_TD3_BC, "weighting": "uniform"},
        "individual": {**_TD3_BC, "weighting": "uniform"},
        # Appendix, Fig. 14: other offline RL algorithms on the pooled data
        "cql": {**_TD3_BC, "weighting": "uniform"},
        "iql": {**_TD3_BC, "weighting": "uniform"},
    }
)


def field_names() -> list[str]:
    return [f.name for f in fields(ExperimentConfig)]


@functools.cache  # get_type_hints re-evaluates every annotation: planning a grid called it per field per cell
def _field_types() -> dict[str, Any]:
    return typing.get_type_hints(ExperimentConfig)


def coerce_field(name: str, value: Any, source: str) -> Any:
    """``value`` as field ``name``'s declared type (a seed a whole number below 2**31 ...), or one error naming it."""
    check_known_fields([name], source)
    return _coerce(name, value, source)


def _coerce(name: str, value: Any, source: str) -> Any:
    """Convert a YAML/CLI value to the field's declared type, or raise naming the field."""
    declared = _field_types()[name]
    origin = typing.get_origin(declared)
    args = [a for a in typing.get_args(declared) if a is not type(None)]
    if value is None:
        if type(None) in typing.get_args(declared):
            return None
        raise ConfigError(f"{source}: field '{name}' may not be null")
    target = args[0] if origin in (typing.Union, types.UnionType) else declared
    try:
        if target is bool:
            if isinstance(value, str) and value.lower() in ("true", "false"):
                return value.lower() == "true"
            if not isinstance(value, bool):
                raise TypeError
            return value
        if target in (int, float):
            if isinstance(value, bool):
                raise TypeError
            converted = target(value)
            if target is int and (float(value) != converted or abs(converted) >= 2**31):
                raise TypeError
            if target is float and not math.isfinite(converted):
                raise TypeError
            return converted
        if target is str:
            return str(value)
        if typing.get_origin(target) is tuple and typing.get_args(target)[0] is float:
            return _coerce_floats(value)
        if typing.get_origin(target) is tuple:
            if isinstance(value, str):
                value = [int(part) for part in value.replace("x", ",").split(",") if part.strip()]
            return tuple(_coerce_int(v) for v in value)
        if typing.get_origin(target) is dict:
            if isinstance(value, str):
                value = yaml.safe_load(value) if value.strip() else {}
            if not isinstance(value, dict):
                raise TypeError
            kind = typing.get_args(target)[1]
            if kind is str:
                return {str(k): str(v) for k, v in value.items()}
            if kind is Any:
                return {str(k): v for k, v in value.items()}
            return {str(k): _coerce_int(v) for k, v in value.items()}
    except (TypeError, ValueError, OverflowError):
        raise ConfigError(
            f"{source}: field '{name}' = {value!r} is not a valid {declared} (finite, and integers below 2**31)"
        ) from None
    raise ConfigError(f"{source}: field '{name}' has an unsupported type {declared}")


def _coerce_floats(value: Any) -> tuple[float, ...]:
    if isinstance(value, str):
        value = (
            yaml.safe_load(value)
            if value.strip().startswith("[")
            else [part for part in value.split(",") if part.strip()]
        )
    if isinstance(value, (int, float)) or not all(not isinstance(v, bool) for v in value):
        raise TypeError
    floats = tuple(float(v) for v in value)
    if not all(math.isfinite(v) for v in floats):
        raise TypeError
    return floats


def _coerce_int(value: Any) -> int:
    if isinstance(value, bool) or float(value) != int(value) or abs(int(value)) >= 2**31:
        raise TypeError
    return int(value)


def check_known_fields(keys: typing.Iterable[str], source: str) -> None:
    valid = field_names()
    unknown = sorted(set(keys) - set(valid))
    if unknown:
        raise ConfigError(f"{source}: unknown field(s) {', '.join(unknown)}; valid fields: {', '.join(valid)}")


def parse_overrides(overrides: list[str]) -> dict[str, Any]:
    """``["rounds=3", "client_mix={expert: 2}"]`` -> dict, values parsed as YAML scalars."""
    parsed: dict[str, Any] = {}
    for item in overrides:
        if "=" not in item:
            raise ConfigError(f"--set {item!r}: expected key=value")
        key, raw = item.split("=", 1)
        parsed[key.strip().replace("-", "_")] = yaml.safe_load(raw) if raw.strip() else ""
    return parsed


def load_config(
    path: str | Path | None = None, overrides: list[str] | None = None, settings: dict[str, Any] | None = None
) -> ExperimentConfig:
    """Defaults <- YAML file <- ``settings`` (parsed values, an experiment's) <- ``--set`` overrides, then
    resolved and validated."""
    values: dict[str, Any] = {}
    if path is not None:
        path = config_path(path)
        values.update(_read_yaml(path))
    source = str(path) if path is not None else "defaults"
    check_known_fields(values, source)
    coerced = {k: _coerce(k, v, source) for k, v in values.items()}
    check_known_fields(settings or {}, f"{source} settings")
    coerced.update({k: _coerce(k, v, source) for k, v in (settings or {}).items()})
    override_values = parse_overrides(overrides or [])
    check_known_fields(override_values, "--set")
    coerced.update({k: _coerce(k, v, "--set") for k, v in override_values.items()})
    return resolve(ExperimentConfig(**coerced), f"{source} + --set" if override_values else source)


def _read_yaml(path: Path) -> dict[str, Any]:
    if not path.is_file():
        raise ConfigError(f"{path}: no such config file")
    stat = path.stat()
    return dict(_parsed_yaml(path, stat.st_mtime_ns, stat.st_size))  # a copy: callers may add to it


@functools.lru_cache(maxsize=32)  # an experiment resolves every cell from one base file: parse it once
def _parsed_yaml(path: Path, mtime_ns: int, size: int) -> dict[str, Any]:
    try:
        loaded = yaml.safe_load(path.read_text())
    except yaml.YAMLError as error:
        raise ConfigError(f"{path}: not valid YAML ({' '.join(str(error).split())})") from None
    except (OSError, UnicodeDecodeError) as error:
        raise ConfigError(f"{path}: not a readable config file ({error})") from None
    if loaded is None:
        return {}
    if not isinstance(loaded, dict):
        raise ConfigError(f"{path}: expected a mapping of field: value at the top level")
    return {str(k).replace("-", "_"): v for k, v in loaded.items()}


def resolve(config: ExperimentConfig, source: str = "config") -> ExperimentConfig:
    """Fill the algorithm's switches and check every field's range."""
    if config.algorithm not in ALGORITHMS:
        raise ConfigError(
            f"{source}: field 'algorithm' = {config.algorithm!r}; expected one of {', '.join(ALGORITHMS)}"
        )
    preset = ALGORITHM_PRESETS[config.algorithm]
    filled: dict[str, Any] = {} if config.name else {"name": f"{config.task}-{config.algorithm}"}
    for name, default in preset.items():
        if getattr(config, name) is None:
            filled[name] = getattr(config, default) if default == "fedprox_mu" else default
    if config.task == "offline" and config.client_datasets:
        filled["client_mix"] = {"own": len(config.client_datasets)}  # one client per file, of the user's own data
    if config.clients_per_round == 0:
        filled["clients_per_round"] = sum(filled.get("client_mix", config.client_mix).values())
    if config.precision == "auto":
        filled["precision"] = auto_precision(dataclasses.replace(config, **filled))
    if config.state_normalization is None:
        filled["state_normalization"] = default_state_normalization(config)
    config = dataclasses.replace(config, **filled)
    _validate_ranges(config, source)
    return config


def default_state_normalization(config: ExperimentConfig) -> str:
    """Unset: ``federated`` on the user's own data (task offline) wherever the run takes it (not with dp), since it
    scored higher for FEDORA and centralized TD3-BC on Hopper and HalfCheetah (results/state-normalization);
    ``none`` on the paper's tasks, whose FEDORA results the authors' code made without it."""
    takes_it = (config.federated and config.dp == "none") or config.algorithm in POOLED_BASELINES
    return "federated" if config.task == "offline" and takes_it else "none"


def auto_precision(config: ExperimentConfig) -> str:
    """``precision: auto`` on this host: bf16 where it computes bf16 natively (a CPU with AVX512-BF16 or AMX,
    or CUDA) and the run trains on the batched learner (a federation, centralized or individual), fp32 elsewhere."""
    if config.engine != "batched" or config.algorithm not in BATCHED_ALGORITHMS:
        return "fp32"
    return "bf16" if has_native_bf16(training_device(config.device)) else "fp32"


def _validate_ranges(config: ExperimentConfig, source: str) -> None:
    def require(condition: bool, name: str, expected: str) -> None:
        if not condition:
            raise ConfigError(f"{source}: field '{name}' = {getattr(config, name)!r}; expected {expected}")

    require(config.weighting in WEIGHTINGS, "weighting", f"one of {', '.join(WEIGHTINGS)}")
    # task and level names become directory names: plain names only, never a path
    require(NAME_PATTERN.fullmatch(config.task) is not None, "task", "a task name (letters, digits, '-', '_')")
    require(
        all(NAME_PATTERN.fullmatch(level) for level in config.client_mix),
        "client_mix",
        "level names made of letters, digits, '-' and '_'",
    )
    require(config.device in ("cpu", "cuda", "auto"), "device", "cpu, cuda or auto")
    require(config.engine in ENGINES, "engine", f"one of {', '.join(ENGINES)}")
    require(
        config.state_normalization in STATE_NORMALIZATIONS,
        "state_normalization",
        f"one of {', '.join(STATE_NORMALIZATIONS)}",
    )
    require(
        config.state_normalization == "none" or config.federated or config.algorithm in POOLED_BASELINES,
        "state_normalization",
        f"none for algorithm {config.algorithm} (federated pools every client's moments: a federation's "
        f"or {' and '.join(POOLED_BASELINES)}'s pooled data)",
    )
    require(config.precision in PRECISIONS, "precision", f"one of auto, {', '.join(PRECISIONS)}")
    require(
        config.precision == "fp32" or config.engine == "batched",
        "precision",
        "fp32 with engine flower (bf16 needs engine batched)",
    )
    # td3bc-rb and d3rlpy's algorithms train on learners without a bf16 path: refuse rather than run fp32
    require(
        config.precision == "fp32" or config.algorithm in BATCHED_ALGORITHMS,
        "precision",
        f"fp32 for algorithm {config.algorithm} (bf16 is the batched learner's: the federated algorithms, "
        f"{' and '.join(BATCHED_BASELINES)})",
    )
    require(
        bool(config.client_mix) and all(n >= 0 for n in config.client_mix.values()) and config.num_clients > 0,
        "client_mix",
        "a mapping of level: client count with at least one client",
    )
    require(
        1 <= config.clients_per_round <= config.num_clients,
        "clients_per_round",
        f"between 1 and the number of clients ({config.num_clients})",
    )
    require(
        1 <= config.min_fit_clients <= config.clients_per_round, "min_fit_clients", "between 1 and clients_per_round"
    )
    require(config.offline_steps >= 0, "offline_steps", ">= 0 (0: a client's K per round)")
    require(config.rebalance_temperature > 0, "rebalance_temperature", "> 0")
    for name in (
        "rounds",
        "local_epochs",
        "batch_size",
        "policy_delay",
        "eval_every",
        "transitions_per_client",
        "torch_threads",
        "parallel_clients",
    ):
        require(getattr(config, name) >= 1, name, "an integer >= 1")
    require(config.eval_episodes >= 0 and config.final_eval_episodes >= 1, "final_eval_episodes", ">= 1")
    assert config.personal_actor_layers is not None  # resolve() filled it from the algorithm's preset
    require(
        0 <= config.personal_actor_layers <= len(config.hidden_sizes),
        "personal_actor_layers",
        f"between 0 and {len(config.hidden_sizes)} (at least the first actor layer is federated)",
    )
    require(0.0 < config.decay_rate <= 1.0, "decay_rate", "in (0, 1]")
    require(0.0 <= config.discount < 1.0, "discount", "in [0, 1)")
    require(0.0 < config.tau <= 1.0, "tau", "in (0, 1]")
    require(len(config.hidden_sizes) >= 1 and min(config.hidden_sizes) >= 1, "hidden_sizes", "positive layer widths")
    widths = list(config.hidden_sizes)
    require(
        sum(a * b for a, b in zip(widths[:-1], widths[1:])) * 3 <= MAX_HIDDEN_PARAMETERS,
        "hidden_sizes",
        f"layers whose actor and twin critic hold at most {MAX_HIDDEN_PARAMETERS:.0e} hidden weights",
    )
    require(config.round_timeout_s > 0, "round_timeout_s", "> 0")
    require(0.0 < config.max_client_weight <= 1.0, "max_client_weight", "in (0, 1]")
    require(
        config.max_client_weight * config.clients_per_round >= 1.0,
        "max_client_weight",
        f"at least 1 / clients_per_round = {1 / config.clients_per_round:.3g} (no split of the weights "
        f"over {config.clients_per_round} clients meets a lower cap)",
    )
    require(config.value_guard_band >= 0, "value_guard_band", ">= 0")
    require(config.dataset_size_ratio >= 1, "dataset_size_ratio", ">= 1")
    for name in ("actor_lr", "critic_lr"):
        require(getattr(config, name) > 0, name, "> 0")
    _validate_offline(config, require)
    _validate_defences(config, require)
    for name in (
        "federated_proximal",
        "previous_proximal",
        "fedprox_mu",
        "td3bc_alpha",
        "actor_temperature",
        "critic_temperature",
        "policy_noise",
        "noise_clip",
    ):
        require(getattr(config, name) >= 0, name, ">= 0")


def _validate_offline(config: ExperimentConfig, require: typing.Callable[[bool, str, str], None]) -> None:
    """The fields of ``task: offline``; they mean nothing to a built-in task."""
    require(config.observation_dim >= 0, "observation_dim", ">= 0 (0: from the clients' files)")
    require(
        len(config.action_low) == len(config.action_high),
        "action_high",
        f"as many bounds as action_low ({len(config.action_low)})",
    )
    require(
        all(lo < hi for lo, hi in zip(config.action_low, config.action_high)),
        "action_high",
        "above action_low on every dimension",
    )
    require(
        all(NAME_PATTERN.fullmatch(name) for name in config.client_datasets),
        "client_datasets",
        "a mapping of client name (letters, digits, '-', '_') to a dataset path",
    )
    require(
        all(NAME_PATTERN.fullmatch(name) and size > 0 for name, size in config.declared_dataset_sizes.items()),
        "declared_dataset_sizes",
        "a mapping of client name (letters, digits, '-', '_') to a positive number of transitions",
    )
    require(
        len(config.reference_returns) in (0, 2)
        and (not config.reference_returns or config.reference_returns[0] != config.reference_returns[1]),
        "reference_returns",
        "[random return, expert return], two different numbers, or nothing",
    )
    offline_only = (
        "observation_dim",
        "action_low",
        "action_high",
        "client_datasets",
        "declared_dataset_sizes",
        "eval_env",
        "eval_env_kwargs",
        "reference_returns",
    )
    require(
        config.task != "offline" or config.algorithm not in D3RLPY_ALGORITHMS,
        "algorithm",
        f"not {config.algorithm} with task offline (d3rlpy's baselines read a built-in task's partition)",
    )
    if config.task != "offline":
        for name in offline_only:
            require(
                getattr(config, name) == getattr(ExperimentConfig(), name),
                name,
                "unset: it belongs to task offline (a built-in task takes its spaces and data from itself)",
            )


def _validate_defences(config: ExperimentConfig, require: typing.Callable[[bool, str, str], None]) -> None:
    """The attack, robust aggregation and DP fields."""
    require(config.attack in ATTACKS, "attack", f"one of {', '.join(ATTACKS)}")
    require(
        len(set(config.attack_clients)) == len(config.attack_clients)
        and all(0 <= k < config.num_clients for k in config.attack_clients),
        "attack_clients",
        f"distinct client indices between 0 and {config.num_clients - 1}",
    )
    require(
        not config.attack_clients or config.attack != "none" or config.attack_policy_value is not None,
        "attack_clients",
        "no attackers unless attack or attack_policy_value says what they send",
    )
    require(
        config.robust_aggregation in ROBUST_AGGREGATIONS,
        "robust_aggregation",
        f"one of {', '.join(ROBUST_AGGREGATIONS)}",
    )
    require(config.norm_clip_multiple > 0, "norm_clip_multiple", "> 0")
    require(0.0 <= config.trim_fraction < 0.5, "trim_fraction", "in [0, 0.5) (Flower's FedTrimmedAvg beta)")
    require(config.dp in DP_MODES, "dp", f"one of {', '.join(DP_MODES)}")
    require(config.dp_noise_multiplier >= 0, "dp_noise_multiplier", ">= 0")
    require(config.dp_clipping_norm > 0, "dp_clipping_norm", "> 0")
    require(0.0 <= config.dp_target_quantile <= 1.0, "dp_target_quantile", "in [0, 1]")
    require(config.dp_clip_lr > 0, "dp_clip_lr", "> 0")
    require(0.0 < config.dp_delta < 1.0, "dp_delta", "in (0, 1)")
    if config.dp == "none":
        return
    require(
        config.weighting == "uniform",
        "weighting",
        "uniform with dp (the noise is calibrated to equal weights 1/m: J_i and |D_i| are left out of the weights)",
    )
    require(config.robust_aggregation == "none", "robust_aggregation", "none with dp (DP clips every update)")
    require(
        config.state_normalization == "none",
        "state_normalization",
        "none with dp (federated sends each client's observation sums un-noised, outside the epsilon reported)",
    )
    stddev = config.dp_clipped_count_stddev
    require(stddev is None or stddev >= 0, "dp_clipped_count_stddev", ">= 0")
    if config.dp == "adaptive" and config.dp_noise_multiplier > 0:
        effective = config.clients_per_round / 20 if stddev is None else stddev
        require(
            config.dp_noise_multiplier < 2 * effective,
            "dp_noise_multiplier",
            f"below 2 x the clipped-count stddev ({effective:g}; set dp_clipped_count_stddev) for adaptive clipping",
        )


# What one client's learner holds per network parameter: the network, its target, Adam's two moments and the
# gradient, for actor and critic, plus pi_fed / Q_fed / pi_prev and the server's copies.
PARAMETER_COPIES = 10
# Bytes a sampled batch row costs in the update beyond its data: its int64 index, and each hidden unit's
# activation and gradient in the actor, the twin critics and their targets.
BATCH_ROW_OVERHEAD = 8
ACTIVATION_COPIES = 12


def memory_estimate(config: ExperimentConfig, obs_dim: int, action_dim: int) -> dict[str, int]:
    """Bytes a run of ``config`` needs at least, by what needs them: every client's dataset, the batches and
    networks of the clients that train at once (a round's on the batched engine, ``parallel_clients`` on
    Flower's). Python ints: no overflow however large the fields."""
    row = 4 * (2 * obs_dim + action_dim + 3)  # float32 observation, next observation, action, reward, flags
    at_once = (
        config.clients_per_round
        if config.engine == "batched"
        else min(config.parallel_clients, config.clients_per_round)
    )
    widths = list(config.hidden_sizes)
    actor = _mlp_parameters([obs_dim, *widths, action_dim])
    critics = 2 * _mlp_parameters([obs_dim + action_dim, *widths, 1])
    return {
        "datasets": config.num_clients * config.transitions_per_client * row,
        "batches": at_once * config.batch_size * (row + BATCH_ROW_OVERHEAD + 4 * ACTIVATION_COPIES * sum(widths)),
        "networks": at_once * PARAMETER_COPIES * 4 * (actor + critics),
    }


def _mlp_parameters(sizes: list[int]) -> int:
    return sum((fan_in + 1) * fan_out for fan_in, fan_out in itertools.pairwise(sizes))


# The fields that make each part of the estimate large, named when it does not fit.
MEMORY_FIELDS = {
    "datasets": ("client_mix", "transitions_per_client"),
    "batches": ("batch_size", "clients_per_round"),
    "networks": ("hidden_sizes", "clients_per_round"),
}


def check_memory(
    config: ExperimentConfig, obs_dim: int, action_dim: int, available: int, source: str = "config"
) -> None:
    """Refuse a config whose run cannot fit in ``available`` bytes, naming the fields of each part that alone
    does not fit (else of the largest part)."""
    needs = memory_estimate(config, obs_dim, action_dim)
    if sum(needs.values()) <= available:
        return
    parts = [part for part, value in needs.items() if value > available] or [max(needs, key=needs.__getitem__)]
    names = list(dict.fromkeys(name for part in parts for name in MEMORY_FIELDS[part]))
    if "clients_per_round" in names and config.clients_per_round == config.num_clients:
        names.insert(names.index("clients_per_round"), "client_mix")  # all clients every round: the mix decides
    named = ", ".join(f"'{name}' = {getattr(config, name)!r}" for name in dict.fromkeys(names))
    spent = ", ".join(f"{part} {_bytes(value)}" for part, value in needs.items())
    raise ConfigError(
        f"{source}: field(s) {named}: the run needs about {_bytes(sum(needs.values()))} of memory "
        f"({spent}), more than the {_bytes(available)} available"
    )


def _bytes(count: int) -> str:
    for unit, size in (("TB", 10**12), ("GB", 10**9), ("MB", 10**6)):
        if count >= size:
            return f"{count / size:.3g} {unit}"
    return f"{count / 10**3:.3g} kB"


def to_dict(config: ExperimentConfig) -> dict[str, Any]:
    values = dataclasses.asdict(config)
    values["hidden_sizes"] = list(config.hidden_sizes)
    for name in ("action_low", "action_high", "reference_returns"):
        values[name] = list(values[name])
    values["attack_clients"] = list(config.attack_clients)
    return values


def to_yaml(config: ExperimentConfig) -> str:
    return yaml.safe_dump(to_dict(config), sort_keys=False)


def to_json(config: ExperimentConfig) -> str:
    return json.dumps(to_dict(config))  # key order of client_mix is meaningful: client k's level


def from_json(text: str, source: str = "server config") -> ExperimentConfig:
    """Rebuild the server's resolved config on a client, with the same checks."""
    try:
        values = json.loads(text)
    except json.JSONDecodeError as error:
        raise ConfigError(f"{source}: not valid JSON ({error})") from None
    check_known_fields(values, source)
    return resolve(ExperimentConfig(**{k: _coerce(k, v, source) for k, v in values.items()}), source)


def objective(config: ExperimentConfig) -> LocalObjective:
    """The terms of each client's local update under ``config``'s (resolved) switches."""
    return LocalObjective(
        optimistic_critic=bool(config.optimistic_critic),
        federated_proximal=float(config.federated_proximal or 0.0),
        previous_proximal=float(config.previous_proximal or 0.0),
        local_decay=bool(config.local_decay),
        decay_rate=config.decay_rate,
        personal_actor_layers=int(config.personal_actor_layers or 0),
        td3bc_alpha=config.td3bc_alpha,
        discount=config.discount,
        tau=config.tau,
        policy_noise=config.policy_noise,
        noise_clip=config.noise_clip,
        policy_delay=config.policy_delay,
        batch_size=config.batch_size,
    )


def local_steps(config: ExperimentConfig, dataset_size: int) -> int:
    return local_steps_per_round(config.local_epochs, config.batch_size, dataset_size)


def offline_steps_per_round(config: ExperimentConfig, client_size: int | None = None) -> int:
    """An offline baseline's steps per round: its budget spread over the rounds, else the K of a client of
    ``client_size`` transitions (the clients' mean; a built-in task's ``transitions_per_client``)."""
    if config.offline_steps:
        return math.ceil(config.offline_steps / config.rounds)
    return local_steps(config, client_size or config.transitions_per_client)


def data_dir(config: ExperimentConfig) -> Path:
    """Where built datasets are cached: the config's ``data_dir``, else $FEDORA_DATA_DIR, else ~/.cache."""
    if config.data_dir:
        return Path(config.data_dir).expanduser()
    return Path(os.environ.get("FEDORA_DATA_DIR", "~/.cache/fedora/datasets")).expanduser()


def partition_dir(config: ExperimentConfig) -> Path:
    """Where this config's client datasets live: built on first use unless ``partition_dir`` is set."""
    if config.partition_dir:
        return Path(config.partition_dir).expanduser()
    mix = "-".join(f"{level}{count}" for level, count in config.client_mix.items())
    return data_dir(config) / config.task / f"{mix}-n{config.transitions_per_client}-seed{config.seed}"


def config_path(name: str | Path) -> Path:
    """A config file: a path that exists, else a packaged config by name (``pendulum`` or ``pendulum.yaml``)."""
    return packaged_or_path(name, PACKAGED_CONFIGS, "config")


def packaged_or_path(name: str | Path, packaged_dir: Path, kind: str) -> Path:
    """``name`` if it is a file, else ``packaged_dir/<name>.yaml`` (also as ``<dir name>/<name>``), else an error
    listing what is packaged."""
    path = Path(name)
    if path.is_file():
        return path
    packaged = packaged_dir / (path.name if path.suffix == ".yaml" else f"{path.name}.yaml")
    if packaged.is_file() and path.parent.name in ("", packaged_dir.name):
        return packaged
    available = ", ".join(sorted(p.stem for p in packaged_dir.glob("*.yaml")))
    raise ConfigError(f"{name}: no such {kind} file (packaged {kind}s: {available})")


# --- Flower run config: every field as a kebab-case key (`flwr run . --run-config "rounds=2 seed=1"`) ---

RunConfigValue = bool | int | float | str


def run_config_defaults() -> dict[str, RunConfigValue]:
    """Each field's default as a Flower run-config value (scalars only: a preset switch left to the algorithm
    is "", client_mix a YAML mapping, hidden_sizes "256,256"); pyproject's [tool.flwr.app.config] declares
    exactly these, beside config-file, overrides and run-dir."""
    return {name.replace("_", "-"): _run_config_value(value) for name, value in to_dict(ExperimentConfig()).items()}


def _run_config_value(value: Any) -> RunConfigValue:
    if value is None:
        return ""
    if isinstance(value, dict):
        return "{" + ", ".join(f"{k}: {v}" for k, v in value.items()) + "}"
    if isinstance(value, list):
        return ",".join(str(v) for v in value)
    return value


def run_config_overrides(run_config: dict[str, Any]) -> list[str]:
    """``key=value`` overrides for the run-config keys that differ from their declared default (Flower hands
    the app every key, set or not), in the form ``load_config`` takes."""
    defaults = run_config_defaults()
    return [
        f"{key}={value}"
        for key, value in run_config.items()
        if key in defaults and value != defaults[key] and not (value == "" and defaults[key] == "")
    ]
