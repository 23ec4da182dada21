"""``ugv-stack distill``: the teacher's rule, the student's layout and warm start, a rule learnt
on constructed observations, and a small run end to end through export and the runtime's check."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest
import torch

from ugv_stack.cli import main
from ugv_stack.errors import UserError
from ugv_stack.policy.card import check_layout, read_card, runtime_layout
from ugv_stack.policy.distill import (
    CONTACT_STUDENT_MODEL,
    STOP,
    STUDENT_MODEL,
    TEACHER_MODEL,
    DistillConfig,
    episode_seeds,
    fit,
    init_from_teacher,
    student_layout,
    teacher_action,
)
from ugv_stack.policy.nets import Actor
from ugv_stack.policy.observation import DEFAULT_LAYOUT, ObservationLayout
from ugv_stack.policy.onnx_runner import OnnxPolicy

LAY = student_layout(DEFAULT_LAYOUT)


def _obs(inside: float, drive_m: float, stand_m: float, rng=None) -> np.ndarray:
    o = np.zeros(LAY.size, np.float32) if rng is None else rng.uniform(0, 1, LAY.size)
    o = o.astype(np.float32)
    o[LAY.walkway_offset] = inside
    o[LAY.conflict_offset : LAY.conflict_offset + 2] = (drive_m, stand_m)
    return o


def test_the_student_sees_the_teachers_observation_first_then_what_the_rule_needs():
    assert LAY.version == 5 and LAY.walkway and LAY.conflict and LAY.conflict_walkways
    assert LAY.size == DEFAULT_LAYOUT.size + 4 and LAY.walkway_offset == DEFAULT_LAYOUT.size
    check_layout({"observation": LAY.to_dict()}, runtime_layout(LAY))  # a runtime produces it
    assert student_layout(DEFAULT_LAYOUT.with_people(2)).people_k == 2
    with pytest.raises(UserError, match="has conflict entries already"):
        student_layout(DEFAULT_LAYOUT.with_conflict())


def test_teacher_stops_outside_walkways_when_driving_runs_into_someone():
    go = np.array([0.8, -0.2], np.float32)
    a, stopped = teacher_action(_obs(0.0, 0.1, 0.6), go, LAY, 0.3)
    assert stopped and a.tolist() == STOP.tolist()
    for obs in (_obs(1.0, 0.1, 0.6), _obs(0.0, 0.4, 0.6), _obs(0.0, 0.1, 0.05)):
        a, stopped = teacher_action(obs, go, LAY, 0.3)  # inside; clear enough; standing worse
        assert not stopped and a.tolist() == go.tolist()


def test_the_student_starts_as_the_shipped_policy_whatever_the_new_entries_say():
    actor = Actor(LAY.size, 2, (128, 128))
    assert init_from_teacher(actor, str(TEACHER_MODEL), DEFAULT_LAYOUT.size)
    teacher = OnnxPolicy(TEACHER_MODEL)
    x = np.random.default_rng(0).uniform(0, 1, (200, LAY.size)).astype(np.float32)
    with torch.no_grad():
        a = actor(torch.from_numpy(x)).numpy()
    vw = teacher.batch(x[:, : DEFAULT_LAYOUT.size])
    want = np.column_stack([2 * vw[:, 0] / 0.22 - 1, vw[:, 1] / 2.0])
    np.testing.assert_allclose(a, want, atol=1e-5)
    assert not init_from_teacher(Actor(LAY.size, 2, (64, 64)), str(TEACHER_MODEL), 44)
    assert not init_from_teacher(Actor(LAY.size, 2, (128, 128, 128)), str(TEACHER_MODEL), 44)


def test_a_wider_student_also_starts_as_the_teacher_and_its_new_units_can_learn():
    lay6 = student_layout(DEFAULT_LAYOUT, motions=True)
    torch.manual_seed(0)
    actor = Actor(lay6.size, 2, (256, 192))
    assert init_from_teacher(actor, str(TEACHER_MODEL), DEFAULT_LAYOUT.size)
    x = np.random.default_rng(1).uniform(0, 1, (200, lay6.size)).astype(np.float32)
    with torch.no_grad():
        a = actor(torch.from_numpy(x)).numpy()
    vw = OnnxPolicy(TEACHER_MODEL).batch(x[:, : DEFAULT_LAYOUT.size])
    np.testing.assert_allclose(
        a, np.column_stack([2 * vw[:, 0] / 0.22 - 1, vw[:, 1] / 2.0]), atol=1e-5
    )
    first = actor.net[0].weight.detach()
    assert first[128:].abs().sum() > 0  # the new units have inputs, not a dead copy
    actor(torch.from_numpy(x)).sum().backward()
    assert actor.net[4].weight.grad[:, 192 - 64 :].abs().sum() > 0  # and a gradient out


def test_fit_learns_the_stop_rule_on_constructed_observations():
    """Learning on a toy problem: labels from the rule with a fixed 'drive' action."""
    rng = np.random.default_rng(1)
    n = 6000
    xs = np.stack(
        [_obs(float(rng.random() < 0.5), rng.uniform(0, 1), rng.uniform(0, 1)) for _ in range(n)]
    )
    go = np.array([0.9, 0.0], np.float32)
    labels = [teacher_action(o, go, LAY, 0.3) for o in xs]
    ys = np.stack([a for a, _ in labels])
    stops = np.array([s for _, s in labels])
    cfg = DistillConfig(teacher=str(TEACHER_MODEL), epochs=40, lr=1e-3, hidden=(64, 64))
    torch.manual_seed(0)
    actor = Actor(LAY.size, 2, (64, 64))
    fit(actor, xs[:5000], ys[:5000], stops[:5000], cfg, seed=0)
    with torch.no_grad():
        pred = actor(torch.from_numpy(xs[5000:])).numpy()
    stop_true = ys[5000:, 0] < 0
    stop_pred = pred[:, 0] < 0
    assert 0.1 < stop_true.mean() < 0.5
    assert (stop_pred == stop_true).mean() > 0.95  # held-out observations


def test_round_seeds_are_disjoint_and_below_evaluations():
    seeds = [set(episode_seeds(0, r, 300)) for r in range(5)]
    assert all(len(s) == 300 for s in seeds)
    assert len(set().union(*seeds)) == 1500 and max(map(max, seeds)) < 1_000_000


def test_a_small_distillation_exports_and_loads_in_the_runtime(tmp_path, capsys, monkeypatch):
    out = tmp_path / "run"
    args = ["distill", "--out", str(out), "--field", "deploy/fields/demo_field.yaml"]
    args += ["--episodes", "2", "--rounds", "1", "--epochs", "1", "--workers", "1", "--json"]
    monkeypatch.setattr("sys.argv", ["ugv-stack", *args])  # the card records the command
    assert main(args) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["layout_version"] == 5 and res["warm_start"] is True
    assert [r["driver"] for r in res["rounds"]] == ["teacher", "student"]
    rows = list(csv.DictReader((out / "rounds.csv").open()))
    assert [int(r["episodes"]) for r in rows] == [2, 2]
    assert int(rows[1]["samples"]) > int(rows[0]["samples"]) > 0
    assert (out / "rounds.png").stat().st_size > 5_000
    onnx = tmp_path / "student.onnx"
    assert main(["export", str(out / "student.pt"), "--out", str(onnx)]) == 0
    card = read_card(onnx)
    assert card["algo"] == "dagger" and card["observation"]["version"] == 5
    assert card["training"]["init"] == str(TEACHER_MODEL) and card["parity_max_abs_diff"] <= 1e-5
    assert card["training"]["command"] == "ugv-stack " + " ".join(args)
    pol = OnnxPolicy(onnx)  # the runtime's check of the card's layout
    v, w = pol(np.zeros(LAY.size, np.float32))
    assert 0.0 <= v <= 0.22 and -2.0 <= w <= 2.0


@pytest.mark.parametrize(
    "extra, version",
    [([], 6), (["--check-command", "--latest-contact"], 7)],
)
def test_a_small_motion_distillation_exports_its_layout_for_the_runtime(
    tmp_path, capsys, extra, version
):
    out = tmp_path / "run"
    args = ["distill", "--motions", "--hidden", "160,160", "--out", str(out), *extra]
    args += ["--field", "deploy/fields/demo_field.yaml", "--episodes", "2", "--rounds", "1"]
    args += ["--epochs", "1", "--workers", "1", "--json"]
    assert main(args) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["layout_version"] == version and res["warm_start"] is True
    onnx = tmp_path / "student.onnx"
    assert main(["export", str(out / "student.pt"), "--out", str(onnx)]) == 0
    card = read_card(onnx)
    assert card["observation"]["version"] == version and card["observation"]["motions"] is True
    assert card["observation"]["motion_contacts"] is (version == 7)
    assert card["training"]["hyperparameters"]["hidden"] == [160, 160]
    lay = student_layout(DEFAULT_LAYOUT, motions=True, contacts=version == 7)
    check_layout(card, runtime_layout(ObservationLayout.from_dict(card["observation"])))
    v, w = OnnxPolicy(onnx)(np.zeros(lay.size, np.float32))
    assert 0.0 <= v <= 0.22 and -2.0 <= w <= 2.0


@pytest.mark.parametrize(
    "extra, needle",
    [
        (["--cap-m", "0"], "--cap-m: must be a finite number > 0"),
        (["--stop-weight", "inf"], "--stop-weight: must be a finite number > 0"),
        (["--episodes", "0"], "--episodes: must be >= 1"),
        (["--rounds", "-1"], "--rounds: must be >= 0"),
        (["--gate-m", "nan"], "--gate-m: must be a finite number > 0"),
        (["--check-command"], "--check-command: only with --motions"),
        (["--motions", "--latest-contact"], "--latest-contact: only with --check-command"),
        (["--teacher", "nope.onnx"], "--teacher: nope.onnx: model file not found"),
        (["--field", "{tmp}/goals.yaml"], "goals.yaml: size: missing"),
    ],
)
def test_distill_rejects_bad_arguments_in_one_line(tmp_path, capsys, extra, needle):
    (tmp_path / "goals.yaml").write_text("crops: []\n")
    extra = [e.replace("{tmp}", str(tmp_path)) for e in extra]
    rc = main(["distill", "--out", str(tmp_path / "x"), *extra])
    cap = capsys.readouterr()
    err = cap.err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and needle in err[0], cap.err
    assert not (tmp_path / "x").exists()


def test_distill_config_names_unknown_people_estimates():
    with pytest.raises(UserError, match="--people-estimates: 'model' or 'tracker', got 'oracle'"):
        DistillConfig(teacher=str(TEACHER_MODEL), people_estimates="oracle").validate()


def test_the_shipped_student_names_its_teacher_and_runs_in_the_runtime():
    card = read_card(STUDENT_MODEL)
    assert card["algo"] == "dagger" and card["parity_max_abs_diff"] <= 1e-5
    assert card["training"]["init"] == "ugv_stack/policy/models/td3_farm.onnx"
    assert read_card(TEACHER_MODEL)["algo"] == "td3"
    assert card["evaluation"]["dynamic/raw/generated"]["episodes"] == 500
    pol = OnnxPolicy(STUDENT_MODEL)
    assert pol.layout == LAY
    v, w = pol(np.zeros(LAY.size, np.float32))
    assert 0.0 <= v <= 0.22 and -2.0 <= w <= 2.0


def test_the_shipped_contact_student_is_layout_seven_and_runs_in_the_runtime(capsys):
    card = read_card(CONTACT_STUDENT_MODEL)
    assert card["algo"] == "dagger" and card["parity_max_abs_diff"] <= 1e-5
    assert card["training"]["init"] == "ugv_stack/policy/models/td3_farm.onnx"
    assert "--latest-contact" in card["training"]["command"]
    for key in ("dynamic/raw/generated", "dynamic/raw/generated/tracker"):
        assert card["evaluation"][key]["episodes"] == 500
    lay7 = student_layout(DEFAULT_LAYOUT, motions=True, contacts=True)
    pol = OnnxPolicy(CONTACT_STUDENT_MODEL)
    assert pol.layout == lay7
    v, w = pol(np.zeros(lay7.size, np.float32))
    assert 0.0 <= v <= 0.22 and -2.0 <= w <= 2.0
    # One SIL mission in the full onboard loop: the runtime builds its layout-7 observation.
    args = ["bench", "sil", "--episodes", "1", "--workers", "1", "--supervisor", "on"]
    assert main([*args, "--model", str(CONTACT_STUDENT_MODEL), "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["conditions"]["on"]["episodes"] == 1 and res["policy"].endswith(
        "dagger_lc_farm.onnx"
    )


@pytest.mark.parametrize(
    "value, needle",
    [("abc", "expected comma-separated integers like 256,256"), ("0,5", "must be widths 1..4096")],
)
def test_distill_rejects_bad_widths_before_any_work(tmp_path, capsys, value, needle):
    with pytest.raises(SystemExit) as e:
        main(["distill", "--out", str(tmp_path / "x"), "--hidden", value])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert f"argument --hidden: {needle}, got '{value}'" in err and "Traceback" not in err
    assert not (tmp_path / "x").exists()
