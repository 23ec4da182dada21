"""TD3/DDPG learning on a toy task, checkpoint resume, export parity, model rejection."""

from __future__ import annotations

import copy
import json
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

sys.path.insert(0, str(Path(__file__).parent))
from toy_env import TOY, PointGoal, evaluate  # noqa: E402

from ugv_stack.errors import ModelError, UserError  # noqa: E402
from ugv_stack.policy.onnx_runner import OnnxPolicy  # noqa: E402
from ugv_stack.policy.td3 import TD3, TD3Config  # noqa: E402
from ugv_stack.policy.train import Trainer, TrainSpec, load_checkpoint  # noqa: E402


def _train(tmp_path, algo, steps, n_obs=4, **kw):
    spec = TrainSpec(
        n_workers=0,
        algo=algo,
        mode="static",
        seed=1,
        out=str(tmp_path / algo),
        steps=steps,
        overrides=dict(TOY, **kw.pop("overrides", {})),
        **kw,
    )
    tr = Trainer(spec, env_fns=[lambda: PointGoal(n_obs)], progress=False)
    return tr, tr.run()


def _policy(agent):
    return lambda o: agent.act(o[None], 0.0, np.random.default_rng(0))[0]


@pytest.mark.slow
@pytest.mark.parametrize("algo, lr", [("td3", 1e-3), ("ddpg", 1e-3)])
def test_algorithms_learn_toy_task(tmp_path, algo, lr):
    untrained = TD3(4, 2, TD3Config(hidden=(64, 64)), seed=3)
    base = evaluate(_policy(untrained))
    tr, ck = _train(tmp_path, algo, 3000, overrides={"actor_lr": lr})
    score = evaluate(_policy(tr.agent))
    # A good policy reaches the origin in ~10 steps (return about -4 + 5); random about -15.
    assert score > 0.0, (algo, base, score)
    assert score > base + 5
    rows = (tmp_path / algo / "metrics.csv").read_text().splitlines()
    assert rows[0].startswith("episode,env_steps,wall_s")
    assert len(rows) > 50
    assert (tmp_path / algo / "reward.png").stat().st_size > 1000
    assert (tmp_path / algo / "outcomes.png").stat().st_size > 1000


def test_agent_state_roundtrip_continues_identically():
    cfg = TD3Config(hidden=(32, 32), batch_size=16)
    batches = [
        {
            "obs": torch.randn(16, 4),
            "act": torch.rand(16, 2) * 2 - 1,
            "rew": torch.randn(16, 1),
            "next_obs": torch.randn(16, 4),
            "done": torch.zeros(16, 1),
        }
        for _ in range(30)
    ]
    a = TD3(4, 2, cfg, seed=5)
    for b in batches[:10]:
        a.update(b)
    saved = copy.deepcopy(a.state_dict())  # as torch.save would
    b_agent = TD3(4, 2, cfg, seed=99)
    b_agent.load_state_dict(saved)
    for b in batches[10:]:
        a.update(b)
        b_agent.update(b)
    for p, q in zip(a.actor.parameters(), b_agent.actor.parameters(), strict=True):
        assert torch.equal(p, q)
    for p, q in zip(a.critic2_t.parameters(), b_agent.critic2_t.parameters(), strict=True):
        assert torch.equal(p, q)


@pytest.mark.parametrize("algo", ["td3", "ddpg"])
def test_saturation_penalty_frees_a_saturated_actor(algo):
    """An actor pushed deep into tanh saturation (as the 5,000 random warm-up steps left one on
    seed 3: pre-tanh outputs about -16 and +18) gets no gradient from the critic; the penalty
    on pre-tanh outputs beyond +/- sat_bound pulls it back, and is zero inside the bound."""
    from ugv_stack.policy.ddpg import DDPG, DDPGConfig
    from ugv_stack.policy.nets import saturation_penalty

    z = torch.tensor([[-2.9, 2.0], [0.0, 3.0]])
    assert saturation_penalty(z, 3.0).item() == 0.0
    assert saturation_penalty(torch.tensor([[5.0, -3.0]]), 3.0).item() == pytest.approx(2.0)
    batch = {
        "obs": torch.rand(64, 4),
        "act": torch.rand(64, 2) * 2 - 1,
        "rew": torch.randn(64, 1),
        "next_obs": torch.rand(64, 4),
        "done": torch.zeros(64, 1),
    }

    def saturated_after(penalty: float) -> float:
        cls, cfg_cls = (TD3, TD3Config) if algo == "td3" else (DDPG, DDPGConfig)
        agent = cls(4, 2, cfg_cls(hidden=(32, 32), actor_lr=1e-2, sat_penalty=penalty), seed=0)
        with torch.no_grad():  # saturate: a huge bias on the last layer
            agent.actor.net[-1].bias.copy_(torch.tensor([-16.0, 18.0]))
        for _ in range(200):
            agent.update(batch)
        with torch.no_grad():
            return agent.actor.net(batch["obs"]).abs().max().item()

    assert saturated_after(0.0) > 15.0  # stuck: tanh' is 0 there
    assert saturated_after(1.0) < 8.0  # freed (Adam at lr 1e-2: about 0.01 per step)


def test_trainer_resume_continues_counters_and_buffer(tmp_path):
    tr, ck = _train(tmp_path, "td3", 600, save_buffer=True)
    first = load_checkpoint(ck)
    assert first["env_steps"] >= 600 and first["episode"] > 0
    spec = TrainSpec(resume=str(ck), steps=1200, out=str(tmp_path / "td3"), n_workers=0)
    tr2 = Trainer(spec, env_fns=[lambda: PointGoal(4)], progress=False)
    assert tr2.buffer.size == tr.buffer.size
    for p, q in zip(tr.agent.actor.parameters(), tr2.agent.actor.parameters(), strict=True):
        assert torch.equal(p, q)
    ck2 = load_checkpoint(tr2.run())
    assert ck2["env_steps"] >= 1200 and ck2["episode"] > first["episode"]
    eps = [
        int(line.split(",")[0])
        for line in (tmp_path / "td3" / "metrics.csv").read_text().splitlines()[1:]
    ]
    assert eps == list(range(1, len(eps) + 1))


def test_resume_keeps_the_runs_environment_settings(tmp_path):
    """A resumed run trains on the environment it was started on (``--shield`` included)."""
    _, ck = _train(tmp_path, "td3", 300, env_kwargs={"shield": True}, encounters=0.5)
    spec = TrainSpec(resume=str(ck), steps=600, out=str(tmp_path / "td3"), n_workers=0)
    tr = Trainer(spec, env_fns=[lambda: PointGoal(4)], progress=False)
    assert tr.spec.env_kwargs == {"shield": True} and tr.spec.encounters == 0.5
    tr.envs.close()


def test_resume_refuses_a_shield_the_run_did_not_have(tmp_path, capsys):
    from ugv_stack.cli import main

    _, ck = _train(tmp_path, "td3", 300)
    assert main(["train", "--resume", str(ck), "--shield", "--out", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--shield" in err[0] and "without the shield" in err[0]


def test_bad_checkpoint_and_budget_are_user_errors(tmp_path):
    bad = tmp_path / "x.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(UserError, match="not a ugv-stack checkpoint"):
        load_checkpoint(bad)
    with pytest.raises(UserError, match="not found"):
        load_checkpoint(tmp_path / "missing.pt")
    with pytest.raises(UserError, match="no hyperparameter"):
        _train(tmp_path, "td3", 10, overrides={"nonsense": 1})


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    from ugv_stack.policy.export import export

    tmp = tmp_path_factory.mktemp("export")
    spec = TrainSpec(
        algo="td3",
        n_workers=0,
        seed=2,
        out=str(tmp / "run"),
        steps=100,
        overrides=dict(TOY, learning_starts=50),
    )
    tr = Trainer(spec, env_fns=[lambda: PointGoal(44)], progress=False)
    ck = tr.run()
    card = export(ck, tmp / "model.onnx")
    return tmp / "model.onnx", card, tr


def test_export_parity_and_card(exported):
    path, card, tr = exported
    assert card["parity_max_abs_diff"] <= 1e-5
    assert card["observation"]["n_sectors"] == 40 and card["inputs"]["obs"] == ["batch", 44]
    assert card["training"]["episodes"] == tr.episode
    pol = OnnxPolicy(path)
    obs = np.random.default_rng(1).uniform(0, 1, (1000, 44)).astype(np.float32)
    with torch.no_grad():
        a = tr.agent.actor(torch.from_numpy(obs)).numpy()
    ref = np.column_stack([(a[:, 0] + 1) / 2 * 0.22, a[:, 1] * 2.0])
    assert np.abs(pol.batch(obs) - ref).max() <= 1e-5
    v, w = pol(obs[0])
    assert 0.0 <= v <= 0.22 and -2.0 <= w <= 2.0
    # One observation at a time (the runtime's bound buffers) gives what the batch gives.
    out = pol.batch(obs[:50])
    assert all(pol(o) == (float(r[0]), float(r[1])) for o, r in zip(obs[:50], out, strict=True))
    with pytest.raises(ValueError):
        pol(obs[0][:10])  # a wrong-sized observation is refused, not padded


def test_corrupt_onnx_and_mismatched_card_are_rejected(exported, tmp_path):
    path, card, _ = exported
    bad = tmp_path / "bad.onnx"
    bad.write_bytes(b"\x08\x01garbage" * 10)
    (tmp_path / "bad.card.json").write_text(path.with_name("model.card.json").read_text())
    with pytest.raises(ModelError, match="not a loadable ONNX model"):
        OnnxPolicy(bad)
    good = tmp_path / "m.onnx"
    good.write_bytes(path.read_bytes())
    with pytest.raises(ModelError, match="model card not found"):
        OnnxPolicy(good)
    c = json.loads(path.with_name("model.card.json").read_text())
    c["observation"]["n_sectors"] = 24
    (tmp_path / "m.card.json").write_text(json.dumps(c))
    with pytest.raises(ModelError, match="n_sectors is 24 in the card"):
        OnnxPolicy(good)
    (tmp_path / "m.card.json").write_text("{not json")
    with pytest.raises(ModelError, match="not valid JSON"):
        OnnxPolicy(good)
    with pytest.raises(ModelError, match="model file not found"):
        OnnxPolicy(tmp_path / "none.onnx")


def test_heuristic_warmup_fills_the_buffer_with_the_heuristic_s_actions(tmp_path):
    """On the farm env, ``warmup=heuristic`` acts as the heading policy (plus noise, 0 here)
    until learning starts; an unknown warm-up is a user error."""
    from ugv_stack.policy.heuristic import HeadingPolicy
    from ugv_stack.policy.observation import DEFAULT_LAYOUT, twist_to_action

    over = dict(TOY, learning_starts=10_000, warmup="heuristic", warmup_noise=0.0)
    spec = TrainSpec(n_workers=0, mode="static", steps=60, out=str(tmp_path / "h"), overrides=over)
    tr = Trainer(spec, progress=False)
    tr.run()
    n = tr.buffer.size
    assert n >= 60
    obs, act = tr.buffer.obs[:n], tr.buffer.act[:n]
    pol = HeadingPolicy(DEFAULT_LAYOUT)
    expect = np.stack([twist_to_action(*pol(o), DEFAULT_LAYOUT) for o in obs])
    np.testing.assert_allclose(act, expect, atol=1e-6)
    assert act[:, 0].mean() > 0.0  # it drives (random actions average 0)
    with pytest.raises(UserError, match="warmup"):
        _train(tmp_path, "td3", 10, overrides={"warmup": "magic"})
    with pytest.raises(UserError, match="--reward: unknown reward 'nope'"):
        Trainer(TrainSpec(n_workers=0, steps=10, out=str(tmp_path / "r"), reward="nope"))


@pytest.mark.parametrize(
    "algo, over, needle",
    [
        ("td3", {"expl_noise": -1}, "--set expl_noise: must be >= 0"),
        ("ddpg", {"ou_sigma": -0.5}, "--set ou_sigma: must be >= 0"),
        ("td3", {"learning_starts": -5}, "--set learning_starts: must be >= 0"),
        ("td3", {"grad_clip": -1.0}, "--set grad_clip: must be >= 0"),
        ("td3", {"tau": 5}, "--set tau: must be in (0, 1]"),
        ("ddpg", {"gamma": 1.01}, "--set gamma: must be in (0, 1]"),
        ("td3", {"gamma": 0}, "--set gamma: must be > 0"),
        ("td3", {"batch_size": 1.7}, "--set batch_size: expected an integer"),
        ("td3", {"learning_starts": 1.5}, "--set learning_starts: expected an integer"),
        ("td3", {"policy_delay": True}, "--set policy_delay: expected an integer"),
        ("td3", {"actor_lr": True}, "--set actor_lr: expected a number"),
        ("ddpg", {"critic_lr": "fast"}, "--set critic_lr: expected a number"),
        ("td3", {"hidden": []}, "--set hidden: expected a non-empty list"),
        ("td3", {"hidden": [64, 1.5]}, "--set hidden: expected a non-empty list"),
        ("td3", {"hidden": [64, 0]}, "--set hidden: must be > 0"),
    ],
)
def test_bad_hyperparameter_values_are_one_line_user_errors(algo, over, needle):
    from ugv_stack.policy.train import algo_config

    with pytest.raises(UserError) as e:
        algo_config(TrainSpec(algo=algo, overrides=over))
    assert str(e.value).startswith(needle) and "\n" not in str(e.value), str(e.value)


def test_good_hyperparameter_values_keep_their_types():
    from ugv_stack.policy.train import algo_config

    over = {"buffer_size": 1e5, "batch_size": 64.0, "hidden": [32, 32.0], "actor_lr": 1}
    over |= {"tau": 1, "gamma": 1.0, "expl_noise": 0, "learning_starts": 0}
    cfg = algo_config(TrainSpec(algo="td3", overrides=over))
    assert (cfg.buffer_size, cfg.batch_size, cfg.hidden) == (100_000, 64, (32, 32))
    assert type(cfg.buffer_size) is int and type(cfg.actor_lr) is float and cfg.actor_lr == 1.0
    assert (cfg.tau, cfg.gamma, cfg.expl_noise, cfg.learning_starts) == (1.0, 1.0, 0.0, 0)


def test_learning_starts_zero_waits_for_one_batch(tmp_path):
    """learning_starts 0: the first update comes once the buffer holds a batch (128 here), one
    update per step after that, so 200 steps give 72 updates, none from an empty buffer."""
    tr, _ = _train(tmp_path, "td3", 200, overrides={"learning_starts": 0})
    assert tr.env_steps == 200 and tr.agent.n_updates == 200 - TOY["batch_size"]


def test_a_buffer_too_large_for_memory_is_a_user_error(tmp_path):
    with pytest.raises(UserError) as e:
        _train(tmp_path, "ddpg", 10, overrides={"buffer_size": 10**12})
    assert str(e.value) == "--set buffer_size: 1000000000000 transitions do not fit in memory"


def test_layer_norm_networks_train_resume_and_export_with_parity(tmp_path):
    """``--set layer_norm=true``: LayerNorm inside every hidden layer of actor and critics;
    the checkpoint remembers it, so resume and export rebuild the same networks."""
    from ugv_stack.policy.export import export

    tr, ck = _train(
        tmp_path, "td3", 150, n_obs=44, overrides={"learning_starts": 50, "layer_norm": True}
    )
    assert any(isinstance(m, torch.nn.LayerNorm) for m in tr.agent.actor.modules())
    assert any(isinstance(m, torch.nn.LayerNorm) for m in tr.agent.critic1.modules())
    assert load_checkpoint(ck)["config"]["layer_norm"] is True
    card = export(ck, tmp_path / "ln.onnx")
    assert card["parity_max_abs_diff"] <= 1e-5
    obs = np.random.default_rng(2).uniform(0, 1, (200, 44)).astype(np.float32)
    with torch.no_grad():
        a = tr.agent.actor(torch.from_numpy(obs)).numpy()
    ref = np.column_stack([(a[:, 0] + 1) / 2 * 0.22, a[:, 1] * 2.0])
    assert np.abs(OnnxPolicy(tmp_path / "ln.onnx").batch(obs) - ref).max() <= 1e-5
    spec = TrainSpec(n_workers=0, resume=str(ck), steps=50, out=str(tmp_path / "td3"))
    tr2 = Trainer(spec, env_fns=[lambda: PointGoal(44)], progress=False)
    assert tr2.cfg.layer_norm and any(
        isinstance(m, torch.nn.LayerNorm) for m in tr2.agent.critic2.modules()
    )


def test_init_and_resume_keep_the_networks_of_a_run_without_layer_norm(tmp_path):
    """Checkpoints of plain networks (every run before the option, the shipped model's) go on
    as plain networks under --init and --resume, whatever the preset's default."""
    assert TD3Config().layer_norm and not TD3Config.preset("paper").layer_norm
    _, ck = _train(
        tmp_path, "td3", 100, n_obs=44, overrides={"learning_starts": 50, "layer_norm": False}
    )
    spec = TrainSpec(
        n_workers=0, algo="td3", seed=1, init=str(ck), steps=50, out=str(tmp_path / "init"),
        overrides=dict(TOY, learning_starts=50),
    )  # fmt: skip
    tr = Trainer(spec, env_fns=[lambda: PointGoal(44)], progress=False)
    assert not tr.cfg.layer_norm and tr.init_weights
    assert not any(isinstance(m, torch.nn.LayerNorm) for m in tr.agent.actor.modules())
    old = torch.load(ck, weights_only=False)
    del old["config"]["layer_norm"]  # as a checkpoint written before the option
    torch.save(old, tmp_path / "old.pt")
    tr2 = Trainer(
        TrainSpec(n_workers=0, resume=str(tmp_path / "old.pt"), steps=50, out=str(tmp_path / "r")),
        env_fns=[lambda: PointGoal(44)],
        progress=False,
    )
    assert not tr2.cfg.layer_norm
