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
from common.algorithm.learner import LocalObjective, local_steps_per_round

NAME_PATTERN = re.compile(r"[A-Za-z0-9][A-Za-z0-9_-]*")
MAX_HIDDEN_PARAMETERS = 50_000_000  # 200 MB a copy; a client holds about ten copies (targets, Adam, pi_fed, ...)
PACKAGED_CONFIGS = Path(__file__).resolve().parent / "configs"  # package data: configs/<name>.yaml

FEDERATED_ALGORITHMS = ("fedora", "fedora-paper", "fedora-ravg", "fedora-rc", "fed-a", "fed-ac", "fed-ac-prox",
                        "hdafl")
# No federation: trained in one process. cql and iql come from d3rlpy (fedora_tools/d3rlpy_baselines.py).
OFFLINE_ALGORITHMS = ("centralized", "td3bc-rb", "individual", "cql", "iql")
ALGORITHMS = FEDERATED_ALGORITHMS + OFFLINE_ALGORITHMS
WEIGHTINGS = ("fedora", "dataset-size", "uniform", "reward-average", "reward-normalized")
ENGINES = ("flower", "batched")


class ConfigError(ValueError):
    """Invalid configuration; the message names the source and the field."""


@dataclass
class ExperimentConfig:
    # --- experiment ---
    name: str = "turtlebot-fedora"  # run name prefix and summary label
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

    # --- evaluation (reporting only: nothing trains from the environment) ---
    eval_every: int = 5  # evaluate the federated policy every k rounds
    eval_episodes: int = 20
    final_eval_episodes: int = 20

    # --- runtime ---
    engine: str = "flower"  # flower: a Flower federation (simulation or processes); batched: one process, no Flower
    precision: str = "fp32"  # fp32 | bf16 (batched engine: matmuls under autocast; state and losses stay fp32)
    device: str = "cpu"  # cpu | cuda | auto
    torch_threads: int = 1  # per client process; 2 clients share this 2-core machine
    parallel_clients: int = 2  # simulation: clients trained at the same time
    output_dir: str = "runs"

    @property
    def federated(self) -> bool:
        return self.algorithm in FEDERATED_ALGORITHMS

    @property
    def num_clients(self) -> int:
        return sum(self.client_mix.values())


# Plain TD3-BC clients federated by FedAvg; every algorithm is this with some switches changed.
_TD3_BC: dict[str, Any] = dict(weighting="dataset-size", federate_critic=False, optimistic_critic=False,
                               federated_proximal=0.0, previous_proximal=0.0, local_decay=False,
                               personal_actor_layers=0)
ALGORITHM_PRESETS: dict[str, dict[str, Any]] = {
    "fedora": {**_TD3_BC, "weighting": "fedora", "federate_critic": True, "optimistic_critic": True,
               "federated_proximal": 1.0, "previous_proximal": 1.0, "local_decay": True},
}
ALGORITHM_PRESETS.update({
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
})


def field_names() -> list[str]:
    return [f.name for f in fields(ExperimentConfig)]


def _field_types() -> dict[str, Any]:
    return typing.get_type_hints(ExperimentConfig)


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
        if typing.get_origin(target) is tuple:
            if isinstance(value, str):
                value = [int(part) for part in value.replace("x", ",").split(",") if part.strip()]
            return tuple(_coerce_int(v) for v in value)
        if typing.get_origin(target) is dict:
            if isinstance(value, str):
                value = yaml.safe_load(value)
            if not isinstance(value, dict):
                raise TypeError
            return {str(k): _coerce_int(v) for k, v in value.items()}
    except (TypeError, ValueError, OverflowError):
        raise ConfigError(f"{source}: field '{name}' = {value!r} is not a valid {declared} (finite, and integers "
                          "below 2**31)") from None
    raise ConfigError(f"{source}: field '{name}' has an unsupported type {declared}")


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


def load_config(path: str | Path | None = None, overrides: list[str] | None = None,
                settings: dict[str, Any] | None = None) -> ExperimentConfig:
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
    try:
        loaded = yaml.safe_load(path.read_text())
    except yaml.YAMLError as error:
        raise ConfigError(f"{path}: not valid YAML ({error})") from None
    if loaded is None:
        return {}
    if not isinstance(loaded, dict):
        raise ConfigError(f"{path}: expected a mapping of field: value at the top level")
    return {str(k).replace("-", "_"): v for k, v in loaded.items()}


def resolve(config: ExperimentConfig, source: str = "config") -> ExperimentConfig:
    """Fill the algorithm's switches and check every field's range."""
    if config.algorithm not in ALGORITHMS:
        raise ConfigError(f"{source}: field 'algorithm' = {config.algorithm!r}; expected one of {', '.join(ALGORITHMS)}")
    preset = ALGORITHM_PRESETS[config.algorithm]
    filled = {}
    for name, default in preset.items():
        if getattr(config, name) is None:
            filled[name] = getattr(config, default) if default == "fedprox_mu" else default
    if config.clients_per_round == 0:
        filled["clients_per_round"] = config.num_clients
    config = dataclasses.replace(config, **filled)
    _validate_ranges(config, source)
    return config


def _validate_ranges(config: ExperimentConfig, source: str) -> None:
    def require(condition: bool, name: str, expected: str) -> None:
        if not condition:
            raise ConfigError(f"{source}: field '{name}' = {getattr(config, name)!r}; expected {expected}")

    require(config.weighting in WEIGHTINGS, "weighting", f"one of {', '.join(WEIGHTINGS)}")
    # task and level names become directory names: plain names only, never a path
    require(NAME_PATTERN.fullmatch(config.task) is not None, "task", "a task name (letters, digits, '-', '_')")
    require(all(NAME_PATTERN.fullmatch(level) for level in config.client_mix), "client_mix",
            "level names made of letters, digits, '-' and '_'")
    require(config.device in ("cpu", "cuda", "auto"), "device", "cpu, cuda or auto")
    require(config.engine in ENGINES, "engine", f"one of {', '.join(ENGINES)}")
    require(config.precision in PRECISIONS, "precision", f"one of {', '.join(PRECISIONS)}")
    require(config.precision == "fp32" or config.engine == "batched", "precision",
            "fp32 with engine flower (bf16 needs engine batched)")
    # the offline baselines train on the single learner, which has no bf16 path: refuse rather than run fp32
    require(config.precision == "fp32" or config.algorithm not in OFFLINE_ALGORITHMS, "precision",
            f"fp32 for algorithm {config.algorithm} (bf16 is the batched engine's, for the federated algorithms)")
    require(bool(config.client_mix) and all(n >= 0 for n in config.client_mix.values()) and config.num_clients > 0,
            "client_mix", "a mapping of level: client count with at least one client")
    require(1 <= config.clients_per_round <= config.num_clients, "clients_per_round",
            f"between 1 and the number of clients ({config.num_clients})")
    require(1 <= config.min_fit_clients <= config.clients_per_round, "min_fit_clients", "between 1 and clients_per_round")
    require(config.offline_steps >= 0, "offline_steps", ">= 0 (0: a client's K per round)")
    require(config.rebalance_temperature > 0, "rebalance_temperature", "> 0")
    for name in ("rounds", "local_epochs", "batch_size", "policy_delay", "eval_every", "transitions_per_client",
                 "torch_threads", "parallel_clients"):
        require(getattr(config, name) >= 1, name, "an integer >= 1")
    require(config.eval_episodes >= 0 and config.final_eval_episodes >= 1, "final_eval_episodes", ">= 1")
    assert config.personal_actor_layers is not None  # resolve() filled it from the algorithm's preset
    require(0 <= config.personal_actor_layers <= len(config.hidden_sizes), "personal_actor_layers",
            f"between 0 and {len(config.hidden_sizes)} (at least the first actor layer is federated)")
    require(0.0 < config.decay_rate <= 1.0, "decay_rate", "in (0, 1]")
    require(0.0 <= config.discount < 1.0, "discount", "in [0, 1)")
    require(0.0 < config.tau <= 1.0, "tau", "in (0, 1]")
    require(len(config.hidden_sizes) >= 1 and min(config.hidden_sizes) >= 1, "hidden_sizes", "positive layer widths")
    widths = list(config.hidden_sizes)
    require(sum(a * b for a, b in zip(widths[:-1], widths[1:])) * 3 <= MAX_HIDDEN_PARAMETERS, "hidden_sizes",
            f"layers whose actor and twin critic hold at most {MAX_HIDDEN_PARAMETERS:.0e} hidden weights")
    require(config.round_timeout_s > 0, "round_timeout_s", "> 0")
    require(0.0 < config.max_client_weight <= 1.0, "max_client_weight", "in (0, 1]")
    require(config.max_client_weight * config.clients_per_round >= 1.0, "max_client_weight",
            f"at least 1 / clients_per_round = {1 / config.clients_per_round:.3g} (no split of the weights "
            f"over {config.clients_per_round} clients meets a lower cap)")
    require(config.value_guard_band >= 0, "value_guard_band", ">= 0")
    require(config.dataset_size_ratio >= 1, "dataset_size_ratio", ">= 1")
    for name in ("actor_lr", "critic_lr"):
        require(getattr(config, name) > 0, name, "> 0")
    for name in ("federated_proximal", "previous_proximal", "fedprox_mu", "td3bc_alpha", "actor_temperature",
                 "critic_temperature", "policy_noise", "noise_clip"):
        require(getattr(config, name) >= 0, name, ">= 0")


def to_dict(config: ExperimentConfig) -> dict[str, Any]:
    values = dataclasses.asdict(config)
    values["hidden_sizes"] = list(config.hidden_sizes)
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


def offline_steps_per_round(config: ExperimentConfig) -> int:
    """An offline baseline's steps per round: its budget spread over the rounds, else one client's K."""
    if config.offline_steps:
        return math.ceil(config.offline_steps / config.rounds)
    return local_steps(config, config.transitions_per_client)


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
    return [f"{key}={value}" for key, value in run_config.items()
            if key in defaults and value != defaults[key] and not (value == "" and defaults[key] == "")]
