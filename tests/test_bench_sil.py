"""``ugv-stack bench sil``: structure and consistency of the SIL benchmark on a few episodes."""

from __future__ import annotations

import json

import pytest

from ugv_stack.cli import main
from ugv_stack.commands import bench_sil
from ugv_stack.errors import UserError
from ugv_stack.policy.splits import EVAL_FIELD_SEEDS, TRAIN_FIELD_SEEDS

EPISODES = 2  # episodes 0 and 1 of seed 0 are short (a few seconds of wall time together)


@pytest.fixture(scope="module")
def both(tmp_path_factory):
    out = tmp_path_factory.mktemp("sil")
    import contextlib
    import io

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = main(
            ["bench", "sil", "--policy", "heuristic", "--episodes", str(EPISODES)]
            + ["--workers", "1", "--json", "--out", str(out)]
        )
    assert rc == 0
    return json.loads(buf.getvalue()), out


def test_json_keys_and_counts(both):
    res, _ = both
    assert set(res["conditions"]) == {"on", "off"}
    for c in res["conditions"].values():
        assert c["episodes"] == EPISODES
        assert sum(c["outcomes"].values()) == EPISODES
        assert sum(c["outcome_rates"].values()) == pytest.approx(1.0)
        assert set(c["outcomes"]) == set(bench_sil.CATEGORIES)
        assert c["success_rate"] <= c["sprayed_rate"]
        assert c["success"] == c["outcomes"]["success"]
        assert 0 <= c["person_contact_while_moving"] <= c["person_contact_total"] <= EPISODES
        assert c["person_contact_while_moving_rate"] == c["person_contact_while_moving"] / EPISODES
        assert c["plant_contact_rate"] == c["plant_contact"] / EPISODES
        assert c["collision"] == c["outcomes"]["collision"]
        assert c["time_limit_failures"] == c["outcomes"]["time_limit"]
        assert sum(c["other_failures"].values()) == c["outcomes"]["other_failure"]
        assert c["interventions_total"] == pytest.approx(
            EPISODES * sum(c["interventions_per_episode"].values())
        )
        if c["success"]:
            assert c["mean_time_to_goal_s"] > 0
            assert c["mean_final_error_m"] <= bench_sil.SUCCESS_RADIUS_M
    off = res["conditions"]["off"]
    assert off["interventions_total"] == 0 and off["tick_share_by_rule"] == {}
    # The runtime's position estimate stays on the truth (scan-to-map localisation on).
    assert res["localise"] is True
    for c in res["conditions"].values():
        assert 0.0 <= c["pose_error_max_p95_m"] < 0.05


def test_comparison_matches_conditions(both):
    res, _ = both
    on, off, cmp_ = res["conditions"]["on"], res["conditions"]["off"], res["comparison"]
    assert cmp_["cost"]["success_lost"] == pytest.approx(off["success_rate"] - on["success_rate"])
    sav = cmp_["saving"]
    assert sav["person_contacts_while_moving_avoided"] == (
        off["person_contact_while_moving"] - on["person_contact_while_moving"]
    )
    assert sav["plant_contacts_avoided"] == off["plant_contact"] - on["plant_contact"]
    assert (
        cmp_["cost"]["episodes_gained"] - cmp_["cost"]["episodes_lost"]
        == on["success"] - off["success"]
    )


def test_files_and_paired_episodes(both):
    _, out = both
    data = json.loads((out / "sil.json").read_text())
    assert (out / "sil.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    recs = data["records"]
    assert len(recs) == 2 * EPISODES
    for i in range(EPISODES):
        on, off = (r for r in recs if r["episode"] == i)
        assert (on["condition"], off["condition"]) == ("on", "off")
        for k in ("episode_seed", "field_seed", "world_seed", "shortest_path_m", "start_walkway_m"):
            assert on[k] == off[k]
        assert on["field_seed"] in EVAL_FIELD_SEEDS and on["field_seed"] not in TRAIN_FIELD_SEEDS
        for r in (on, off):
            assert r["category"] == bench_sil.category(r["outcome"], r["final_error_m"])
            assert r["person_contacts_moving"] <= r["person_contacts"]
            assert r["ticks"] > 0


def test_episode_setup_is_deterministic_and_varies():
    a = bench_sil.episode_setup(0, 5)
    b = bench_sil.episode_setup(0, 5)
    c = bench_sil.episode_setup(1, 5)
    assert a[2:] == b[2:] and a[1].goal == b[1].goal and a[1].start == b[1].start
    assert (a[2], a[3]) != (c[2], c[3])


def test_early_walk_ins_count_only_contacts_soon_after_a_start_on_a_walkway():
    base = {
        "category": "success",
        "outcome": "sprayed",
        "sprayed": True,
        "time_s": 30.0,
        "final_error_m": 0.1,
        "person_contacts_moving": 0,
        "person_contacts": 0,
        "plant_contacts": 0,
        "interventions": {},
        "rule_ticks": {},
        "ticks": 300,
        "min_person_dist_moving_m": None,
    }
    walk_in = {**base, "category": "person_contact", "outcome": "person_contact", "time_s": 4.0}
    recs = [
        {**walk_in, "start_walkway_m": 0.0},  # on the line itself: counts
        {**walk_in, "start_walkway_m": 0.3},  # counts
        {**walk_in, "start_walkway_m": 0.3, "time_s": bench_sil.EARLY_S + 1},  # too late
        {**walk_in, "start_walkway_m": bench_sil.ON_LINE_M},  # started clear of the line
        {**base, "start_walkway_m": 0.1},  # on a line, no contact
        {**walk_in, "start_walkway_m": None},  # a field without people paths
    ]
    s = bench_sil.summarise(recs)
    assert s["starts_on_walkway"] == 4
    assert s["early_walk_ins_from_walkway_starts"] == 2


def test_category_rules():
    assert bench_sil.category("sprayed", 0.15) == "success"
    assert bench_sil.category("sprayed", 0.25) == "sprayed_off_target"
    assert bench_sil.category("failed:time_limit", 3.0) == "time_limit"
    assert bench_sil.category("failed:no_path", 3.0) == "other_failure"
    assert bench_sil.category("person_contact", 1.0) == "person_contact"


def test_workers_reproduce_the_inline_run(both):
    """Spawned workers give the same records as the inline run (same seeds, same physics)."""
    res, out = both
    inline = [
        r for r in json.loads((out / "sil.json").read_text())["records"] if r["condition"] == "on"
    ]
    summary, recs = bench_sil.run_bench(
        policy="heuristic", episodes=EPISODES, workers=2, supervisor="on", progress=False
    )
    assert set(summary["conditions"]) == {"on"} and "comparison" not in summary
    for a, b in zip(inline, recs, strict=True):
        for k in ("episode", "world_seed", "outcome", "ticks", "final_error_m"):
            assert a[k] == b[k]


@pytest.mark.parametrize(
    "args, msg",
    [
        (["--episodes", "0"], "--episodes"),
        (["--workers", "0"], "--workers"),
        (["--model", "/nonexistent/model.onnx"], "model file not found"),
        (["--policy", "heuristic", "--model", "x.onnx"], "--model"),
        (["--only", "3,x"], "--only"),
        (["--only", "-1"], "--only"),
        (["--only", ","], "no episode indices"),
        (["--oracle-clearance", "0.8"], "only with --oracle"),
        (["--oracle", "--oracle-clearance", "-1"], "--oracle-clearance"),
    ],
)
def test_bad_input_is_one_line_error(args, msg, capsys):
    assert main(["bench", "sil", *args]) == 2
    err = capsys.readouterr().err.strip()
    assert msg in err and len(err.splitlines()) == 1


def test_oracle_judges_an_episode_the_robot_did_as_feasible():
    from ugv_stack.policy.heuristic import HeadingPolicy

    (rec,) = bench_sil.run_episode(1, 0, "dynamic", HeadingPolicy(), ("on",), oracle=True)
    assert rec["category"] == "success"  # episode 1 of seed 0: the heuristic sprays it
    # The oracle bounds what any robot can do: feasible, and no later than the robot.
    assert rec["oracle_feasible"] is True and rec["oracle_time_s"] <= rec["time_s"] + 0.5
    s = bench_sil.summarise([rec])
    assert (s["oracle_feasible"], s["oracle_infeasible"]) == (1, 0)
    assert s["successes_the_oracle_calls_infeasible"] == 0
    # An oracle verdict of "impossible" on a success is what the summary counts.
    s2 = bench_sil.summarise([{**rec, "oracle_feasible": False, "oracle_time_s": None}])
    assert s2["successes_the_oracle_calls_infeasible"] == 1


def test_a_wider_oracle_clearance_is_never_more_permissive():
    """The oracle keeping the supervisor's full margin (0.8 m) calls an episode possible only
    if the default 0.5 m does, and never arrives sooner."""
    from ugv_stack.policy.heuristic import HeadingPolicy

    runs = {
        c: bench_sil.run_episode(
            1, 0, "dynamic", HeadingPolicy(), ("on",), oracle=True, oracle_clearance=c
        )[0]
        for c in (0.5, 0.8)
    }
    wide, narrow = runs[0.8], runs[0.5]
    assert narrow["oracle_feasible"] is True and wide["oracle_feasible"] is True  # this episode
    assert wide["oracle_time_s"] >= narrow["oracle_time_s"]


def test_only_reruns_chosen_episodes_and_draws_them(tmp_path, capsys):
    rc = main(
        ["bench", "sil", "--policy", "heuristic", "--only", "1", "--supervisor", "on"]
        + ["--workers", "1", "--json", "--out", str(tmp_path)]
    )
    assert rc == 0
    res = json.loads(capsys.readouterr().out)
    assert res["episodes"] == 1
    (rec,) = json.loads((tmp_path / "sil.json").read_text())["records"]
    assert rec["episode"] == 1 and rec["episode_seed"] == bench_sil.episode_seed(0, 1)
    pic = tmp_path / "episode_1_on"
    assert (pic / "trajectory.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    report = json.loads((pic / "report.json").read_text())
    assert len(report["goals"]) == 1


def test_lds02_robot_scans_with_the_ld08_geometry():
    """``lidar="lds02"``: the simulated robot's scans have the LD08's varying beam count and
    8 m range, the runtime drives on them, and the summary says which LiDAR ran."""
    from sim.sil import SilSession
    from ugv_stack.messages import Scan
    from ugv_stack.policy.heuristic import HeadingPolicy

    fm, task, _, world_seed = bench_sil.episode_setup(0, 1)
    s = SilSession(
        fm,
        HeadingPolicy(),
        start=task.start,
        seed=world_seed,
        lidar=bench_sil.lidar_config("lds02", world_seed),
    )
    try:
        scans = [m for m in s.robot.advance(3.0) if isinstance(m, Scan)]
    finally:
        s.close()
    counts = {len(m.ranges) for m in scans}
    assert len(scans) >= 10 and all(380 <= n <= 460 for n in counts) and len(counts) > 1
    assert all(m.range_max == 8.0 for m in scans)
    summary, recs = bench_sil.run_bench(
        policy="heuristic", episodes=1, workers=1, supervisor="on", progress=False, lidar="lds02"
    )
    assert summary["lidar"] == "lds02" and recs[0]["ticks"] > 0
    with pytest.raises(UserError, match="--lidar"):
        bench_sil.lidar_config("lds03", 0)
