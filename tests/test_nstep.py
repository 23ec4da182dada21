"""n-step returns (``--set n_step=N``): the adder's sums, episode ends, the learner's target."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
import torch

sys.path.insert(0, str(Path(__file__).parent))
from toy_env import TOY as TOY_TRAIN  # noqa: E402
from toy_env import PointGoal, evaluate  # noqa: E402

from ugv_stack.errors import UserError  # noqa: E402
from ugv_stack.policy.buffer import NStepAdder, ReplayBuffer  # noqa: E402
from ugv_stack.policy.td3 import TD3, TD3Config  # noqa: E402
from ugv_stack.policy.train import Trainer, TrainSpec, load_checkpoint  # noqa: E402

G = 0.9


def _stream(adder, rows):
    """Feed one environment's steps: rows of (obs id, reward, term, trunc); next obs = id + 1."""
    for k, r, te, tr in rows:
        adder.add(
            np.array([[k]], np.float32),
            np.array([[k / 10]], np.float32),
            np.array([r], np.float32),
            np.array([[k + 1]], np.float32),
            np.array([te]),
            np.array([tr]),
        )


def _rows(buf):
    n = buf.size
    return [
        (int(buf.obs[i, 0]), float(buf.rew[i, 0]), int(buf.next_obs[i, 0]), buf.done[i, 0],
         float(buf.disc[i, 0]))
        for i in range(n)
    ]  # fmt: skip


def test_three_step_sums_and_a_termination_flush():
    buf = ReplayBuffer(100, 1, 1, discounted=True)
    adder = NStepAdder(buf, 1, 3, G)
    _stream(adder, [(0, 1.0, False, False), (1, 2.0, False, False), (2, 4.0, False, False)])
    assert _rows(buf) == [(0, pytest.approx(1 + G * 2 + G**2 * 4), 3, 0.0, pytest.approx(G**3))]
    _stream(adder, [(3, 8.0, True, False)])  # terminates: the last 3 starts are flushed
    rows = _rows(buf)[1:]
    assert [r[0] for r in rows] == [1, 2, 3]
    assert rows[0][1] == pytest.approx(2 + G * 4 + G**2 * 8)
    assert rows[1][1] == pytest.approx(4 + G * 8)
    assert rows[2][1] == pytest.approx(8)
    assert all(r[2] == 4 and r[3] == 1.0 for r in rows)  # the final observation, done
    assert [r[4] for r in rows] == pytest.approx([G**3, G**2, G])
    # a new episode starts with an empty window
    _stream(adder, [(10, 1.0, False, False)])
    assert buf.size == 4


def test_a_truncation_bootstraps_from_the_final_observation():
    buf = ReplayBuffer(100, 1, 1, discounted=True)
    adder = NStepAdder(buf, 1, 5, G)
    _stream(adder, [(0, 1.0, False, False), (1, 1.0, False, True)])
    assert _rows(buf) == [
        (0, pytest.approx(1 + G), 2, 0.0, pytest.approx(G**2)),
        (1, pytest.approx(1.0), 2, 0.0, pytest.approx(G)),
    ]


def test_environments_keep_separate_windows():
    buf = ReplayBuffer(100, 1, 1, discounted=True)
    adder = NStepAdder(buf, 2, 2, G)
    for t in range(3):
        adder.add(
            np.array([[t], [100 + t]], np.float32),
            np.zeros((2, 1), np.float32),
            np.array([1.0, 10.0], np.float32),
            np.array([[t + 1], [101 + t]], np.float32),
            np.array([False, False]),
            np.array([False, False]),
        )
    starts = sorted(int(o) for o in buf.obs[: buf.size, 0])
    assert starts == [0, 1, 100, 101]
    n = buf.size
    rew = {int(o): float(r) for o, r in zip(buf.obs[:n, 0], buf.rew[:n, 0], strict=True)}
    assert rew[0] == pytest.approx(1 + G) and rew[100] == pytest.approx(10 + 10 * G)


def test_buffer_refuses_a_missing_or_unexpected_discount(tmp_path):
    plain = ReplayBuffer(10, 1, 1)
    with pytest.raises(ValueError, match="disc"):
        plain.add(np.zeros((1, 1)), np.zeros((1, 1)), [0.0], np.zeros((1, 1)), [0.0], [0.9])
    disc = ReplayBuffer(10, 1, 1, discounted=True)
    with pytest.raises(ValueError, match="disc"):
        disc.add(np.zeros((1, 1)), np.zeros((1, 1)), [0.0], np.zeros((1, 1)), [0.0])
    plain.add(np.zeros((1, 1)), np.zeros((1, 1)), [0.0], np.zeros((1, 1)), [0.0])
    plain.save(tmp_path / "b.npz")
    with pytest.raises(ValueError, match="one-step|n-step"):
        disc.load(tmp_path / "b.npz")
    with pytest.raises(ValueError, match="n must be"):
        NStepAdder(disc, 1, 0, G)


def test_the_target_uses_each_transition_s_discount():
    """One critic step on a batch whose disc is 0 fits the reward alone, as done = 1 would."""
    cfg = TD3Config(hidden=(16, 16), batch_size=8, reward_scale=1.0, critic_lr=0.0)
    agent = TD3(3, 2, cfg, seed=0)
    b = {
        "obs": torch.zeros(8, 3),
        "act": torch.zeros(8, 2),
        "rew": torch.ones(8, 1),
        "next_obs": torch.ones(8, 3),
        "done": torch.zeros(8, 1),
    }
    with torch.no_grad():
        q1, q2 = (c(b["obs"], b["act"]) for c in (agent.critic1, agent.critic2))
        fit_reward = float(((q1 - 1.0) ** 2).mean() + ((q2 - 1.0) ** 2).mean())
    loss_zero = agent.update(dict(b, disc=torch.zeros(8, 1)))["critic_loss"]
    assert loss_zero == pytest.approx(fit_reward, rel=1e-5)
    loss_done = agent.update(dict(b, done=torch.ones(8, 1)))["critic_loss"]
    assert loss_done == pytest.approx(loss_zero, rel=1e-5)


TOY = dict(TOY_TRAIN, n_step=3)


def _trainer(tmp_path, steps, **kw):
    spec = TrainSpec(
        n_workers=0, algo=kw.pop("algo", "td3"), mode="static", seed=1,
        out=str(tmp_path / "run"), steps=steps, overrides=dict(TOY), **kw,
    )  # fmt: skip
    return Trainer(spec, env_fns=[lambda: PointGoal(4)], progress=False)


@pytest.mark.slow
@pytest.mark.parametrize("algo", ["td3", "ddpg"])
def test_three_step_returns_learn_the_toy_task(tmp_path, algo):
    tr = _trainer(tmp_path, 3000, algo=algo)
    tr.run()
    assert tr.buffer.disc is not None and np.all(tr.buffer.disc[: tr.buffer.size] > 0)
    score = evaluate(lambda o: tr.agent.act(o[None], 0.0, np.random.default_rng(0))[0])
    assert score > 0.0, score  # a good policy: about +1; random about -15


def test_resume_keeps_n_step_and_its_buffer(tmp_path):
    tr = _trainer(tmp_path, 400, save_buffer=True)
    ck = tr.run()
    assert load_checkpoint(ck)["config"]["n_step"] == 3
    spec = TrainSpec(resume=str(ck), steps=500, out=str(tmp_path / "run"), n_workers=0)
    tr2 = Trainer(spec, env_fns=[lambda: PointGoal(4)], progress=False)
    assert tr2.cfg.n_step == 3 and tr2.buffer.size == tr.buffer.size
    assert np.array_equal(tr2.buffer.disc[: tr.buffer.size], tr.buffer.disc[: tr.buffer.size])


@pytest.mark.parametrize("bad", [0, -1, 1.5, True])
def test_bad_n_step_is_a_one_line_user_error(tmp_path, bad):
    spec = TrainSpec(
        n_workers=0, algo="td3", mode="static", seed=1, out=str(tmp_path / "r"), steps=10,
        overrides=dict(TOY, n_step=bad),
    )  # fmt: skip
    with pytest.raises(UserError, match="n_step"):
        Trainer(spec, env_fns=[lambda: PointGoal(4)], progress=False)
