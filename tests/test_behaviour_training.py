"""Behaviour training's files: snapshot rollouts (medium-replay and buffer refills), the export to behaviours/,
and (with the `train` extra) a tiny TQC run that resumes from local and from committed state. Every file is
written by the test itself."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from common.data.transitions import DatasetError
from common.tasks.mujoco.levels import collect_episodes
from common.tasks.mujoco.policies import ACTOR_FORMAT, build_actor_mlp, load_behaviour_policy
from common.tasks.mujoco.replay import rollout_snapshots, snapshot_schedule
from fedora_tools import behaviour_training
from fedora_tools.behaviour_training import export_behaviours, read_evaluations, select_medium

OBS_DIM, ACT_DIM = 11, 3  # Hopper-v5's


def snapshot(step: int, mean_bias: float = 0.0, log_std: float = -1.0, seed: int = 0) -> dict:
    """A snapshot payload as training writes it; ``mean_bias`` pushes every action towards one bound."""
    torch.manual_seed(seed)
    net = build_actor_mlp(OBS_DIM, ACT_DIM, [8, 8])
    with torch.no_grad():
        net[-2].bias.fill_(mean_bias)
        if mean_bias:
            net[-2].weight.zero_()
    head = torch.nn.Linear(8, ACT_DIM)
    with torch.no_grad():
        head.weight.zero_()
        head.bias.fill_(log_std)
    return {
        "format": ACTOR_FORMAT,
        "env_id": "Hopper-v5",
        "obs_dim": OBS_DIM,
        "action_dim": ACT_DIM,
        "hidden_sizes": [8, 8],
        "action_low": [-1.0] * ACT_DIM,
        "action_high": [1.0] * ACT_DIM,
        "state_dict": net.state_dict(),
        "log_std_head": head.state_dict(),
        "num_timesteps": step,
    }


def write_snapshots(directory: Path, payloads: dict[int, dict]) -> None:
    directory.mkdir(parents=True, exist_ok=True)
    for step, payload in payloads.items():
        torch.save(payload, directory / f"step{step}.pt")


def test_rollout_follows_the_snapshot_schedule(tmp_path):
    # uniform before step 100, then snapshot 100 (actions near -1), from step 200 snapshot 200 (near +1)
    write_snapshots(
        tmp_path, {100: snapshot(100, mean_bias=-5.0, log_std=-10), 200: snapshot(200, mean_bias=5.0, log_std=-10)}
    )
    schedule = snapshot_schedule(tmp_path, 300)
    assert [step for step, _ in schedule] == [100, 200] and snapshot_schedule(tmp_path, 200)[-1][0] == 100
    arrays = rollout_snapshots("Hopper-v5", schedule, 300, learning_starts=100, seed=3)
    assert {len(a) for a in arrays.values()} == {300} and arrays["observations"].shape == (300, OBS_DIM)
    assert np.abs(arrays["actions"][:100]).max() < 1 and np.abs(arrays["actions"][:100]).mean() < 0.7
    np.testing.assert_allclose(arrays["actions"][100:200], -1.0, atol=1e-3)
    np.testing.assert_allclose(arrays["actions"][200:], 1.0, atol=1e-3)
    # a step's next observation is the next row's observation unless the episode ended there
    inner = arrays["dones"][:-1] == 0
    np.testing.assert_array_equal(arrays["next_observations"][:-1][inner], arrays["observations"][1:][inner])
    assert np.all(arrays["timeouts"] <= arrays["dones"])
    again = rollout_snapshots("Hopper-v5", schedule, 300, learning_starts=100, seed=3)
    for name, values in arrays.items():
        np.testing.assert_array_equal(values, again[name], err_msg=name)


def test_rollout_needs_a_snapshot_by_the_first_learned_step(tmp_path):
    write_snapshots(tmp_path, {200: snapshot(200)})
    with pytest.raises(DatasetError, match="none taken by step 100"):
        rollout_snapshots("Hopper-v5", snapshot_schedule(tmp_path, 300), 300, learning_starts=100)
    torch.save({k: v for k, v in snapshot(100).items() if k != "log_std_head"}, tmp_path / "step100.pt")
    with pytest.raises(DatasetError, match="step100.pt: snapshot has no log_std_head"):
        rollout_snapshots("Hopper-v5", snapshot_schedule(tmp_path, 300), 300, learning_starts=100)


def write_run(run_dir: Path, returns: dict[int, float], best: int) -> None:
    """A training run's committed files, as :mod:`fedora_tools.behaviour_training` writes them."""
    write_snapshots(run_dir / "actors", {step: snapshot(step, seed=step) for step in returns})
    torch.save(snapshot(best, seed=best), run_dir / "actors" / "best.pt")
    config = {**behaviour_training.BehaviourTrainingConfig(env_id="Hopper-v5").__dict__, "learning_starts": 100}
    (run_dir / "run.json").write_text(
        json.dumps(
            {
                "config": config,
                "algorithm": "TQC (sbx-rl)",
                "command": "x",
                "versions": {},
                "checkpoint_step": max(returns),
            }
        )
    )
    (run_dir / "evaluations.jsonl").write_text(
        "".join(
            json.dumps({"step": step, "return_mean": value, "return_std": 0.0}) + "\n"
            for step, value in returns.items()
        )
    )


def test_export_writes_levels_and_a_medium_replay_that_builds(tmp_path, monkeypatch):
    run_dir, out = tmp_path / "run", tmp_path / "behaviours"
    write_run(run_dir, {100: 5.0, 200: 40.0, 300: 400.0, 400: 50.0}, best=400)
    monkeypatch.setitem(behaviour_training.EXPERT_RETURN_TARGETS, "Hopper-v5", -1e9)  # any actor is "expert"
    monkeypatch.setattr(behaviour_training, "MEDIUM_CANDIDATES", 1)  # one medium candidate re-measured
    measured = iter([np.full(2, 120.0), np.full(2, 40.0)])  # expert, then the one medium candidate
    monkeypatch.setattr(behaviour_training, "_measure", lambda path, env_id, episodes: next(measured))
    written = {
        p.relative_to(out / "Hopper-v5").as_posix()
        for p in export_behaviours("Hopper-v5", run_dir, out, eval_episodes=2, random_episodes=2)
    }
    assert written == {
        "random.json",
        "expert.pt",
        "expert.json",
        "medium.pt",
        "medium.json",
        "medium-replay/step100.pt",
        "medium-replay.json",
    }
    medium = json.loads((out / "Hopper-v5/medium.json").read_text())
    assert medium["env_steps"] == 200 and medium["return_mean"] == 40.0 and medium["algorithm"] == "TQC (sbx-rl)"
    assert (out / "Hopper-v5/medium.pt").read_bytes() == (run_dir / "actors/step200.pt").read_bytes()
    assert (out / "Hopper-v5/medium-replay/step100.pt").read_bytes() == (run_dir / "actors/step100.pt").read_bytes()
    replay = json.loads((out / "Hopper-v5/medium-replay.json").read_text())
    assert replay["env_steps"] == 200 and replay["snapshots"] == ["step100.pt"]
    episodes = collect_episodes("Hopper-v5", "medium-replay", 0, behaviours_dir=out, progress=False)
    assert sum(len(e["rewards"]) for e in episodes) == 200
    assert load_behaviour_policy("Hopper-v5", "expert", out)(np.zeros((2, OBS_DIM))).shape == (2, ACT_DIM)


def test_medium_comes_from_the_runs_final_ascent(tmp_path, monkeypatch):
    # An early local optimum at the medium level (100), a dip (200, 300), the final ascent (400-600), the expert
    # (700) and a collapse after it (800).
    returns = {100: 100.0, 200: 20.0, 300: 30.0, 400: 90.0, 500: 130.0, 600: 105.0, 700: 300.0, 800: 100.0}
    write_run(tmp_path / "dip", returns, best=700)
    # A run that learns steadily: its medium is the first near the target.
    steady = {100: 20.0, 200: 60.0, 300: 90.0, 400: 120.0, 500: 200.0}
    write_run(tmp_path / "steady", steady, best=500)
    runs = {"dip": returns, "steady": steady}  # fresh episodes measure what training did: <run>/actors/step<N>.pt
    monkeypatch.setattr(
        behaviour_training,
        "_measure",
        lambda path, env_id, episodes: np.full(episodes, runs[path.parent.parent.name][int(path.stem[4:])]),
    )
    step, measured = select_medium(tmp_path / "dip", "Hopper-v5", 100.0, episodes=2, before_step=700)
    assert (step, measured.mean()) == (600, 105.0)  # not 100's 100.0: the run fell back below 2/3 of it after
    assert select_medium(tmp_path / "steady", "Hopper-v5", 66.0, episodes=2, before_step=500)[0] == 200
    # Every evaluation before the expert below the dip: the nearest of all snapshots before it.
    assert select_medium(tmp_path / "dip", "Hopper-v5", 1000.0, episodes=2, before_step=700)[0] == 500


def test_medium_replay_manifest_must_match_its_snapshots(tmp_path):
    (tmp_path / "Hopper-v5").mkdir()
    with pytest.raises(DatasetError, match="medium-replay.json: no medium-replay for Hopper-v5"):
        collect_episodes("Hopper-v5", "medium-replay", 0, behaviours_dir=tmp_path)
    write_snapshots(tmp_path / "Hopper-v5/medium-replay", {100: snapshot(100)})
    manifest = {"env_steps": 150, "learning_starts": 100, "snapshots": ["step100.pt", "step120.pt"]}
    (tmp_path / "Hopper-v5/medium-replay.json").write_text(json.dumps(manifest))
    with pytest.raises(DatasetError, match="field 'snapshots' lists"):
        collect_episodes("Hopper-v5", "medium-replay", 0, behaviours_dir=tmp_path)
    (tmp_path / "Hopper-v5/medium-replay.json").write_text(json.dumps({"env_steps": 150}))
    with pytest.raises(DatasetError, match="missing field 'learning_starts'"):
        collect_episodes("Hopper-v5", "medium-replay", 0, behaviours_dir=tmp_path)


def test_tqc_training_resumes_and_exports_the_deterministic_actor(tmp_path):
    pytest.importorskip("sbx", reason="the `train` extra (sbx-rl, JAX) is not installed: pip install -e '.[train]'")
    import gymnasium
    import jax.numpy as jnp

    from fedora_tools.behaviour_training import BehaviourTrainingConfig, export_actor, read_state, train_behaviour

    config = BehaviourTrainingConfig(
        env_id="Hopper-v5",
        total_steps=300,
        learning_starts=100,
        batch_size=32,
        hidden_sizes=(16, 16),
        n_quantiles=5,
        eval_every=100,
        checkpoint_every=100,
        eval_episodes=2,
        snapshot_every=100,
    )
    run_dir, local_dir = tmp_path / "committed", tmp_path / "local"
    train_behaviour(config, run_dir, local_dir, progress=False)
    assert read_state(run_dir)["checkpoint_step"] == 300 and (local_dir / "buffer.npz").is_file()
    schedule = snapshot_schedule(run_dir / "actors", 10**9)
    assert [p.name for _, p in schedule] == ["step100.pt", "step200.pt", "step300.pt"]

    config.total_steps = 400  # resume on the same machine: the local buffer
    train_behaviour(config, run_dir, local_dir, progress=False)
    (local_dir / "buffer.npz").unlink()
    config.total_steps = 500  # resume from committed state alone: the buffer is refilled from the snapshots
    train_behaviour(config, run_dir, local_dir, progress=False)
    state = read_state(run_dir)
    assert state["checkpoint_step"] == 500 and [r["step"] for r in state["resumes"]] == [300, 400]
    assert state["resumes"][1]["how"].startswith("buffer refilled")
    assert [e["step"] for e in read_evaluations(run_dir)] == [100, 200, 300, 400, 500]

    # the exported torch actor is TQC's deterministic action, tanh(mean)
    model = behaviour_training.make_model(config, gymnasium.make("Hopper-v5"))
    assert behaviour_training.restore_learner(model, run_dir / "learner.msgpack") == 500
    observations = np.random.default_rng(0).standard_normal((4, OBS_DIM)).astype(np.float32)
    actor_state = model.policy.actor_state
    expected = np.asarray(actor_state.apply_fn(actor_state.params, jnp.asarray(observations)).mode())
    act = behaviour_training.actor_from_payload(export_actor(model, "Hopper-v5"))
    np.testing.assert_allclose(act(observations), expected, atol=1e-5)
