"""``ugv-stack paper grid``: the crop-grid env, the planners, the DQN family and the command.

Tiers as Stable-Baselines3: env contract, planner and DP exactness on the paper's maps, the
networks' maths, learning on a tiny map, determinism, metrics on synthetic rows, the CLI's JSON
and its one-line errors.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env

import sim
from sim.grid import DOWN, LEFT, RIGHT, UP, FarmGridEnv, paper_map
from ugv_stack.cli import main
from ugv_stack.errors import UserError
from ugv_stack.experiments import grid_planners as gp
from ugv_stack.experiments import layouts
from ugv_stack.experiments.dqn import DQNAgent, DQNConfig, QNetwork, ReplayBuffer
from ugv_stack.experiments.grid_run import eval_greedy, grid_metrics, train_grid

sys.path.insert(0, str(Path(__file__).parent))
from interrupt_support import interrupt_when  # noqa: E402

TINY = ["SFFF", "FHFF", "FFFF", "FFFG"]  # 4x4, one crop; shortest path 6 moves
TINY_CFG = DQNConfig(epsilon_decay=0.98, target_update_steps=100, hidden=(32, 32))


# -- environment ------------------------------------------------------------------------------
def test_env_contract_and_registration():
    check_env(FarmGridEnv(map_name="8x8"), skip_render_check=True)
    check_env(FarmGridEnv(map_name="10x10", is_slippery=True), skip_render_check=True)
    env = gym.make(sim.GRID_ENV_ID, map_name="10x10")
    obs, info = env.reset(seed=0)
    assert obs.shape == (150,) and obs.dtype == np.float32 and obs.sum() == 1.0 and obs[0] == 1
    assert info["cell"] == (0, 0) and info["outcome"] is None
    obs, r, term, trunc, info = env.step(DOWN)
    assert obs[10] == 1.0 and info["cell"] == (1, 0) and not term and not trunc
    assert set(info) >= {"outcome", "reward_terms", "cell", "is_success"}
    assert info["reward_terms"] == {"goal": 0.0}


def test_crop_terminates_with_zero_and_goal_pays_one():
    env = FarmGridEnv(desc=["SH", "FG"])
    env.reset(seed=0)
    _, r, term, trunc, info = env.step(RIGHT)
    assert (r, term, trunc, info["outcome"]) == (0.0, True, False, "crop_contact")
    env.reset()
    env.step(DOWN)
    _, r, term, trunc, info = env.step(RIGHT)
    assert (r, term, info["outcome"], info["is_success"]) == (1.0, True, "success", True)
    assert info["reward_terms"] == {"goal": 1.0}


def test_border_bump_stays_and_timeout_truncates():
    env = FarmGridEnv(desc=["SF", "FG"], max_steps=3)
    env.reset(seed=0)
    for a in (LEFT, UP):
        _, r, term, trunc, info = env.step(a)
        assert info["cell"] == (0, 0) and r == 0.0 and not term and not trunc
    _, _, term, trunc, info = env.step(LEFT)
    assert not term and trunc and info["outcome"] == "timeout"


def test_slip_is_one_third_each_and_never_backwards():
    env = FarmGridEnv(desc=["FFF", "FSF", "FFG"], is_slippery=True)
    env.reset(seed=7)
    counts: dict[tuple[int, int], int] = {}
    n = 3000
    for _ in range(n):
        env.reset()
        _, _, _, _, info = env.step(UP)
        counts[info["cell"]] = counts.get(info["cell"], 0) + 1
    assert set(counts) == {(0, 1), (1, 0), (1, 2)}  # up, or left / right; never down
    for c in counts.values():
        assert abs(c / n - 1 / 3) < 0.03, counts


@pytest.mark.parametrize(
    "desc, needle",
    [
        (["SFF", "FG"], "not rectangular"),
        (["SFX", "FFG"], "'X'"),
        (["SFS", "FFG"], "exactly one S"),
        (["SFF", "FFF"], "exactly one G"),
        ([], "non-empty"),
    ],
)
def test_malformed_map_is_a_one_line_user_error(desc, needle):
    with pytest.raises(UserError) as e:
        FarmGridEnv(desc=desc)
    assert needle in str(e.value) and "\n" not in str(e.value)


@pytest.mark.parametrize(
    "name, shape, crops, goal",
    [("8x8", (8, 8), 12, (7, 7)), ("10x10", (15, 10), 29, (14, 9))],  # 10x10: 15 rows in code
)
def test_paper_maps_have_their_known_shape(name, shape, crops, goal):
    desc = paper_map(name)
    assert (len(desc), len(desc[0])) == shape and all(len(r) == shape[1] for r in desc)
    assert "".join(desc).count("H") == crops and "".join(desc).count("F") == (
        shape[0] * shape[1] - crops - 2
    )
    env = FarmGridEnv(map_name=name)
    assert (env.start, env.goal, env.n_states) == ((0, 0), goal, shape[0] * shape[1])
    if name == "8x8":  # three rows of four crop plants, two cells in from each side
        assert [r for r, row in enumerate(desc) if "H" in row] == [1, 3, 5]
        assert all(desc[r] == "FFHHHHFF" for r in (1, 3, 5))
    with pytest.raises(UserError, match="unknown grid map"):
        paper_map("9x9")


@pytest.mark.parametrize("slippery", [False, True])
def test_dp_transition_model_is_what_the_env_does(slippery):
    """For every cell and action of the 8x8, the env's next cells (set by hand, stepped 300
    seeded times when slippery) are the DP model's, with its probabilities (1/3 per slip
    direction, merged where two directions land in the same cell), within 4.5 sigma."""
    desc = paper_map("8x8")
    nxt, landing = gp.transition(desc, slippery)
    env = FarmGridEnv(desc=desc, is_slippery=slippery)
    env.reset(seed=11)
    n_draws = 300 if slippery else 1
    for i in range(env.n_states):
        cell = divmod(i, env.ncol)
        for a in range(4):
            want: dict[int, float] = {}
            for j in nxt[i, a]:
                want[int(j)] = want.get(int(j), 0.0) + 1 / nxt.shape[2]
            seen: dict[int, int] = {}
            for _ in range(n_draws):
                env.cell, env._steps = cell, 0
                obs, r, term, _, info = env.step(a)
                j = env.index(info["cell"])
                assert obs.argmax() == j and r == float(landing[j] == 1)
                assert term == (landing[j] != 0)
                seen[j] = seen.get(j, 0) + 1
            assert set(seen) == set(want), (cell, a, seen, want)
            for j, p in want.items():
                sigma = (p * (1 - p) / n_draws) ** 0.5
                assert abs(seen[j] / n_draws - p) <= 4.5 * sigma + 1e-12, (cell, a, seen, want)


# -- planners and dynamic programming ---------------------------------------------------------
@pytest.mark.parametrize("name, length", [("8x8", 14), ("10x10", 23)])
def test_astar_and_dijkstra_agree_on_the_optimum(name, length):
    desc = paper_map(name)
    a, d = gp.astar(desc), gp.dijkstra(desc)
    assert a.moves == d.moves == length
    assert d.expanded >= a.expanded
    for plan in (a, d):
        assert plan.path[0] == (0, 0) and desc[plan.path[-1][0]][plan.path[-1][1]] == "G"
        assert all(desc[r][c] != "H" for r, c in plan.path)
    # the plan's actions walk the env from S to G in exactly that many moves
    env = FarmGridEnv(desc=desc)
    env.reset(seed=0)
    for k, act in enumerate(gp.plan_actions(desc, a.path)):
        _, r, term, _, info = env.step(act)
        assert info["cell"] == a.path[k + 1]
    assert term and r == 1.0


def test_no_path_is_a_user_error():
    with pytest.raises(UserError, match="no path"):
        gp.astar(["SH", "HG"])


def test_dp_optimum_deterministic_and_slippery():
    desc = paper_map("8x8")
    assert gp.optimal_success(desc, False, 200).success == 1.0
    assert gp.optimal_success(desc, False, 14).success == 1.0  # exactly the shortest path
    assert gp.optimal_success(desc, False, 13).success == 0.0  # one move short
    opt = gp.optimal_success(desc, True, 200)
    assert 0.0 < opt.success < 1.0
    # the DP's own policy scores its value, and no baseline beats it
    assert gp.success_probability(desc, opt.policy, True) == pytest.approx(opt.success)
    replan = gp.success_probability(desc, gp.replan_policy(desc), True, 200)
    plan = gp.plan_actions(desc, gp.astar(desc).path)
    open_loop = gp.success_probability(desc, gp.open_loop_policy(desc, plan), True)
    assert open_loop < replan < opt.success
    assert gp.success_probability(desc, gp.open_loop_policy(desc, plan), False) == 1.0


# -- networks and buffer ----------------------------------------------------------------------
def test_dueling_head_is_v_plus_a_minus_mean_a():
    torch.manual_seed(0)
    net = QNetwork(16, 4, (8, 8), dueling=True)
    x = torch.rand(5, 16)
    z = net.trunk(x)
    v, adv = net.value(z), net.advantage(z)
    expected = v + adv - adv.mean(dim=1, keepdim=True)
    q = net(x)
    assert torch.allclose(q, expected)
    assert torch.allclose((q - v).mean(dim=1), torch.zeros(5), atol=1e-6)


def test_double_target_uses_online_argmax_and_target_values():
    cfg = DQNConfig(variant="double", gamma=0.5, hidden=(8,))
    ag = DQNAgent(4, 3, cfg, seed=0)
    with torch.no_grad():  # make the two networks disagree
        for p in ag.q_target.parameters():
            p.add_(torch.randn_like(p))
    nxt = torch.eye(4)
    rew, term = torch.tensor([1.0, 0.0, 0.0, 0.0]), torch.tensor([0.0, 0.0, 1.0, 0.0])
    a_star = ag.q(nxt).argmax(dim=1)
    want = rew + 0.5 * (1 - term) * ag.q_target(nxt)[torch.arange(4), a_star]
    assert torch.allclose(ag.td_target(rew, nxt, term), want.detach())
    ag.cfg = DQNConfig(variant="dqn", gamma=0.5, hidden=(8,))
    want_dqn = rew + 0.5 * (1 - term) * ag.q_target(nxt).max(dim=1).values
    assert torch.allclose(ag.td_target(rew, nxt, term), want_dqn.detach())


def test_replay_buffer_wraps_and_samples_floats():
    buf = ReplayBuffer(5, (3,), np.uint8, seed=0)
    for i in range(7):
        buf.add(np.eye(3)[i % 3], i % 4, float(i), np.eye(3)[(i + 1) % 3], i == 6)
    assert len(buf) == 5 and buf.pos == 2
    assert sorted(buf.rew.tolist()) == [2.0, 3.0, 4.0, 5.0, 6.0]
    b = buf.sample(8)
    assert b["obs"].dtype == torch.float32 and b["obs"].shape == (8, 3)
    assert set(b["act"].tolist()) <= {0, 1, 2, 3}


def test_paper_preset_is_the_papers_table():
    hp = layouts()["grid_paper_hyperparameters"]
    cfg = DQNConfig.preset("paper")
    assert cfg.learning_rate == hp["learning_rate"] and cfg.gamma == hp["gamma"]
    assert cfg.epsilon_decay == hp["epsilon_decay"] and cfg.epsilon_min == hp["epsilon_min"]
    assert cfg.buffer_size == hp["replay_size"] and cfg.batch_size == hp["batch_size"]
    assert cfg.target_update_steps == hp["target_update_steps"]
    assert cfg.episodes == hp["episodes"] and len(cfg.hidden) == 2
    assert cfg.epsilon(0) == 1.0 and cfg.epsilon(1) == pytest.approx(0.995)
    assert cfg.epsilon(5000) == 0.01
    with pytest.raises(ValueError):
        DQNConfig(variant="rainbow")


# -- learning and determinism -----------------------------------------------------------------
@pytest.mark.slow
@pytest.mark.parametrize("variant", ["dqn", "double", "dueling"])
def test_each_variant_learns_a_tiny_map(variant):
    res = train_grid(variant, desc=TINY, episodes=200, seed=0, config=TINY_CFG, max_steps=50)
    ev = eval_greedy(res, episodes=1)
    assert ev["success_rate"] == 1.0 and ev["exact_success"] == 1.0
    assert ev["mean_moves_success"] == gp.astar(TINY).moves == 6
    assert grid_metrics(res.rows)["trailing_reward_final"] >= 70


def test_same_seed_same_rows():
    def rows(seed):
        r = train_grid("dueling", desc=TINY, episodes=30, seed=seed, config=TINY_CFG)
        return [{k: v for k, v in x.items() if k != "wall_s"} for x in r.rows], r.total_steps

    a, b = rows(3), rows(3)
    assert a == b
    assert rows(4) != a


# -- metrics ----------------------------------------------------------------------------------
def _rows(outcomes, steps=None):
    steps = steps or [10] * len(outcomes)
    return [
        {
            "episode": i + 1,
            "reward": 1.0 if o == "success" else 0.0,
            "steps": s,
            "outcome": o,
            "epsilon": 0.5,
            "wall_s": 0.1 * (i + 1),
        }
        for i, (o, s) in enumerate(zip(outcomes, steps, strict=True))
    ]


def test_metrics_on_synthetic_rows():
    out = ["crop_contact"] * 50 + ["success"] * 99 + ["timeout"] + ["success"] * 120
    steps = [10] * 50 + [14] * 99 + [200] + [14] * 120
    m = grid_metrics(_rows(out, steps))
    assert m["converged_episode"] == 250  # the 100th success in a row after the timeout at 150
    assert m["convergence_start_episode"] == 60  # 10 successes in the trailing 100, for good
    assert m["trailing_reward_final"] == 100.0
    assert m["max_moves"] == 200 and m["episodes"] == 270 and m["successes"] == 219
    assert m["training_time_s"] == pytest.approx(27.0)
    never = grid_metrics(_rows(["success"] * 99 + ["crop_contact"] * 5))
    assert never["converged_episode"] is None and never["trailing_reward_final"] == 95.0
    assert never["convergence_start_episode"] == 10
    dip = grid_metrics(_rows(["success"] * 20 + ["crop_contact"] * 100))
    assert dip["convergence_start_episode"] is None  # fell below 10 again: not started for good


# -- the command ------------------------------------------------------------------------------
def test_cli_json_shape_and_files(tmp_path, capsys):
    out = tmp_path / "g"
    argv = ["paper", "grid", "--episodes", "50", "--algos", "dqn,astar", "--json"]
    rc = main([*argv, "--out", str(out), "--eval-episodes", "3"])
    assert rc == 0
    s = json.loads(capsys.readouterr().out)
    assert s["map"] == "8x8" and s["episodes"] == 50 and not s["slippery"]
    assert set(s["results"]) == {"dqn", "astar"}
    dqn, astar = s["results"]["dqn"], s["results"]["astar"]
    assert dqn["metrics"]["episodes"] == 50 and dqn["eval"]["episodes"] == 3
    assert set(dqn["metrics"]) >= {
        "converged_episode",
        "convergence_start_episode",
        "trailing_reward_final",
        "max_moves",
        "training_time_s",
    }
    assert astar["path_moves"] == 14 and astar["expanded"] > 0 and astar["plan_time_us"] > 0
    assert astar["eval"]["success_rate"] == 1.0
    assert s["reference"]["optimum"]["eval"]["exact_success"] == 1.0
    for f in s["files"]:
        assert (out / f).stat().st_size > 0
    assert {"trailing_reward.png", "moves.png", "paths.png", "metrics_dqn.csv"} <= set(s["files"])
    assert json.loads((out / "summary.json").read_text())["results"]["astar"]["path_moves"] == 14
    assert len((out / "metrics_dqn.csv").read_text().splitlines()) == 51


def test_cli_table_with_slippery_references(tmp_path, capsys):
    rc = main(
        ["paper", "grid", "--algos", "astar,dijkstra", "--slippery", "--no-progress"]
        + ["--out", str(tmp_path), "--eval-episodes", "5"]
    )
    assert rc == 0
    text = capsys.readouterr().out
    for needle in ("A*", "Dijkstra", "A*-replan", "DP optimum", "Expanded nodes"):
        assert needle in text, needle
    (row,) = [line for line in text.splitlines() if line.startswith("Expanded nodes")]
    # columns A*, Dijkstra, A*-replan, DP optimum; Dijkstra expands 52 of the 8x8's cells
    assert row.split()[2:] == [str(gp.astar(paper_map("8x8")).expanded), "52", "-", "-"], row


def test_planners_exact_success_honours_max_steps(tmp_path, capsys):
    """The 8x8 plan is 14 moves: with --max-steps 10 the episode ends first, so the played
    and the exact success are both 0; with 14 moves both are 1."""

    def planners(max_steps: int) -> dict:
        argv = ["paper", "grid", "--algos", "astar,dijkstra", "--json", "--eval-episodes", "2"]
        argv += ["--max-steps", str(max_steps), "--out", str(tmp_path / str(max_steps))]
        assert main(argv) == 0
        return json.loads(capsys.readouterr().out)["results"]

    for name, r in planners(10).items():
        assert r["path_moves"] == 14
        assert r["eval"]["success_rate"] == 0.0 and r["eval"]["exact_success"] == 0.0, name
        assert r["eval"]["outcomes"] == {"timeout": 2}
    for name, r in planners(14).items():
        assert r["eval"]["success_rate"] == 1.0 and r["eval"]["exact_success"] == 1.0, name


@pytest.mark.parametrize(
    "argv, needles",
    [
        (["--map", "9x9"], ["--map", "invalid choice"]),
        (["--max-steps", "50001"], ["--max-steps", "from 1 to 50000"]),
        (["--max-steps", "0"], ["--max-steps", "from 1 to 50000"]),
        (["--seed", str(2**32)], ["--seed", "from 0 to 4294967295"]),
        (["--seed", "-1"], ["--seed", "from 0 to 4294967295"]),
        (["--algos", "dqn,ppo"], ["--algos", "'ppo'"]),
        (["--episodes", "0"], ["--episodes", ">= 1"]),
    ],
)
def test_cli_errors_are_one_line(argv, needles, capsys):
    with pytest.raises(SystemExit) as e:
        main(["paper", "grid", *argv])
    assert e.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    for n in needles:
        assert n in err, (n, err)


@pytest.mark.slow
def test_cli_workers_give_the_same_runs_as_one_process(tmp_path, capsys):
    def run(workers: int) -> dict:
        argv = ["paper", "grid", "--episodes", "10", "--algos", "dqn,dueling", "--json"]
        argv += ["--eval-episodes", "1"]
        rc = main([*argv, "--workers", str(workers), "--out", str(tmp_path / str(workers))])
        assert rc == 0
        res = json.loads(capsys.readouterr().out)["results"]
        return {
            k: ({m: v for m, v in r["metrics"].items() if m != "training_time_s"}, r["eval"])
            for k, r in res.items()
        }

    assert run(2) == run(1)


@pytest.mark.slow
@pytest.mark.parametrize("whole_group", [True, False], ids=["ctrl-c", "main-only"])
def test_ctrl_c_with_workers_stops_at_once(tmp_path, whole_group):
    """Three learners on two workers with a long budget: SIGINT once the first has started
    ends the command within seconds, exit 130, no traceback, and the third never starts."""
    argv = ["paper", "grid", "--algos", "dqn,double,dueling", "--workers", "2"]
    argv += ["--episodes", "100000", "--out", str(tmp_path / "g")]
    rc, err, after = interrupt_when(argv, lambda e: "%|" in e, tmp_path, whole_group=whole_group)
    assert rc == 130, (rc, after, err)
    assert after < 20, (after, err)
    assert "Traceback" not in err and err.rstrip().endswith("ugv-stack: interrupted"), err
    assert "dueling" not in err  # the third learner's bar never appeared
    assert not (tmp_path / "g" / "summary.json").exists()
