"""The TurtleBot simulator (appendix "Simulator Design"), its behaviour policies and the trajectory plot."""

from __future__ import annotations

import importlib.util
import math
import sys

import gymnasium
import numpy as np
import pytest

import common.tasks.turtlebot.env as tb
from common.tasks.turtlebot.behaviours import (
    BEHAVIOUR_LEVELS,
    behaviour_stats,
    make_behaviour,
    run_episode,
)
from common.tasks.turtlebot.env import (
    BEAM_ANGLES,
    DT,
    N_BEAMS,
    OMEGA_MAX,
    V_MAX,
    Scene,
    TurtleBotNavEnv,
    bresenham,
    disc_lidar_scan,
    disc_occupancy,
    lidar_scan,
    navigation_reward,
    wrap_angle,
)
from common.tasks.turtlebot.plot import plot_trajectories, rollout_path

pytestmark = pytest.mark.xdist_group("test_turtlebot")  # one pytest worker: its tests share the behaviour statistics

# ------------------------------------------------------------------------------------------ kinematics


def test_straight_step_moves_along_heading():
    np.testing.assert_allclose(
        TurtleBotNavEnv.kinematics(np.array([0.0, 0.0, 0.0]), 0.2, 0.0, dt=0.25), [0.05, 0.0, 0.0]
    )
    np.testing.assert_allclose(TurtleBotNavEnv.kinematics(np.array([0.0, 0.0, 0.0]), 0.2, 0.0), [0.2 * DT, 0.0, 0.0])


def test_turning_step_moves_along_old_heading_then_turns():
    # x += Δt v cos θ_t = 0, y += 0.25 · 0.1 · 1, θ += 0.25 · 1.0
    pose = TurtleBotNavEnv.kinematics(np.array([1.0, 2.0, math.pi / 2]), 0.1, 1.0, dt=0.25)
    np.testing.assert_allclose(pose, [1.0, 2.025, math.pi / 2 + 0.25], atol=1e-12)


def test_heading_wraps_past_pi():
    pose = TurtleBotNavEnv.kinematics(np.array([0.0, 0.0, 3.0]), 0.0, 2.0, dt=0.25)  # 3.0 + 0.5 -> 3.5 - 2π
    np.testing.assert_allclose(pose[2], 3.5 - 2 * math.pi)


def test_wrap_angle_half_open_interval():
    assert wrap_angle(math.pi) == pytest.approx(math.pi)
    assert wrap_angle(-math.pi) == pytest.approx(math.pi)
    assert wrap_angle(1.5 * math.pi) == pytest.approx(-0.5 * math.pi)
    wrapped = wrap_angle(np.array([math.pi, -math.pi, 2.5 * math.pi]))
    np.testing.assert_allclose(wrapped, [math.pi, math.pi, 0.5 * math.pi])


def test_action_scaling_to_burger_limits():
    assert TurtleBotNavEnv.scale_action(np.array([1.0, 1.0])) == pytest.approx((V_MAX, OMEGA_MAX))
    assert TurtleBotNavEnv.scale_action(np.array([-1.0, -1.0])) == pytest.approx((0.0, -OMEGA_MAX))
    assert TurtleBotNavEnv.scale_action(np.array([0.0, 0.5])) == pytest.approx((V_MAX / 2, OMEGA_MAX / 2))
    assert TurtleBotNavEnv.scale_action(np.array([7.0, -3.0])) == pytest.approx((V_MAX, -OMEGA_MAX))  # clipped


def test_env_step_applies_scaled_action():
    env = TurtleBotNavEnv(scene=Scene(start=(0.0, 0.0, 0.0), goal=(1.5, 0.0), obstacle=None))
    env.reset()
    env.step(np.array([1.0, 0.0]))
    np.testing.assert_allclose(env.pose, [DT * V_MAX, 0.0, 0.0])
    env.step(np.array([-1.0, 1.0]))  # stop and turn left at full rate
    np.testing.assert_allclose(env.pose, [DT * V_MAX, 0.0, DT * OMEGA_MAX])


# ------------------------------------------------------------------------------------------ Bresenham


@pytest.mark.parametrize(
    ("line", "expected"),
    [
        ((0, 0, 3, 0), [(0, 0), (1, 0), (2, 0), (3, 0)]),  # horizontal
        ((0, 0, 0, -2), [(0, 0), (0, -1), (0, -2)]),  # vertical, negative direction
        ((0, 0, 3, 3), [(0, 0), (1, 1), (2, 2), (3, 3)]),  # diagonal
        ((0, 0, 5, 2), [(0, 0), (1, 0), (2, 1), (3, 1), (4, 2), (5, 2)]),  # shallow: y = 0.4 x rounded
        ((0, 0, 2, 5), [(0, 0), (0, 1), (1, 2), (1, 3), (2, 4), (2, 5)]),  # steep
        ((5, 2, 0, 0), [(5, 2), (4, 2), (3, 1), (2, 1), (1, 0), (0, 0)]),  # shallow, negative direction
        ((0, 0, -3, 1), [(0, 0), (-1, 0), (-2, 1), (-3, 1)]),  # second octant: y = -x/3 rounded
        ((2, 3, 2, 3), [(2, 3)]),  # a single cell
    ],
)
def test_bresenham_hand_worked(line, expected):
    assert bresenham(*line) == expected


def test_bresenham_properties_all_octants():
    rng = np.random.default_rng(0)
    for x0, y0, x1, y1 in rng.integers(-9, 10, size=(200, 4)):
        cells = bresenham(int(x0), int(y0), int(x1), int(y1))
        assert cells[0] == (x0, y0) and cells[-1] == (x1, y1)
        assert len(cells) == max(abs(x1 - x0), abs(y1 - y0)) + 1
        steps = np.diff(np.asarray(cells), axis=0)
        assert np.all(np.abs(steps) <= 1) and np.all(np.abs(steps).sum(axis=1) >= 1)  # 8-connected, no repeats
        # every cell lies within half a cell of the ideal line along the minor axis
        if abs(x1 - x0) >= abs(y1 - y0) and x1 != x0:
            for x, y in cells:
                assert abs(y - (y0 + (y1 - y0) * (x - x0) / (x1 - x0))) <= 0.5 + 1e-9
        elif y1 != y0:
            for x, y in cells:
                assert abs(x - (x0 + (x1 - x0) * (y - y0) / (y1 - y0))) <= 0.5 + 1e-9


# ---------------------------------------------------------------------------------------------- LIDAR


def test_lidar_counts_on_tiny_grid():
    grid = np.zeros((7, 7), dtype=bool)
    grid[5, 3] = True  # two cells to the right of the robot at (3, 3)
    grid[4, 4] = True  # the first diagonal cell up-right
    grid[3, 0] = True  # three cells down
    angles = np.array([0.0, math.pi / 4, math.pi / 2, math.pi, -math.pi / 2])
    # right: (4,3) free, (5,3) hit -> 1; up-right: end rint(3 cos 45°) = 2, (4,4) hit -> 0;
    # up: (3,4..6) free -> 3; left: (0..2,3) free -> 3; down: (3,2), (3,1) free, (3,0) hit -> 2
    np.testing.assert_array_equal(lidar_scan(grid, (3, 3), angles, 3), [1, 0, 3, 3, 2])


def test_lidar_free_beams_and_edge_cases():
    grid = np.zeros((7, 7), dtype=bool)
    np.testing.assert_array_equal(lidar_scan(grid, (3, 3), np.array([math.pi / 4]), 3), [2])  # diagonal max count
    np.testing.assert_array_equal(lidar_scan(grid, (0, 0), np.array([math.pi]), 3), [3])  # outside the grid: free
    grid[3, 3] = True
    np.testing.assert_array_equal(lidar_scan(grid, (3, 3), np.array([0.0, math.pi]), 3), [0, 0])  # inside an obstacle


def test_disc_lidar_matches_grid_lidar():
    rng = np.random.default_rng(1)
    for _ in range(100):
        pose = (rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(-math.pi, math.pi))
        disc = (rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(0.05, 0.3))
        counts, _ = disc_lidar_scan(pose, disc)
        cell = (math.floor(pose[0] / tb.CELL_SIZE), math.floor(pose[1] / tb.CELL_SIZE))
        grid = disc_occupancy(cell, tb.LIDAR_RANGE_CELLS, disc)
        reference = lidar_scan(grid, (tb.LIDAR_RANGE_CELLS,) * 2, BEAM_ANGLES + pose[2], tb.LIDAR_RANGE_CELLS)
        np.testing.assert_array_equal(counts, reference)


def test_lidar_sees_obstacle_ahead_at_its_distance():
    # Disc surface 0.5 m ahead: the front beam reads about 0.5 m, the rear beam the full range.
    counts, max_counts = disc_lidar_scan((0.01, 0.01, 0.0), (0.66, 0.01, 0.15))
    fraction = counts / max_counts
    assert fraction[0] * tb.LIDAR_RANGE == pytest.approx(0.5, abs=2 * tb.CELL_SIZE)
    assert fraction[N_BEAMS // 2] == 1.0


# --------------------------------------------------------------------------------------------- reward

FREE = np.ones(N_BEAMS)


def test_reward_goal_branch_wins():
    assert navigation_reward((1.09, 0.91, 2.0), (1.0, 1.0), FREE, collided=True, out_of_bounds=True) == 100.0
    assert navigation_reward((1.11, 1.0, 0.0), (1.0, 1.0), FREE, collided=True, out_of_bounds=False) == -100.0


def test_reward_boundary_then_collision():
    assert navigation_reward((5.0, 0.0, 0.0), (1.0, 1.0), FREE, collided=True, out_of_bounds=True) == -10.0
    assert navigation_reward((0.5, 0.5, 0.0), (1.0, 1.0), FREE, collided=True, out_of_bounds=False) == -100.0


def test_reward_shaping_hand_computed():
    # d = √2, θ_g = π/4, c.t.e. = √2 sin(π/4) = 1, a.t.e. = 2, h.e. = π/4; all beams free -> +0.5
    expected = -(1.0 + 2.0 + math.pi / 4) + 0.5
    reward = navigation_reward((0.0, 0.0, 0.0), (1.0, 1.0), FREE, collided=False, out_of_bounds=False)
    assert reward == pytest.approx(expected)
    half = np.r_[np.zeros(N_BEAMS // 2), np.ones(N_BEAMS // 2)]  # mean 0.5 -> +0.25
    reward = navigation_reward((0.0, 0.0, 0.0), (1.0, 1.0), half, collided=False, out_of_bounds=False)
    assert reward == pytest.approx(expected - 0.25)


def test_reward_heading_error_penalised_both_ways():
    left = navigation_reward((0.0, 0.0, 0.0), (1.0, 1.0), FREE, collided=False, out_of_bounds=False)
    right = navigation_reward((0.0, 0.0, 0.0), (1.0, -1.0), FREE, collided=False, out_of_bounds=False)
    assert left == pytest.approx(right)
    facing = navigation_reward((0.0, 0.0, math.pi / 4), (1.0, 1.0), FREE, collided=False, out_of_bounds=False)
    assert facing == pytest.approx(-2.0 + 0.5)  # only a.t.e. left


# ------------------------------------------------------------------------------------------ episodes


def _run_constant(env, action, limit=200):
    for _ in range(limit):
        observation, reward, terminated, truncated, info = env.step(np.asarray(action))
        if terminated or truncated:
            return reward, terminated, truncated, info
    raise AssertionError("episode did not end")


def test_episode_ends_at_goal():
    env = TurtleBotNavEnv(scene=Scene(start=(0.0, 0.0, 0.0), goal=(0.3, 0.0), obstacle=None))
    env.reset()
    reward, terminated, truncated, info = _run_constant(env, [1.0, 0.0])
    assert (reward, terminated, truncated) == (100.0, True, False)
    assert info == {"is_success": True, "out_of_bounds": False, "is_collision": False}
    assert env.steps == math.ceil((0.3 - tb.GOAL_THRESHOLD) / (V_MAX * DT) - 1e-9)  # first step within 0.1 of 0.3


def test_episode_ends_at_collision():
    env = TurtleBotNavEnv(scene=Scene(start=(0.0, 0.0, 0.0), goal=(1.5, 0.0), obstacle=(0.6, 0.0)))
    env.reset()
    reward, terminated, truncated, info = _run_constant(env, [1.0, 0.0])
    assert (reward, terminated, truncated) == (-100.0, True, False)
    assert info["is_collision"] and not info["is_success"] and not info["out_of_bounds"]
    assert env.pose[0] > 0.6 - 0.15 - tb.ROBOT_RADIUS - DT * V_MAX


def test_episode_ends_out_of_bounds():
    env = TurtleBotNavEnv(scene=Scene(start=(0.0, 0.0, 0.0), goal=(0.0, 0.5), obstacle=None))
    env.reset()
    reward, terminated, truncated, info = _run_constant(env, [1.0, 0.0])  # x boundary at +1 m
    assert (reward, terminated, truncated) == (-10.0, True, False)
    assert info["out_of_bounds"] and not info["is_collision"]
    assert 1.0 < env.pose[0] <= 1.0 + DT * V_MAX


def test_episode_truncates_at_step_limit():
    env = TurtleBotNavEnv(scene=Scene(start=(0.0, 0.0, 0.0), goal=(1.0, 0.0), obstacle=None), max_steps=5)
    env.reset()
    for step in range(5):
        _, reward, terminated, truncated, info = env.step(np.array([-1.0, 0.0]))  # stand still
        assert not terminated and truncated == (step == 4)
    assert reward == pytest.approx(-(0.0 + 1.0 + 0.0) + 0.5)
    assert not any(info.values())


def test_observation_layout():
    env = TurtleBotNavEnv(scene=Scene(start=(0.0, 0.0, 0.0), goal=(1.0, 1.0), obstacle=(0.0, -0.5)))
    observation, _ = env.reset()
    assert observation.dtype == np.float32 and observation.shape == (3 + N_BEAMS,)
    expected_head = [math.sqrt(2) / tb.DISTANCE_SCALE, math.sin(math.pi / 4), math.cos(math.pi / 4)]
    np.testing.assert_allclose(observation[:3], expected_head, rtol=1e-6)
    lidar = observation[3:]
    right = int(np.argmin(np.abs(wrap_angle(BEAM_ANGLES + math.pi / 2))))  # the beam pointing at -90°
    assert lidar[right] == pytest.approx(0.35 / tb.LIDAR_RANGE, abs=0.06)  # surface 0.35 m away
    assert lidar[0] == 1.0


def test_rollouts_stay_in_observation_space():
    env = gymnasium.make(tb.ENV_ID)
    env.reset(seed=0)
    env.action_space.seed(0)
    for _ in range(300):
        observation, _, terminated, truncated, _ = env.step(env.action_space.sample())
        assert env.observation_space.contains(observation)
        if terminated or truncated:
            env.reset()


def test_seeding_is_deterministic():
    first, second, other = TurtleBotNavEnv(), TurtleBotNavEnv(), TurtleBotNavEnv()
    np.testing.assert_array_equal(first.reset(seed=3)[0], second.reset(seed=3)[0])
    assert first.scene == second.scene
    other.reset(seed=4)
    assert other.scene != first.scene
    for env in (first, second):
        env.step(np.array([0.5, 0.2]))
    np.testing.assert_array_equal(first.pose, second.pose)


def test_reset_options_fix_the_scene():
    scene = Scene(start=(0.5, 0.5, 1.0), goal=(1.5, 1.0), obstacle=(1.0, 0.75))
    env = TurtleBotNavEnv()
    env.reset(seed=0, options={"scene": scene})
    assert env.scene == scene
    np.testing.assert_array_equal(env.pose, scene.start)
    env.reset()
    assert env.scene != scene  # the option holds for one episode only


def test_sampled_scenes_put_obstacle_in_the_way_often_but_never_on_start_or_goal():
    rng = np.random.default_rng(0)
    in_way = []
    for _ in range(500):
        scene = tb.sample_scene(rng)
        start, goal, obstacle = np.array(scene.start[:2]), np.array(scene.goal), np.array(scene.obstacle)
        clearance = scene.obstacle_radius + tb.ROBOT_RADIUS
        assert np.linalg.norm(obstacle - start) > clearance and np.linalg.norm(obstacle - goal) > clearance
        u = (goal - start) / np.linalg.norm(goal - start)
        in_way.append(abs(u[0] * (obstacle - start)[1] - u[1] * (obstacle - start)[0]) < clearance)
    assert 0.6 < np.mean(in_way) < 0.8


def test_registration_survives_reimport(monkeypatch):
    # a second copy of the module, so that this test does not swap the classes other tests hold
    spec = importlib.util.spec_from_file_location("reimported_turtlebot_env", tb.__file__)
    module = importlib.util.module_from_spec(spec)
    monkeypatch.setitem(sys.modules, spec.name, module)
    spec.loader.exec_module(module)
    env = gymnasium.make(tb.ENV_ID)
    assert env.spec.max_episode_steps == tb.MAX_EPISODE_STEPS
    assert env.observation_space.shape == (3 + N_BEAMS,)


# ---------------------------------------------------------------------------------------- behaviours


def test_unknown_behaviour_lists_valid_levels():
    with pytest.raises(ValueError, match="expert"):
        make_behaviour("novice", np.random.default_rng(0))


def test_behaviour_actions_in_action_space():
    env = TurtleBotNavEnv()
    for level in BEHAVIOUR_LEVELS:
        policy = make_behaviour(level, np.random.default_rng(0))
        observation, _ = env.reset(seed=1)
        policy.reset()
        for _ in range(20):
            action = policy(observation)
            assert action.shape == (2,) and action.dtype == np.float32 and np.all(np.abs(action) <= 1.0)
            observation, _, terminated, truncated, _ = env.step(action)
            if terminated or truncated:
                break


def _scene_rates(level: str, along: float, lateral: float, episodes: int = 15) -> tuple[float, float]:
    """Success and collision rates with the obstacle at (along, lateral) of random start-goal segments. The
    controller's own failure mode, under light action noise (0.1): the datasets' wider noise (ACTION_NOISE_STD)
    blurs it on purpose; the random-scene statistics below use that."""
    rng = np.random.default_rng(7)
    env, policy = TurtleBotNavEnv(), make_behaviour(level, rng, noise_std=0.1)
    results = []
    for _ in range(episodes):
        base = tb.sample_scene(rng)
        scene = Scene.on_segment(base.start, base.goal, along, lateral)
        results.append(run_episode(env, policy, options={"scene": scene}))
    return float(np.mean([r["is_success"] for r in results])), float(np.mean([r["is_collision"] for r in results]))


@pytest.fixture(scope="module")
def random_scene_stats():
    return {level: behaviour_stats(level, episodes=40, seed=11) for level in BEHAVIOUR_LEVELS}


def test_expert_reaches_goal_without_collisions(random_scene_stats):
    assert random_scene_stats["expert"]["success_rate"] >= 0.9
    assert random_scene_stats["expert"]["collision_rate"] <= 0.05


def test_behaviours_are_ordered_by_expertise(random_scene_stats):
    collisions = [random_scene_stats[level]["collision_rate"] for level in BEHAVIOUR_LEVELS]
    returns = [random_scene_stats[level]["mean_return"] for level in BEHAVIOUR_LEVELS]
    assert collisions[0] >= 0.5 and collisions[0] > collisions[3] + 0.4  # collides whenever in the way
    assert collisions[0] > collisions[1] > collisions[3] and collisions[0] > collisions[2] > collisions[3]
    assert returns[0] < min(returns[1], returns[2]) and max(returns[1], returns[2]) < returns[3]


def test_collides_drives_into_obstacle_in_the_way():
    assert _scene_rates("collides", 0.5, 0.0)[1] == 1.0
    assert _scene_rates("collides", 0.5, 0.6)[0] >= 0.9  # but reaches the goal when nothing is in the way


def test_fixed_avoid_only_avoids_its_tuned_position():
    assert _scene_rates("fixed-avoid", 0.5, 0.0)[0] >= 0.9  # the midpoint it was tuned for
    assert _scene_rates("fixed-avoid", 0.35, 0.1)[1] >= 0.8  # elsewhere: on its detour


def test_partial_avoid_only_avoids_obstacles_on_its_right():
    assert _scene_rates("partial-avoid", 0.5, -0.1)[0] >= 0.9
    assert _scene_rates("partial-avoid", 0.5, 0.2)[1] >= 0.8
    assert _scene_rates("expert", 0.5, 0.2)[0] >= 0.9  # the same scenes are solvable


def test_behaviour_stats_deterministic():
    assert behaviour_stats("expert", episodes=3, seed=5) == behaviour_stats("expert", episodes=3, seed=5)


# ---------------------------------------------------------------------------------------------- plot


def test_plot_writes_png_atomically(tmp_path):
    scene = Scene.on_segment((0.0, 0.0, 0.0), (1.3, 0.0), 0.5, 0.0)
    policies = {level: make_behaviour(level, np.random.default_rng(0)) for level in BEHAVIOUR_LEVELS}
    policies["stand-still"] = lambda observation: np.array([-1.0, 0.0], dtype=np.float32)
    target = tmp_path / "plots" / "trajectories.png"
    plot_trajectories(scene, policies, target)
    assert target.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert [p.name for p in target.parent.iterdir()] == ["trajectories.png"]  # no temp file left behind
    path = rollout_path({"scene": scene}, policies["expert"])
    assert path.ndim == 2 and path.shape[1] == 2
    np.testing.assert_allclose(path[0], [0.0, 0.0])
    assert np.all(np.abs(path[-1] - scene.goal) <= tb.GOAL_THRESHOLD)


def test_compared_runs_plot_draws_each_finished_run(tmp_path):
    import yaml

    from common.algorithm.learner import ModelSpec
    from common.runs.compare import plot_compared_runs
    from common.runs.config import ConfigError
    from common.runs.recorder import export_policy

    spec = ModelSpec(TurtleBotNavEnv().observation_space.shape[0], 2, 1.0, (8, 8))
    run_dirs = []
    for algorithm in ("fedora", "centralized"):
        run_dir = tmp_path / algorithm
        run_dir.mkdir()
        (run_dir / "config.yaml").write_text(yaml.safe_dump({"task": "turtlebot", "algorithm": algorithm, "seed": 3}))
        export_policy(run_dir, spec.actor())
        run_dirs.append(run_dir)
    labels = plot_compared_runs(run_dirs, tmp_path / "compared.png")
    assert labels == ["learned: fedora (seed 3)", "learned: centralized (seed 3)"]
    assert (tmp_path / "compared.png").read_bytes()[:4] == b"\x89PNG"
    (run_dirs[1] / "config.yaml").write_text(yaml.safe_dump({"task": "pendulum"}))
    with pytest.raises(ConfigError, match="config.yaml: field 'task' = 'pendulum'"):
        plot_compared_runs(run_dirs, tmp_path / "other.png")
    with pytest.raises(ConfigError, match="not a finished run"):
        plot_compared_runs([tmp_path], tmp_path / "other.png")
