"""``ugv-stack paper plane``: the 2-D plane environment, the paper's table metrics, a tiny run
through the command, determinism, and bad input."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import sim
from sim.plane import DEFAULT_ROUTES, SCENARIOS, FarmPlaneEnv, in_buffer, segment_hits_rect
from ugv_stack.cli import main
from ugv_stack.experiments import layouts
from ugv_stack.experiments.plane_run import aggregate, plane_metrics, trailing_mean, train_plane

sys.path.insert(0, str(Path(__file__).parent))
from interrupt_support import interrupt_when  # noqa: E402

TINY = {"hidden": [16, 16], "batch_size": 32, "learning_starts": 100}


def _empty(start, goal, **kw) -> FarmPlaneEnv:
    env = FarmPlaneEnv(obstacles=[], start=start, goal=goal, **kw)
    env.reset(seed=0)
    return env


# -- environment contract ---------------------------------------------------------------------
@pytest.mark.parametrize("scenario", SCENARIOS)
def test_env_passes_gymnasium_checker(scenario):
    check_env(FarmPlaneEnv(scenario), skip_render_check=True)
    check_env(FarmPlaneEnv(scenario, normalise=True), skip_render_check=True)
    env = gym.make(sim.PLANE_ENV_ID, scenario=scenario)
    obs, info = env.reset(seed=1)
    assert obs.dtype == np.float32 and obs.shape == (2,)
    np.testing.assert_array_equal(obs, np.float32(DEFAULT_ROUTES[scenario][0]))
    assert info["outcome"] is None


@pytest.mark.parametrize(
    "scenario, count, area, inside, outside",
    [  # rectangles and covered area of the authors' layouts; a point in and one out of them
        ("simple", 6, 78.0, (3.5, 13.0), (1.0, 1.0)),
        ("moderate", 7, 76.0, (10.5, 5.5), (1.0, 19.0)),
        ("complex", 7, 89.0, (2.5, 6.5), (19.0, 19.0)),
    ],
)
def test_layouts_have_their_known_obstacles(scenario, count, area, inside, outside):
    env = FarmPlaneEnv(scenario)
    assert len(env.obstacles) == count
    assert sum(w * h for _, _, w, h in env.obstacles) == pytest.approx(area)
    for x, y, w, h in env.obstacles:  # [x, y, width, height], inside the square
        assert w > 0 and h > 0 and 0 <= x and x + w <= 20 and 0 <= y and y + h <= 20
    assert any(in_buffer(inside, r, 0.0) for r in env.obstacles)
    assert not any(in_buffer(outside, r, 0.2) for r in env.obstacles)


def test_routes_lie_outside_every_buffer_and_bad_routes_are_refused():
    data = layouts()["continuous_2d"]
    buffer = data["obstacle_buffer"]
    assert buffer == 0.2
    for scenario in SCENARIOS:
        env = FarmPlaneEnv(scenario)
        for p in (env.start, env.goal):
            assert not any(in_buffer(p, r, buffer) for r in env.obstacles), (scenario, p)
    # the JSON's first pair does not fit the complex layout: the start is inside an obstacle
    pair = data["starts_goals_seen_in_code"][0]
    with pytest.raises(ValueError, match="within 0.2 of obstacle"):
        FarmPlaneEnv("complex", start=pair["start"], goal=pair["goal"])
    with pytest.raises(ValueError, match="unknown scenario"):
        FarmPlaneEnv("hard")
    with pytest.raises(ValueError, match="outside"):
        FarmPlaneEnv("simple", start=(25, 1))


def test_goal_gives_plus_five_only_and_terminates():
    env = _empty((5.0, 5.0), (6.0, 5.0))
    _, r, term, trunc, info = env.step(np.array([0.5, 0.0], np.float32))
    assert (term, trunc) == (True, False) and info["outcome"] == "success"
    assert r == 5.0 and info["reward_terms"]["goal"] == 5.0
    assert all(v == 0.0 for k, v in info["reward_terms"].items() if k != "goal")
    assert info["path_length"] == pytest.approx(0.5)


def test_zero_move_at_start_costs_step_distance_and_revisit():
    env = _empty((5.5, 5.5), (15.0, 15.0))
    _, r, term, trunc, info = env.step(np.zeros(2, np.float32))
    t = info["reward_terms"]
    assert t["distance"] == pytest.approx(-1.0)  # -d/d0 with d = d0
    assert t["step"] == -0.01 and t["revisit"] == -0.5  # still in the start's 1 x 1 cell
    assert t["obstacle"] == 0.0 and t["boundary"] == 0.0 and t["goal"] == 0.0
    assert r == pytest.approx(sum(t.values())) and not (term or trunc)


def test_revisit_fires_only_in_an_already_visited_cell():
    env = _empty((5.5, 5.5), (15.0, 15.0))
    assert env.step(np.array([1.0, 0.0]))[4]["reward_terms"]["revisit"] == 0.0  # cell (6, 5)
    assert env.step(np.array([0.2, 0.0]))[4]["reward_terms"]["revisit"] == -0.5  # still (6, 5)
    assert env.step(np.array([-1.0, 0.0]))[4]["reward_terms"]["revisit"] == -0.5  # back to (5, 5)
    env.reset()
    assert env.step(np.array([1.0, 0.0]))[4]["reward_terms"]["revisit"] == 0.0  # per episode


def test_boundary_penalty_within_0_3_and_position_is_clipped():
    env = _empty((0.5, 10.0), (10.0, 10.0))
    obs, _, _, _, info = env.step(np.array([-0.1, 0.0]))  # x = 0.4: not yet
    assert info["reward_terms"]["boundary"] == 0.0
    obs, _, _, _, info = env.step(np.array([-0.15, 0.0]))  # x = 0.25
    assert info["reward_terms"]["boundary"] == -1.0
    obs, _, _, _, info = env.step(np.array([-5.0, 3.0]))  # clipped to (-1, 1), then to x >= 0
    np.testing.assert_allclose(obs, [0.0, 11.0])
    assert info["path_length"] == pytest.approx(0.1 + 0.15 + np.hypot(0.25, 1.0))


def test_obstacle_buffer_penalty_and_blocked_move():
    rect = [10.0, 10.0, 2.0, 2.0]
    env = FarmPlaneEnv(obstacles=[rect], start=(9.5, 11.0), goal=(2.0, 2.0))
    env.reset()
    obs, _, _, _, info = env.step(np.array([0.35, 0.0]))  # x = 9.85: in the 0.2 buffer
    assert info["reward_terms"]["obstacle"] == -2.0 and not info["collided"]
    obs, _, _, _, info = env.step(np.array([1.0, 0.0]))  # into the rectangle: refused
    assert info["collided"] and info["reward_terms"]["obstacle"] == -2.0
    np.testing.assert_allclose(obs, [9.85, 11.0], atol=1e-6)
    assert info["reward_terms"]["revisit"] == -0.5  # it stayed in its cell
    far = FarmPlaneEnv(obstacles=[rect], start=(5.0, 11.0), goal=(2.0, 2.0))
    far.reset()
    assert far.step(np.array([1.0, 0.0]))[4]["reward_terms"]["obstacle"] == 0.0
    # the authors' behaviour: move through, only the penalty
    passing = FarmPlaneEnv(obstacles=[rect], start=(9.5, 11.0), goal=(2.0, 2.0), collision="pass")
    passing.reset()
    obs, _, _, _, info = passing.step(np.array([1.0, 0.0]))
    np.testing.assert_allclose(obs, [10.5, 11.0])
    assert info["reward_terms"]["obstacle"] == -2.0 and not info["collided"]


def test_a_move_cannot_jump_through_a_thin_obstacle():
    thin = [10.0, 10.0, 0.3, 5.0]
    assert segment_hits_rect((9.7, 12.0), (10.7, 12.0), thin)
    assert not segment_hits_rect((9.0, 9.0), (9.7, 9.7), thin)
    env = FarmPlaneEnv(obstacles=[thin], start=(9.7, 12.0), goal=(2.0, 2.0))
    env.reset()
    obs, _, _, _, info = env.step(np.array([1.0, 0.0]))  # both ends outside, segment crosses
    assert info["collided"]
    np.testing.assert_allclose(obs, [9.7, 12.0], atol=1e-6)


def test_timeout_after_100_steps_and_normalised_observation():
    env = _empty((5.5, 5.5), (15.0, 15.0), normalise=True)
    obs, _ = env.reset()
    np.testing.assert_allclose(obs, [-0.45, -0.45], atol=1e-6)
    for t in range(1, 101):
        _, _, term, trunc, info = env.step(np.zeros(2))
        assert not term and trunc == (t == 100)
    assert info["outcome"] == "timeout" and info["steps"] == 100


# -- metrics -------------------------------------------------------------------------------------
def _rows(outcomes_steps):
    return [
        {"episode": i + 1, "reward": -3.0 if s < 100 else -100.0, "steps": s, "outcome": o}
        for i, (o, s) in enumerate(outcomes_steps)
    ]


def test_metrics_on_synthetic_rows():
    spec = [("timeout", 100)] * 150 + [("success", 20)] * 200
    spec[259], spec[299] = ("timeout", 100), ("success", 30)  # episodes 260 and 300
    rows = _rows(spec)
    m = plane_metrics(rows, {"path_length": 21.5, "reached_goal": True, "steps": 18}, 60.0)
    # trailing-100 success reaches 50 % at episode 200 (successes 151..200)
    assert m["convergence_start_episode"] == 200
    # mean reward > -5 needs 98 successes in the window (97k > 9500): episode 248; steps < 30
    # needs 88. Check the criterion directly against the first episode it holds.
    rew = trailing_mean([r["reward"] for r in rows])
    stp = trailing_mean([r["steps"] for r in rows])
    ok = np.flatnonzero((rew > -5) & (stp < 30))
    assert m["converged_episode"] == ok[0] + 1 == 248
    # 150 episodes after the start; 260 timed out and 300 took 30 steps (not < 30)
    assert m["stability_counts"] == [148, 150] and m["stability"] == pytest.approx(148 / 150, 1e-4)
    assert m["path_length"] == 21.5 and m["reached_goal"] and m["training_time_s"] == 60.0


def test_metrics_none_when_never_and_windows_must_be_full():
    m = plane_metrics(_rows([("timeout", 100)] * 300))
    assert m["convergence_start_episode"] is None and m["converged_episode"] is None
    assert m["stability"] is None
    m = plane_metrics(_rows([("success", 10)] * 99))  # 99 < one full window
    assert m["convergence_start_episode"] is None and m["converged_episode"] is None
    m = plane_metrics(_rows([("success", 10)] * 100))
    assert m["convergence_start_episode"] == 100 == m["converged_episode"]
    assert m["stability"] is None  # no episode after the start
    rows = _rows([("success", 10)] * 100)
    missed = plane_metrics(rows, {"path_length": 3.25, "reached_goal": False, "steps": 100})
    assert missed["path_length"] is None and missed["greedy_path_length"] == 3.25
    hit = plane_metrics(rows, {"path_length": 20.5, "reached_goal": True, "steps": 25})
    assert hit["path_length"] == hit["greedy_path_length"] == 20.5
    assert aggregate([missed, hit])["path_length"] == {
        "values": [None, 20.5],
        "mean": 20.5,
        "n": 1,
        "none": 1,
    }
    agg = aggregate([{"converged_episode": 100}, {"converged_episode": None}, {}])
    assert agg["converged_episode"] == {
        "values": [100, None, None],
        "mean": 100.0,
        "n": 1,
        "none": 2,
    }


# -- training ------------------------------------------------------------------------------------
def test_paper_presets_match_the_papers_table():
    from ugv_stack.policy.ddpg import DDPGConfig
    from ugv_stack.policy.td3 import TD3Config

    table = layouts()["continuous_2d"]["paper_hyperparameters"]
    for cfg, want in (
        (DDPGConfig.preset("paper"), table["DDPG"]),
        (TD3Config.preset("paper"), table["TD3"]),
    ):
        got = {"actor_lr": cfg.actor_lr, "critic_lr": cfg.critic_lr, "tau": cfg.tau}
        got |= {"buffer": cfg.buffer_size, "batch": cfg.batch_size}
        got |= {k: getattr(cfg, k) for k in ("noise_clip", "policy_delay") if k in want}
        assert got == {k: v for k, v in want.items() if k != "noise"}


def test_same_seed_same_run(tmp_path):
    runs = [
        train_plane(
            "td3", "complex", 4, seed=3, preset="fast", out=tmp_path / str(k), overrides=TINY
        )
        for k in range(2)
    ]
    a, b = runs
    assert [r["reward"] for r in a.rows] == [r["reward"] for r in b.rows]
    assert a.greedy["path"] == b.greedy["path"] and a.updates > 0
    assert len(a.rows) == 4 and (tmp_path / "0" / "checkpoints" / "last.pt").is_file()


@pytest.mark.slow
def test_td3_learns_an_open_plane(tmp_path):
    """No obstacles, goal 5 units away (normalised observation): the greedy actor reaches it
    after 40 episodes, and at least half of the last ten episodes succeed."""
    env = {"obstacles": [], "start": [5.0, 10.0], "goal": [10.0, 10.0], "normalise": True}
    over = {"hidden": [64, 64], "learning_starts": 300, "updates_per_step": 1.0}
    run = train_plane("td3", "simple", 40, 0, "fast", tmp_path, overrides=over, env_kwargs=env)
    assert run.greedy["reached_goal"], run.greedy
    assert run.greedy["steps"] <= 15
    assert sum(r["outcome"] == "success" for r in run.rows[-10:]) >= 5


@pytest.mark.slow
def test_command_end_to_end_json_and_figures(tmp_path, capsys):
    out = tmp_path / "plane"
    argv = ["paper", "plane", "--scenario", "simple", "--episodes", "3", "--out", str(out)]
    argv += ["--set", "hidden=[32,32]", "--set", "learning_starts=200", "--workers", "2"]
    assert main([*argv, "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s == json.loads((out / "summary.json").read_text())
    assert s["runs"] == 2 and s["algos"] == ["td3", "ddpg"] and list(s["scenarios"]) == ["simple"]
    for algo in ("td3", "ddpg"):
        block = s["scenarios"]["simple"]["algos"][algo]
        (m,) = block["per_seed"]
        assert m["episodes"] == 3 and m["converged_episode"] is None
        assert m["greedy_path_length"] > 0 and m["speed"]["updates_per_s"] > 0
        assert m["greedy"]["path_length"] == m["greedy_path_length"]
        # the paper's path length is the path to the goal: none for an actor that missed it
        want = m["greedy_path_length"] if m["reached_goal"] else None
        assert m["path_length"] == want
        assert block["mean"]["converged_episode"] == {
            "values": [None],
            "mean": None,
            "n": 0,
            "none": 1,
        }
        assert (out / "simple" / algo / "seed0" / "metrics.csv").is_file()
    for kind in ("rewards", "steps", "paths"):
        assert (out / f"{kind}_simple.png").stat().st_size > 5000


@pytest.mark.parametrize(
    "extra, code, needle",
    [
        (["--scenario", "hard"], "exit", "invalid choice"),
        (["--preset", "slow"], "exit", "invalid choice"),
        (["--episodes", "0"], "exit", "--episodes"),
        (["--algos", "td3,sac"], 2, "--algos: unknown algorithm 'sac'"),
        (["--set", "nonsense=1"], 2, "no hyperparameter 'nonsense'"),
        (["--set", "tau=5"], 2, "--set tau: must be in (0, 1], got 5"),
        (["--set", "learning_starts=-5"], 2, "--set learning_starts: must be >= 0"),
        (["--algos", "td3", "--set", "expl_noise=-1"], 2, "--set expl_noise: must be >= 0"),
        (["--set", "batch_size=1.7"], 2, "--set batch_size: expected an integer, got 1.7"),
        (["--set", "actor_lr=true"], 2, "--set actor_lr: expected a number, got True"),
        (["--set", "hidden=[]"], 2, "--set hidden: expected a non-empty list"),
        (["--set", "n_envs=4"], 2, "--set n_envs: the plane trains one environment per run"),
        (
            [
                "--set",
                "buffer_size=1e12",
                "--scenario",
                "simple",
                "--workers",
                "1",
                "--no-progress",
            ],
            2,
            "--set buffer_size: 1000000000000 transitions do not fit in memory",
        ),
        (["--seed", "4294967296"], "exit", "--seed: must be an integer from 0 to 4294967295"),
        (["--seed", "4294967295", "--seeds", "2"], 2, "--seeds: the last seed"),
    ],
)
def test_bad_input_is_one_line_error(extra, code, needle, tmp_path, capsys):
    argv = ["paper", "plane", "--episodes", "2", "--out", str(tmp_path), *extra]
    if code == "exit":
        with pytest.raises(SystemExit) as e:
            main(argv)
        assert e.value.code == 2
    else:
        assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and " error: " in err[0] and needle in err[0], err
    assert not (tmp_path / "summary.json").exists()


@pytest.mark.slow
def test_ctrl_c_with_workers_stops_at_once_and_keeps_the_checkpoints(tmp_path):
    """Four jobs on two workers with a long budget: SIGINT (Ctrl-C, to the process group) once
    the first has started ends the command within seconds, exit 130, no traceback; the two
    running jobs keep their checkpoints and no further job starts."""
    out = tmp_path / "p"
    argv = ["paper", "plane", "--scenario", "simple", "--seeds", "2", "--workers", "2"]
    argv += ["--episodes", "3000", "--preset", "fast", "--no-progress", "--out", str(out)]
    argv += ["--set", "hidden=[16,16]", "--set", "learning_starts=100"]
    first = out / "simple" / "td3" / "seed0" / "config.json"
    rc, err, after = interrupt_when(argv, lambda _: first.is_file(), tmp_path)
    assert rc == 130, (rc, after, err)
    assert after < 20, (after, err)
    assert "Traceback" not in err and err.rstrip().endswith("ugv-stack: interrupted"), err
    started = sorted(p.parent.relative_to(out) for p in out.glob("*/*/*/config.json"))
    assert len(started) <= 2, started
    for job in started:
        assert (out / job / "checkpoints" / "last.pt").is_file(), job
    assert not (out / "summary.json").exists()
