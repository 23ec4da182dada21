"""Environments stepping in worker processes while the learner updates (sim/learner overlap).

``VecEnv(env_fns, n_workers)`` splits the environments among worker processes (``n_workers=0``
steps them inline, for tests and exact determinism checks). ``step_async(actions)`` returns at
once; ``step_wait()`` returns ``(next_obs, rewards, terminated, truncated, final_obs, episodes)``
where finished environments are already reset (``next_obs`` is the new first observation and
``final_obs`` the real last one) and ``episodes`` lists ``(env_index, summary)`` for episodes that
ended, with the summed reward terms and the outcome.
"""

from __future__ import annotations

import multiprocessing as mp
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np


class _EnvRunner:
    """Steps a group of environments serially and summarises finished episodes."""

    def __init__(self, fns: Sequence[Callable[[], Any]], seeds: Sequence[int]) -> None:
        self.envs = [f() for f in fns]
        self.obs = [e.reset(seed=int(s))[0] for e, s in zip(self.envs, seeds, strict=True)]
        self._reset_sums()

    def _reset_sums(self, i: int | None = None) -> None:
        if i is None:
            self.sums = [dict() for _ in self.envs]
            self.steps = [0] * len(self.envs)
            self.rew = [0.0] * len(self.envs)
        else:
            self.sums[i], self.steps[i], self.rew[i] = {}, 0, 0.0

    def step(self, actions: np.ndarray):
        out_obs, rews, terms, truncs, finals, eps = [], [], [], [], [], []
        for i, (env, a) in enumerate(zip(self.envs, actions, strict=True)):
            o, r, term, trunc, info = env.step(a)
            self.steps[i] += 1
            self.rew[i] += float(r)
            for k, v in info.get("reward_terms", {}).items():
                self.sums[i][k] = self.sums[i].get(k, 0.0) + float(v)
            finals.append(o)
            if term or trunc:
                summary = {
                    "outcome": info.get("outcome") or ("timeout" if trunc else "unknown"),
                    "reward": self.rew[i],
                    "steps": self.steps[i],
                    "terms": dict(self.sums[i]),
                    "path_length_m": float(info.get("path_length_m", float("nan"))),
                    "travelled_m": float(info.get("travelled_m", float("nan"))),
                    "encounter": int(bool(info.get("encounter", False))),
                }
                eps.append((i, summary))
                o, _ = env.reset()
                self._reset_sums(i)
            out_obs.append(o)
            rews.append(r)
            terms.append(term)
            truncs.append(trunc)
        return out_obs, rews, terms, truncs, finals, eps

    def close(self) -> None:
        for e in self.envs:
            e.close()


def _worker(conn, fns, seeds) -> None:
    runner = _EnvRunner(fns, seeds)
    conn.send(runner.obs)
    try:
        while True:
            cmd, data = conn.recv()
            if cmd == "step":
                conn.send(runner.step(data))
            elif cmd == "close":
                break
    except (EOFError, OSError, KeyboardInterrupt):
        pass  # the learner went away (or was killed): stop quietly
    finally:
        runner.close()
        conn.close()


class VecEnv:
    """A batch of environments; see the module docstring."""

    def __init__(
        self, env_fns: Sequence[Callable[[], Any]], seeds: Sequence[int], n_workers: int = 1
    ) -> None:
        self.n = len(env_fns)
        self.n_workers = min(n_workers, self.n)
        if self.n_workers == 0:
            self._inline = _EnvRunner(env_fns, seeds)
            self.obs = np.asarray(self._inline.obs, np.float32)
            return
        ctx = mp.get_context("spawn")
        groups = np.array_split(np.arange(self.n), self.n_workers)
        self._groups = [list(g) for g in groups]
        self._conns, self._procs = [], []
        for g in self._groups:
            parent, child = ctx.Pipe()
            p = ctx.Process(
                target=_worker,
                args=(child, [env_fns[i] for i in g], [seeds[i] for i in g]),
                daemon=True,
            )
            p.start()
            child.close()
            self._conns.append(parent)
            self._procs.append(p)
        obs = []
        for c in self._conns:
            obs += c.recv()
        self.obs = np.asarray(obs, np.float32)

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions)
        if self.n_workers:
            for c, g in zip(self._conns, self._groups, strict=True):
                c.send(("step", self._actions[g]))

    def step_wait(self):
        if not self.n_workers:
            parts = [(list(range(self.n)), self._inline.step(self._actions))]
        else:
            parts = [(g, c.recv()) for c, g in zip(self._conns, self._groups, strict=True)]
        obs = np.zeros_like(self.obs)
        finals = np.zeros_like(self.obs)
        rew = np.zeros(self.n, np.float32)
        term = np.zeros(self.n, bool)
        trunc = np.zeros(self.n, bool)
        episodes = []
        for g, (o, r, te, tr, fi, eps) in parts:
            obs[g], rew[g], term[g], trunc[g], finals[g] = o, r, te, tr, fi
            episodes += [(g[i], s) for i, s in eps]
        self.obs = obs
        return obs, rew, term, trunc, finals, episodes

    def close(self) -> None:
        if not self.n_workers:
            self._inline.close()
            return
        for c in self._conns:
            try:
                c.send(("close", None))
            except (BrokenPipeError, OSError):
                pass
        for p in self._procs:
            p.join(timeout=5)
            if p.is_alive():
                p.terminate()
