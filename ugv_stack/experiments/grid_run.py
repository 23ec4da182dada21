"""Training, evaluation and the paper's table metrics for the DQN family on the crop grids.

:func:`train_grid` runs one variant on one map (the episode loop of the paper's Algorithm 1),
:func:`grid_metrics` turns its per-episode rows into the rows of the paper's table
``tab:performance_comparison_algorithms``, :func:`eval_greedy` scores the greedy policy after
training, and :func:`rollout` plays any policy table in the environment (the planners' too).

Metric definitions (episodes are numbered from 1; "success" = the episode reached G, which is
also its reward, so trailing reward = successes):

* ``converged_episode``: the paper's convergence, "consistently reaches the goal in all 100
  consecutive episodes": the first episode ``e`` such that episodes ``e-99 .. e`` all
  succeeded; None if that never happens.
* ``convergence_start_episode``: where the learning curve leaves the floor for good: the first
  episode ``e`` at which the trailing-100 success count is >= ``START_LEVEL`` (10, i.e. 10 %)
  and stays >= ``START_LEVEL`` at every later episode of the run; None otherwise. (The paper
  reads it off its figures; this is a precise version of that reading.)
* ``trailing_reward_final``: the sum of the last 100 episode rewards (successes out of 100):
  the paper's "Avg. Trailing Reward after 10k Episodes".
* ``max_moves``: the most moves in one training episode, the paper's "Maximum Exploration
  (Unsmoothened)". Capped by the environment's ``max_steps`` (the authors' code capped
  episodes at 50,000 moves instead, hence their 50,000 for D2QN on the 10x10).
* ``training_time_s``: wall time of the training loop [s] (environment, acting, updates;
  without evaluation).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from ugv_stack.experiments.dqn import DQNAgent, DQNConfig, ReplayBuffer
from ugv_stack.experiments.grid_planners import astar, success_probability
from ugv_stack.stats import trailing_sum

WINDOW = 100  # trailing window [episodes] (the paper's)
START_LEVEL = 10  # trailing-100 successes that mark the start of convergence
PROGRESS_EVERY = 50  # episodes between progress-bar updates
CHECK_EVERY = 100  # episodes between exact evaluations of the greedy policy
CHECKS_LAST = 10  # checkpoints averaged for ``greedy_success_checkpoints``


@dataclass
class GridTrainResult:
    """One training run: per-episode ``rows``, the trained agent and what it ran on."""

    rows: list[dict]
    agent: DQNAgent
    config: DQNConfig
    desc: list[str]
    slippery: bool
    max_steps: int
    seed: int
    total_steps: int
    wall_s: float
    extra: dict = field(default_factory=dict)

    @property
    def steps_per_s(self) -> float:
        return self.total_steps / max(self.wall_s, 1e-9)


def make_env(
    map_name: str | None = None,
    desc: Sequence[str] | None = None,
    slippery: bool = False,
    max_steps: int = 200,
):
    """A :class:`sim.grid.FarmGridEnv` (imported here: the env needs the ``sim`` extra)."""
    from sim.grid import FarmGridEnv

    return FarmGridEnv(map_name=map_name, desc=desc, is_slippery=slippery, max_steps=max_steps)


def train_grid(
    variant: str = "dqn",
    map_name: str | None = "8x8",
    desc: Sequence[str] | None = None,
    episodes: int | None = None,
    seed: int = 0,
    slippery: bool = False,
    progress: bool | Callable[[int], None] = False,
    max_steps: int = 200,
    config: DQNConfig | None = None,
    progress_position: int = 0,
    eval_every: int = CHECK_EVERY,
    stop: Callable[[], bool] | None = None,
) -> GridTrainResult:
    """Train ``variant`` ("dqn", "double", "dueling") on a paper map or a custom ``desc``.

    ``config`` defaults to the ``paper`` preset; ``episodes`` overrides its episode count.
    ``progress`` True shows a tqdm bar on stderr; a callable gets the episodes done so far.
    Rows: ``episode`` (from 1), ``reward``, ``steps`` (moves), ``outcome``, ``epsilon`` (used
    in that episode), ``wall_s`` (elapsed since the start of training [s], without the
    checkpoints). Every ``eval_every`` episodes (0 = never) the greedy policy's exact success
    probability is computed (:func:`success_probability`, about a millisecond) and kept in
    ``extra["checkpoints"]`` as (episode, probability): the greedy policy of a DQN can flip
    between updates, so the last ones say more than the single policy left at the end. One
    seed gives one result (torch and numpy are seeded; one torch thread). ``stop()``, if
    given, is asked before every episode; True raises KeyboardInterrupt (as a Ctrl-C would).
    """
    import torch

    torch.set_num_threads(1)
    base = config if config is not None else DQNConfig.preset("paper")
    cfg = DQNConfig(**{**base.to_dict(), "variant": variant})
    if episodes is not None:
        cfg.episodes = int(episodes)
    env = make_env(map_name, desc, slippery, max_steps)
    n_obs, n_act = env.observation_space.shape[0], int(env.action_space.n)
    agent = DQNAgent(n_obs, n_act, cfg, seed=seed)
    buf = ReplayBuffer(cfg.buffer_size, (n_obs,), np.uint8, seed=seed + 1)
    rng = np.random.default_rng(seed)
    bar, tick = None, None
    if progress is True:
        import sys

        from tqdm import tqdm

        bar = tqdm(
            total=cfg.episodes,
            unit="ep",
            desc=variant,
            file=sys.stderr,
            position=progress_position,
            dynamic_ncols=True,
            leave=True,
        )
    elif callable(progress):
        tick = progress

    rows: list[dict] = []
    checkpoints: list[tuple[int, float]] = []
    step, check_s = 0, 0.0
    env.reset(seed=seed)
    t0 = time.perf_counter()
    for ep in range(cfg.episodes):
        if stop is not None and stop():
            if bar is not None:
                bar.close()
            raise KeyboardInterrupt
        eps = cfg.epsilon(ep)
        obs, _ = env.reset()
        reward, moves, outcome = 0.0, 0, None
        while True:
            a = agent.act(obs, eps, rng)
            nxt, r, terminated, truncated, info = env.step(a)
            buf.add(obs, a, r, nxt, terminated)
            step += 1
            moves += 1
            reward += r
            if step >= cfg.learning_starts and step % cfg.train_frequency == 0:
                agent.update(buf.sample(cfg.batch_size))
            if step % cfg.target_update_steps == 0:
                agent.sync_target()
            obs = nxt
            if terminated or truncated:
                outcome = info["outcome"]
                break
        rows.append(
            {
                "episode": ep + 1,
                "reward": reward,
                "steps": moves,
                "outcome": outcome,
                "epsilon": eps,
                "wall_s": time.perf_counter() - t0 - check_s,
            }
        )
        if eval_every and (ep + 1) % eval_every == 0:
            t1 = time.perf_counter()
            table = greedy_table(agent, n_obs)
            p = success_probability(env.desc, table, slippery, max_steps)
            checkpoints.append((ep + 1, p))
            check_s += time.perf_counter() - t1
        if (ep + 1) % PROGRESS_EVERY == 0 or ep + 1 == cfg.episodes:
            done = ep + 1
            if bar is not None:
                bar.update(done - bar.n)
                bar.set_postfix(trail=int(sum(x["reward"] for x in rows[-WINDOW:])))
            if tick is not None:
                tick(done)
    wall = time.perf_counter() - t0 - check_s
    if bar is not None:
        bar.close()
    return GridTrainResult(
        rows,
        agent,
        cfg,
        list(env.desc),
        slippery,
        max_steps,
        seed,
        step,
        wall,
        {"checkpoints": checkpoints},
    )


# -- metrics ----------------------------------------------------------------------------------
def trailing_successes(rows: Sequence[dict], window: int = WINDOW) -> np.ndarray:
    """Trailing-``window`` reward sum at every episode (partial windows at the start)."""
    return trailing_sum([float(x["reward"]) for x in rows], window)


def grid_metrics(rows: Sequence[dict], window: int = WINDOW) -> dict:
    """The paper's table rows from per-episode rows (definitions in the module docstring)."""
    if not rows:
        return {
            "episodes": 0,
            "converged_episode": None,
            "convergence_start_episode": None,
            "trailing_reward_final": 0.0,
            "max_moves": 0,
            "training_time_s": 0.0,
            "total_moves": 0,
            "successes": 0,
        }
    success = np.array([x["outcome"] == "success" for x in rows])
    ep = np.array([int(x["episode"]) for x in rows])
    run = np.zeros(len(rows), dtype=np.int64)  # consecutive successes ending at each episode
    k = 0
    for i, s in enumerate(success):
        k = k + 1 if s else 0
        run[i] = k
    hit = np.flatnonzero(run >= window)
    converged = int(ep[hit[0]]) if len(hit) else None
    trail = trailing_successes(rows, window)
    below = np.flatnonzero(trail < START_LEVEL)
    if len(below) == 0:
        start = int(ep[0])
    elif below[-1] + 1 < len(rows):
        start = int(ep[below[-1] + 1])
    else:
        start = None
    return {
        "episodes": len(rows),
        "converged_episode": converged,
        "convergence_start_episode": start,
        "trailing_reward_final": float(sum(float(x["reward"]) for x in rows[-window:])),
        "max_moves": int(max(int(x["steps"]) for x in rows)),
        "training_time_s": float(rows[-1]["wall_s"]),
        "total_moves": int(sum(int(x["steps"]) for x in rows)),
        "successes": int(success.sum()),
    }


# -- evaluation -------------------------------------------------------------------------------
def greedy_table(agent: DQNAgent, n_states: int) -> np.ndarray:
    """The agent's greedy action at every cell index, (n,) ints (one forward pass)."""
    return agent.greedy(np.eye(n_states, dtype=np.float32)).astype(np.int8)


def rollout(
    desc: Sequence[str],
    policy: np.ndarray,
    slippery: bool,
    max_steps: int,
    episodes: int,
    seed: int,
) -> dict:
    """Play a policy table in the env: ``policy`` (n,) per cell or (T, n) per move and cell.

    Returns ``success_rate``, ``mean_moves_success`` (None without a success), ``episodes``
    and the outcome counts. A time-indexed policy that runs out of moves ends the episode as
    ``"plan_end"`` (an open-loop plan played to its end without reaching G).
    """
    env = make_env(desc=desc, slippery=slippery, max_steps=max_steps)
    pol = np.asarray(policy)
    env.reset(seed=seed)
    moves_ok, outcomes = [], {}
    for _ in range(episodes):
        cells, outcome = _play(env, pol)
        outcomes[outcome] = outcomes.get(outcome, 0) + 1
        if outcome == "success":
            moves_ok.append(len(cells) - 1)
    return {
        "episodes": episodes,
        "success_rate": len(moves_ok) / episodes,
        "mean_moves_success": float(np.mean(moves_ok)) if moves_ok else None,
        "outcomes": outcomes,
    }


def trace(
    desc: Sequence[str],
    policy: np.ndarray,
    slippery: bool,
    max_steps: int,
    seed: int,
    tries: int = 20,
) -> tuple[list[tuple[int, int]], str | None]:
    """One played episode's cells (with slips when ``slippery``) and its outcome.

    Plays up to ``tries`` seeded episodes and returns the first successful one (else the
    last): a picture of what the policy does, as the paper's "planned path" figures.
    """
    env = make_env(desc=desc, slippery=slippery, max_steps=max_steps)
    pol = np.asarray(policy)
    env.reset(seed=seed)
    cells, outcome = [], None
    for _ in range(tries):
        cells, outcome = _play(env, pol)
        if outcome == "success":
            break
    return cells, outcome


def _play(env, pol: np.ndarray) -> tuple[list[tuple[int, int]], str]:
    """One episode of the policy table ``pol`` ((n,) or (T, n)) in ``env`` from a fresh
    reset (the env's own random stream, seeded once by the caller): the cells visited and the
    outcome (``"plan_end"`` when a time-indexed table runs out of moves)."""
    env.reset()
    cells = [env.cell]
    while True:
        t = len(cells) - 1
        if pol.ndim == 2 and t >= pol.shape[0]:
            return cells, "plan_end"
        row = pol[t] if pol.ndim == 2 else pol
        _, _, terminated, truncated, info = env.step(int(row[env.index(env.cell)]))
        cells.append(env.cell)
        if terminated or truncated:
            return cells, info["outcome"]


def eval_greedy(result: GridTrainResult, episodes: int = 100, seed: int | None = None) -> dict:
    """Greedy (epsilon 0) evaluation of a trained agent.

    Plays ``episodes`` episodes (more than one matters only when slippery) and adds the exact
    success probability of the greedy policy (``exact_success``, dynamic programming over the
    transition model) and the A* shortest path length (``astar_moves``) to compare the moves.
    ``checkpoint_success`` is the mean exact success of the greedy policies at the last
    ``CHECKS_LAST`` training checkpoints (None without checkpoints): how often the greedy
    policy worked over the end of training rather than at its last update only.
    """
    desc, n = result.desc, len(result.desc) * len(result.desc[0])
    table = greedy_table(result.agent, n)
    seed = result.seed + 12_345 if seed is None else seed
    ev = rollout(desc, table, result.slippery, result.max_steps, episodes, seed)
    ev["exact_success"] = success_probability(desc, table, result.slippery, result.max_steps)
    ev["astar_moves"] = astar(desc).moves
    last = [p for _, p in result.extra.get("checkpoints", [])[-CHECKS_LAST:]]
    ev["checkpoint_success"] = float(np.mean(last)) if last else None
    ev["checkpoints_used"] = len(last)
    ev["policy"] = table.tolist()
    return ev
