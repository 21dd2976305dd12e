"""Everything a run leaves in its run directory: metrics.csv, TensorBoard events, plots, summary, policy export."""

from __future__ import annotations

import csv
import io
import math
import pickle
import time
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from common.algorithm.aggregation import weight_entropy
from common.algorithm.networks import Actor
from common.algorithm.report import METRIC_FIELDS, ClientReport
from common.data.normalization import StateNormalization
from common.figures import pyplot
from common.files import atomic_open, write_json, write_with
from common.runs.config import ConfigError, ExperimentConfig, to_yaml
from common.tasks.base import (
    ALGORITHM_COLOURS,
    LEVEL_COLOURS,
    EpisodeStats,
    normalized_score,
)


@dataclass(frozen=True)
class AggregatedRound:
    """What the server made of one round's replies."""

    clients: list[ClientReport]  # the replies that entered the average, in order
    actor_weights: np.ndarray  # w_i of the actor average
    critic_weights: np.ndarray  # w_i of the critic average
    dropped: list[str]  # clients asked this round whose reply was lost or refused


ROUND_COLUMNS = (
    "round",
    "server_return",
    "server_return_std",
    "normalized_score",
    "success_rate",
    "collision_rate",
    "clients_used",
    "clients_dropped",
    "dropped_clients",
    "weight_entropy",
    "max_weight",
    "max_weight_client",
    "round_wall_s",
    "elapsed_s",
)
# Per-client columns are "<field>/<client>": every field of the client report's LocalMetrics, and its weights.
CLIENT_FIELDS = (*METRIC_FIELDS, "actor_weight", "critic_weight")
NOT_EVALUATED = "the policy was not evaluated online (task offline without eval_env)"


def write_resolved_config(run_dir: Path, config: ExperimentConfig) -> Path:
    path = run_dir / "config.yaml"
    with atomic_open(path, "w") as stream:
        stream.write(to_yaml(config))
    return path


class RunRecorder:
    """Collects one row per round and keeps every output file current (each written atomically)."""

    def __init__(
        self,
        run_dir: Path,
        config: ExperimentConfig,
        references: tuple[float, float],
        client_levels: dict[str, str] | None = None,
        resume_after: int = 0,
        reports_success: bool = False,
        behaviour_returns: Mapping[str, float] | None = None,
    ) -> None:
        self.run_dir, self.config, self.references = run_dir, config, references
        self.behaviour_returns = dict(behaviour_returns or {})  # per client_mix level, for the report
        self.reports_success = reports_success
        self.client_levels = client_levels or {}
        # A resumed run keeps the rows of the rounds its checkpoint covers, and only those.
        self.rows: list[dict[str, Any]] = [
            row for row in read_metrics(run_dir / "metrics.csv") if row["round"] <= resume_after
        ]
        # The clock goes on from the checkpointed rounds, so elapsed_s and wall_time_s cover the whole run's
        # compute (the time between a stop and its resume is not counted).
        self.started = time.monotonic() - _elapsed_before(self.rows)
        run_dir.mkdir(parents=True, exist_ok=True)
        from torch.utils.tensorboard import SummaryWriter  # seconds to import: only a recording server pays it

        self.tensorboard = SummaryWriter(str(run_dir / "tensorboard"))

    def record_round(
        self,
        server_round: int,
        aggregated: AggregatedRound | None,
        evaluation: EpisodeStats | None,
        round_wall_s: float,
        extra_columns: dict[str, float] | None = None,
    ) -> str:
        """Store the round and return its one-line progress summary; ``extra_columns`` are "<what>/<group>"
        columns of the row (the individual baseline's score per behaviour level)."""
        clients = aggregated.clients if aggregated else []
        dropped = aggregated.dropped if aggregated else []
        row: dict[str, Any] = {
            "round": server_round,
            "clients_used": len(clients),
            "clients_dropped": len(dropped),
            "dropped_clients": " ".join(dropped),
            "round_wall_s": round(round_wall_s, 3),
            "elapsed_s": round(time.monotonic() - self.started, 3),
        }
        if evaluation is not None:
            row.update(
                server_return=evaluation.mean_return,
                server_return_std=evaluation.std_return,
                normalized_score=self.normalized(evaluation.mean_return),
                success_rate=evaluation.success_rate,
                collision_rate=evaluation.collision_rate,
            )
        if aggregated and clients:
            best = int(aggregated.actor_weights.argmax())
            row.update(
                weight_entropy=weight_entropy(aggregated.actor_weights),
                max_weight=float(aggregated.actor_weights[best]),
                max_weight_client=clients[best].name,
            )
            for client, actor_weight, critic_weight in zip(
                clients, aggregated.actor_weights, aggregated.critic_weights
            ):
                values = {
                    **asdict(client.metrics),
                    "actor_weight": float(actor_weight),
                    "critic_weight": float(critic_weight),
                }
                row.update({f"{name}/{client.name}": values[name] for name in CLIENT_FIELDS})
        row.update(extra_columns or {})
        self.rows.append(row)
        self._write_tensorboard(row)
        self._write_csv()
        return self.progress_line(row)

    def participants(self) -> set[str]:
        """Clients whose reply entered the average in at least one recorded round."""
        return {key.split("/", 1)[1] for row in self.rows for key in row if key.startswith("actor_weight/")}

    def normalized(self, episode_return: float) -> float:
        return normalized_score(episode_return, self.references)

    def progress_line(self, row: dict[str, Any]) -> str:
        parts = [f"round {row['round']:>3}/{self.config.rounds}"]
        if "server_return" in row:
            score = row["normalized_score"]  # nan where the task has no reference returns
            parts.append(f"return {row['server_return']:9.2f}" + ("" if math.isnan(score) else f"  score {score:6.1f}"))
            if self.reports_success:
                parts.append(f"success {row['success_rate']:4.0%}  collision {row['collision_rate']:4.0%}")
        if "max_weight" in row:
            level = self.client_levels.get(row["max_weight_client"])
            who = f"{row['max_weight_client']}" + (f" [{level}]" if level else "")
            parts.append(f"w_max {row['max_weight']:.2f} {who}  H(w) {row['weight_entropy']:.2f}")
        parts.append(
            f"clients {row['clients_used']}" + (f" (-{row['clients_dropped']})" if row["clients_dropped"] else "")
        )
        parts.append(f"{row['round_wall_s']:.1f}s")
        return " | ".join(parts)

    def _write_tensorboard(self, row: dict[str, Any]) -> None:
        for key, value in row.items():
            if key != "round" and isinstance(value, (int, float)) and math.isfinite(value):
                self.tensorboard.add_scalar(key, value, row["round"])
        self.tensorboard.flush()

    def _write_csv(self) -> None:
        client_columns = sorted({key for row in self.rows for key in row if "/" in key})
        columns = [*ROUND_COLUMNS, *client_columns]
        buffer = io.StringIO()
        writer = csv.DictWriter(buffer, fieldnames=columns, restval="")
        writer.writeheader()
        writer.writerows(self.rows)
        with atomic_open(self.run_dir / "metrics.csv", "w") as stream:
            stream.write(buffer.getvalue())

    def finish(
        self, final_evaluation: EpisodeStats | None, final_round: int, extra: dict[str, Any] | None = None
    ) -> dict[str, Any]:
        if final_evaluation is None:
            return self.finish_unevaluated(final_round, extra)
        summary = {
            **self._identity(final_round),
            "status": "finished",
            "final_return": final_evaluation.mean_return,
            "final_return_std": final_evaluation.std_return,
            "final_normalized_score": self.normalized(final_evaluation.mean_return),
            "final_success_rate": final_evaluation.success_rate,
            "final_collision_rate": final_evaluation.collision_rate,
            "final_eval_episodes": self.config.final_eval_episodes,
            "reference_returns": {"random": self.references[0], "expert": self.references[1]},
            "behaviour_returns": self.behaviour_returns,
            **(extra or {}),
        }
        self.plot()
        self.tensorboard.close()
        write_json(self.run_dir / "summary.json", summary)  # last: its presence means the run's outputs are complete
        return summary

    def finish_unevaluated(self, final_round: int, extra: dict[str, Any] | None = None) -> dict[str, Any]:
        """The summary of a run with no environment to run its policy in (task offline without eval_env): what
        the server has, J_i, J_fed, weights and losses, is in metrics.csv; the policy is exported."""
        summary = {
            **self._identity(final_round),
            "status": "finished",
            "evaluated_online": False,
            "evaluation": NOT_EVALUATED,
            "final_return": None,
            "final_normalized_score": None,
            "final_eval_episodes": 0,
            **(extra or {}),
        }
        self.plot()
        self.tensorboard.close()
        write_json(self.run_dir / "summary.json", summary)
        return summary

    def fail(self, reason: str, final_round: int, extra: dict[str, Any] | None = None) -> dict[str, Any]:
        """A summary that says the run failed and why; no policy is exported."""
        summary = {**self._identity(final_round), "status": "failed", "reason": reason, **(extra or {})}
        self.tensorboard.close()
        write_json(self.run_dir / "summary.json", summary)
        return summary

    def _identity(self, final_round: int) -> dict[str, Any]:
        return {
            "config_name": self.config.name,
            "task": self.config.task,
            "algorithm": self.config.algorithm,
            "seed": self.config.seed,
            "precision": self.config.precision,
            **({"emulated_bf16": True} if self.config.emulated_bf16 else {}),
            "rounds": final_round,
            "wall_time_s": time.monotonic() - self.started,
            "run_dir": str(self.run_dir),
            "reports_success": self.reports_success,
            "client_levels": self.client_levels,
        }

    def plot(self) -> None:
        evaluated = [r for r in self.rows if "server_return" in r]
        figure, axis = pyplot().subplots(figsize=(6, 4))
        rounds = [r["round"] for r in evaluated]
        scores = np.array([r["normalized_score"] for r in evaluated], dtype=np.float64)
        spread = np.array(
            [
                self.normalized(r["server_return"] + r["server_return_std"]) - self.normalized(r["server_return"])
                for r in evaluated
            ],
            dtype=np.float64,
        )  # one std of the episodes' returns, scored
        colour = ALGORITHM_COLOURS.get(self.config.algorithm)
        axis.plot(rounds, scores, marker=".", color=colour, label=f"{self.config.algorithm}: mean over episodes")
        axis.fill_between(
            rounds,
            scores - spread,
            scores + spread,
            color=colour,
            alpha=0.2,
            linewidth=0,
            label="± one std over the evaluation episodes",
        )
        if evaluated:
            axis.legend(fontsize="small")
        axis.set(
            xlabel="round",
            ylabel="normalized score of the federated policy",
            title=f"{self.config.task}: {self.config.algorithm}",
        )
        axis.grid(alpha=0.3)
        self._save_figure(figure, "server_return.png")

        names = sorted({key.split("/", 1)[1] for r in self.rows for key in r if key.startswith("actor_weight/")})
        figure, axes = pyplot().subplots(1, 2, figsize=(11, 4))
        for axis, field, label in (
            (axes[0], "actor_weight", "actor weight $w_i$"),
            (axes[1], "local_decay", "local-loss weight (decay)"),
        ):
            self._plot_by_level(axis, names, field)
            axis.set(xlabel="round", ylabel=label)
            axis.grid(alpha=0.3)
        axes[0].set_title("client weights by behaviour level (mean, band: min-max)")
        axes[1].set_title("local decay by behaviour level")
        if names:
            axes[0].legend(fontsize="small")
        self._save_figure(figure, "client_weights.png")

    def _plot_by_level(self, axis: Any, names: list[str], field: str) -> None:
        """One line per behaviour level (the mean over that level's clients in each round) with a min-max band;
        clients of unknown level form one group."""
        groups: dict[str, list[str]] = {}
        for name in names:
            groups.setdefault(self.client_levels.get(name, "clients"), []).append(name)
        for level, members in groups.items():
            rounds, means, lows, highs = [], [], [], []
            for row in self.rows:
                values = [row[f"{field}/{name}"] for name in members if f"{field}/{name}" in row]
                if values:
                    rounds.append(row["round"])
                    means.append(float(np.mean(values)))
                    lows.append(min(values))
                    highs.append(max(values))
            colour = LEVEL_COLOURS.get(level)
            axis.plot(rounds, means, color=colour, label=f"{level} ({len(members)} clients)")
            axis.fill_between(rounds, lows, highs, color=colour, alpha=0.2, linewidth=0)

    def _save_figure(self, figure: Any, name: str) -> None:
        figure.tight_layout()
        write_with(self.run_dir / name, lambda stream: figure.savefig(stream, format="png", dpi=120))
        pyplot().close(figure)


# A metrics.csv cell may hold a client's name, which a client chose: read any length this process could write.
CSV_FIELD_LIMIT = 2**31 - 1


def _elapsed_before(rows: list[dict[str, Any]]) -> float:
    """The last kept row's elapsed_s, or 0 where there is none or it is not a finite, non-negative number."""
    value = rows[-1].get("elapsed_s") if rows else None
    return float(value) if isinstance(value, int | float) and math.isfinite(value) and value >= 0 else 0.0


def read_metrics(path: Path) -> list[dict[str, Any]]:
    """Rows of an existing metrics.csv (numbers parsed), so a resumed run appends instead of starting over;
    damaged rows are left out (:func:`read_metric_rows` says which)."""
    return read_metric_rows(path)[0]


def read_metric_rows(path: Path) -> tuple[list[dict[str, Any]], list[int]]:
    """(rows, line numbers of damaged rows): a row short of or beyond the header's columns, or without a
    whole round number, is damaged. A missing file has no rows."""
    if not path.is_file():
        return [], []
    csv.field_size_limit(max(csv.field_size_limit(), CSV_FIELD_LIMIT))
    rows, damaged = [], []
    try:
        with path.open(newline="", errors="replace") as stream:
            reader = csv.reader(stream)
            header = next(reader, [])
            for values in reader:
                row = {key: _parse(value) for key, value in zip(header, values) if value != ""}
                if len(values) != len(header) or not isinstance(row.get("round"), int):
                    damaged.append(reader.line_num)
                else:
                    rows.append(row)
    except csv.Error as error:
        raise ConfigError(f"{path}: not a readable metrics file ({error})") from None
    return rows, damaged


def _parse(value: str) -> Any:
    try:
        return int(value)
    except ValueError:
        try:
            return float(value)
        except ValueError:
            return value


def save_checkpoint(
    run_dir: Path,
    server_round: int,
    actor_vector: np.ndarray,
    critic_vector: np.ndarray,
    fingerprints: tuple[str, str],
    normalization: StateNormalization | None = None,
) -> Path:
    """The federated actor and critic after ``server_round`` (and the run's state normalization, so a resumed
    run uses the same numbers without asking the clients again); overwritten atomically each round."""
    path = run_dir / "checkpoints" / "latest.pt"
    payload: dict[str, Any] = {
        "round": server_round,
        "actor": torch.from_numpy(actor_vector.copy()),
        "critic": torch.from_numpy(critic_vector.copy()),
        "actor_fingerprint": fingerprints[0],
        "critic_fingerprint": fingerprints[1],
    }
    if normalization is not None:
        payload["observation_mean"] = torch.from_numpy(normalization.mean.copy())
        payload["observation_std"] = torch.from_numpy(normalization.std.copy())
    write_with(path, lambda stream: torch.save(payload, stream))
    return path


def export_policy(run_dir: Path, actor: Actor, normalization: StateNormalization | None = None) -> Path:
    """``policy.npz``: plain weight matrices, so numpy alone can run the policy (see docs/usage.md); with the
    run's state normalization, ``observation_mean`` and ``observation_std``, so it takes raw observations."""
    linear_layers = [m for m in actor.net if isinstance(m, torch.nn.Linear)]
    arrays: dict[str, Any] = {"max_action": np.array(actor.max_action, dtype=np.float32)}
    if normalization is not None:
        arrays["observation_mean"], arrays["observation_std"] = normalization.mean, normalization.std
    if not actor.bounds.symmetric:  # per-dimension bounds: a = center + half_range * tanh(x)
        arrays["action_low"] = actor.bounds.low.cpu().numpy().copy()
        arrays["action_high"] = actor.bounds.high.cpu().numpy().copy()
    for index, layer in enumerate(linear_layers):
        arrays[f"W{index}"] = layer.weight.detach().cpu().numpy().T.copy()
        arrays[f"b{index}"] = layer.bias.detach().cpu().numpy().copy()
    path = run_dir / "policy.npz"
    write_with(path, lambda stream: np.savez(stream, **arrays))
    return path


def numpy_policy(path: Path) -> Callable[[np.ndarray], np.ndarray]:
    """The loader docs/usage.md shows: (s - ``observation_mean``) / ``observation_std`` when the file has them,
    then a ReLU MLP + tanh scaled to the bounds (``action_low``/``action_high`` when the file has them, else
    +-``max_action``), numpy only."""
    weights = np.load(path)
    normalization = (
        StateNormalization(weights["observation_mean"], weights["observation_std"])
        if "observation_mean" in weights.files
        else None
    )
    layers = sum(1 for key in weights.files if key.startswith("W"))
    if "action_low" in weights.files:
        low, high = weights["action_low"], weights["action_high"]
        center, half_range = (high + low) / 2, (high - low) / 2
    else:
        center, half_range = np.float32(0), weights["max_action"]

    def act(observation: np.ndarray) -> np.ndarray:
        x = np.asarray(observation, dtype=np.float32) if normalization is None else normalization.apply(observation)
        for i in range(layers):
            x = x @ weights[f"W{i}"] + weights[f"b{i}"]
            x = np.maximum(x, 0) if i < layers - 1 else center + half_range * np.tanh(x)
        return x

    return act


# What torch.load raises on a truncated, empty or foreign file: EOF, a broken zip, unpickling, missing keys.
DAMAGED_FILE_ERRORS = (
    OSError,
    EOFError,
    RuntimeError,
    ValueError,
    TypeError,
    KeyError,
    AttributeError,
    IndexError,
    pickle.UnpicklingError,
)


def checkpoint_normalization(path: Path) -> StateNormalization | None:
    """The state normalization a checkpoint holds, or None (a run without one, or a checkpoint from before it)."""
    try:
        payload = torch.load(path, weights_only=True)
    except DAMAGED_FILE_ERRORS:
        return None  # load_checkpoint, which reads it first, says what is wrong with it
    if "observation_mean" not in payload:
        return None
    return StateNormalization(payload["observation_mean"].numpy(), payload["observation_std"].numpy())


def load_checkpoint(path: Path) -> tuple[int, np.ndarray, np.ndarray, tuple[str, str]]:
    try:
        payload = torch.load(path, weights_only=True)
        return (
            int(payload["round"]),
            payload["actor"].numpy(),
            payload["critic"].numpy(),
            (str(payload["actor_fingerprint"]), str(payload["critic_fingerprint"])),
        )
    except DAMAGED_FILE_ERRORS as error:
        raise ConfigError(
            f"{path}: not a readable checkpoint ({type(error).__name__}: "
            f"{' '.join(str(error).split())[:200]}); restore it, or start a new run"
        ) from None
