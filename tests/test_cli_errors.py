"""User mistakes on the command line: one line on stderr naming the problem, no traceback,
no work started. Each case here is one a person made or could make."""

from __future__ import annotations

import importlib.metadata as md
import re
import signal
from pathlib import Path

import pytest
import torch

from ugv_stack.cli import EXTRA_OF, main
from ugv_stack.commands import argtypes
from ugv_stack.commands.demo import demo_status


def one_line_error(capsys, *needles: str) -> str:
    err = capsys.readouterr().err.strip()
    lines = [ln for ln in err.splitlines() if not ln.startswith("pybullet build time")]
    assert len(lines) == 1 and "Traceback" not in err, err
    assert lines[0].startswith("ugv-stack") and " error: " in lines[0], err
    for n in needles:
        assert n in lines[0], (n, lines[0])
    return lines[0]


@pytest.mark.parametrize(
    "argv, needles",
    [
        (["sim", "episode", "--seed", "-5"], ["--seed", ">= 0"]),
        (["eval", "--seed", "-100"], ["--seed"]),
        (["ground", "send", "--x", "nan", "--y", "1", "--crop-id", "a"], ["--x", "finite"]),
        (["ground", "send", "--timeout", "inf", "--x", "1"], ["--timeout"]),
        (["ground", "watch", "--interval", "0"], ["--interval", "> 0"]),
        (["link", "serve", "--max-skew", "-5"], ["--max-skew"]),
        (["train", "--minutes", "-1"], ["--minutes"]),
        (["train", "--checkpoint-every", "0", "--steps", "9"], ["--checkpoint-every"]),
        (["demo", "--timeout", "-1"], ["--timeout"]),
        (["bench", "link", "--telemetry-s", "nan"], ["--telemetry-s"]),
        (["train", "--algo", "foo"], ["--algo", "invalid choice"]),
        (["train", "--encounters", "1.5", "--steps", "9"], ["--encounters", "from 0 to 1"]),
    ],
)
def test_bad_numbers_and_choices_are_argparse_one_liners(argv, needles, capsys):
    with pytest.raises(SystemExit) as e:
        main(argv)
    assert e.value.code == 2
    line = one_line_error(capsys, *needles)
    assert "--help" in line  # points at the usage instead of printing it


def test_argtypes_accept_what_they_promise():
    assert argtypes.finite("-2.5") == -2.5 and argtypes.positive("1e-3") == 1e-3
    assert argtypes.nonneg("0") == 0.0 and argtypes.nonneg_int("0") == 0
    assert argtypes.positive_int("3") == 3
    for f, bad in [
        (argtypes.finite, "inf"),
        (argtypes.positive, "0"),
        (argtypes.nonneg, "-0.1"),
        (argtypes.nonneg_int, "1.5"),
        (argtypes.positive_int, "0"),
    ]:
        with pytest.raises(Exception, match="must be|expected"):
            f(bad)


@pytest.mark.parametrize("text", ['[{"x": NaN, "y": 1}]', '[{"x": 1e999, "y": 1}]', "[" * 50_000])
def test_goal_files_that_are_not_json_are_refused_by_send_and_demo(tmp_path, capsys, text):
    f = tmp_path / "goals.json"
    f.write_text(text + ("]" * 50_000 if text.startswith("[[") else ""))
    assert main(["ground", "send", "--file", str(f), "--timeout", "1"]) == 2
    one_line_error(capsys, "goals.json", "not valid JSON")
    assert main(["demo", "--goals", str(f), "--out", str(tmp_path / "d")]) == 2
    one_line_error(capsys, "goals.json", "not valid JSON")


def test_send_refuses_a_file_and_goal_flags_together(capsys):
    argv = ["ground", "send", "--file", "deploy/fields/demo_goals.geojson", "--x", "2"]
    assert main([*argv, "--y", "2", "--crop-id", "a"]) == 2
    one_line_error(capsys, "--file", "--x, --y, --crop-id")


def test_a_field_file_that_is_not_text_is_named(tmp_path, capsys):
    f = tmp_path / "field.yaml"
    f.write_bytes(b"\xff\xfe\x00garbage")
    assert main(["field", "check", str(f)]) == 2
    one_line_error(capsys, "field.yaml", "not a text file")


def test_train_rejects_bad_settings_before_any_worker(tmp_path, capsys):
    out = str(tmp_path / "run")
    for sets, needle in [
        (["actor_lr=abc"], "--set actor_lr"),
        (["hidden=abc"], "--set hidden"),
        (["n_envs=0"], "--set n_envs: must be > 0"),
        (["buffer_size=-1"], "--set buffer_size"),
        (["batch_size=512", "buffer_size=100"], "batch_size 512 is larger"),
        (["actor_lr=NaN"], "must be finite"),
    ]:
        argv = ["train", "--steps", "9", "--out", out]
        for s in sets:
            argv += ["--set", s]
        assert main(argv) == 2
        one_line_error(capsys, needle)


def test_train_on_a_field_with_nothing_to_spray_is_one_line(tmp_path, capsys):
    f = tmp_path / "bare.yaml"
    f.write_text("name: bare\nsize: [3, 3]\ncrop_rows: []\n")
    assert main(["train", "--steps", "9", "--field", str(f), "--out", str(tmp_path / "r")]) == 2
    one_line_error(capsys, "no plants to spray")
    assert main(["eval", "--field", str(f), "--episodes", "1", "--workers", "2"]) == 2
    one_line_error(capsys, "no plants to spray")


def test_encounters_without_people_are_one_line(tmp_path, capsys):
    argv = ["train", "--encounters", "0.5", "--steps", "9", "--out", str(tmp_path / "r")]
    assert main(argv) == 2
    one_line_error(capsys, "--encounters", "--mode dynamic")
    argv = ["train", "--mode", "dynamic", "--encounter-route", "--steps", "9"]
    assert main([*argv, "--out", str(tmp_path / "r")]) == 2
    one_line_error(capsys, "--encounter-route", "--encounters")


def test_conflict_settings_need_conflict_and_the_trackers_range(tmp_path, capsys):
    base = ["train", "--mode", "dynamic", "--steps", "9", "--out", str(tmp_path / "r")]
    assert main([*base, "--conflict-range-m", "6"]) == 2
    one_line_error(capsys, "--conflict-range-m", "give --conflict")
    assert main([*base, "--conflict", "--conflict-range-m", "9"]) == 2
    one_line_error(capsys, "--conflict-range-m", "at most 8 m", "got 9")
    assert main([*base, "--conflict", "--conflict-horizon-s", "40"]) == 2
    one_line_error(capsys, "--conflict-horizon-s", "at most 30 s", "got 40")


def test_resume_conflicts_are_named(tmp_path, capsys):
    ck = "runs/nope.pt"
    assert main(["train", "--resume", ck, "--init", ck, "--out", str(tmp_path)]) == 2
    one_line_error(capsys, "--resume", "--init")


def test_export_of_a_torn_checkpoint_is_one_line(tmp_path, capsys):
    p = tmp_path / "torn.pt"
    torch.save({"agent": {}, "algo": "td3"}, p)
    assert main(["export", str(p), "--out", str(tmp_path / "m.onnx")]) == 2
    one_line_error(capsys, "torn.pt", "not a complete ugv-stack checkpoint", "config")


def test_run_refuses_a_start_on_a_stone(tmp_path, capsys):
    key = tmp_path / "k.key"
    assert main(["ground", "keygen", "--out", str(key)]) == 0
    capsys.readouterr()
    argv = ["run", "--sim", "--db", str(tmp_path / "q.db"), "--key", str(key)]
    assert main([*argv, "--start", "0.6,4.0,0"]) == 2  # stone 0 of the demo field
    one_line_error(capsys, "--start", "stone")


def test_run_needs_exactly_one_robot_and_keeps_the_ros_routers_port_free(tmp_path, capsys):
    key = tmp_path / "k.key"
    assert main(["ground", "keygen", "--out", str(key)]) == 0
    capsys.readouterr()
    argv = ["run", "--db", str(tmp_path / "q.db"), "--key", str(key)]
    assert main(argv) == 2
    one_line_error(capsys, "--sim", "--ros")
    assert main([*argv, "--sim", "--ros"]) == 2
    one_line_error(capsys, "not both")
    # The ground link's default listener (7447) is rmw_zenohd's port: refused before opening.
    assert main([*argv, "--ros"]) == 2
    one_line_error(capsys, "port 7447", "--listen")
    assert not (tmp_path / "q.db").exists()  # no work started
    assert main([*argv, "--sim", "--record", str(tmp_path / "bag")]) == 2
    one_line_error(capsys, "--record", "only with --ros")
    assert main([*argv, "--sim", "--domain", "0"]) == 2
    one_line_error(capsys, "--domain", "only with --ros")
    ros = [*argv, "--ros", "--listen", "tcp/127.0.0.1:7448"]
    assert main([*ros, "--namespace", "farm/a*"]) == 2
    one_line_error(capsys, "--namespace", "'a*'")
    assert main([*argv, "--sim", "--start", "resume"]) == 2
    one_line_error(capsys, "--start resume", "only with --ros")
    assert not (tmp_path / "bag").exists() and not (tmp_path / "q.db").exists()


def test_watchdog_names_a_bad_namespace_timeout_or_config_before_waiting_for_a_router(
    tmp_path, capsys
):
    assert main(["watchdog", "--namespace", "farm/a*"]) == 2
    one_line_error(capsys, "--namespace", "'a*'")
    with pytest.raises(SystemExit) as e:
        main(["watchdog", "--timeout", "0"])
    assert e.value.code == 2
    one_line_error(capsys, "--timeout", "positive")
    with pytest.raises(SystemExit):
        main(["watchdog", "--timeout", "0.1"])  # below two of the service's command periods
    one_line_error(capsys, "--timeout", "too short")
    assert main(["watchdog", "--ros-connect", "tcp/127.0.0.1"]) == 2  # zenoh would retry forever
    one_line_error(capsys, "tcp/127.0.0.1", "HOST:PORT")
    before = signal.getsignal(signal.SIGINT)
    assert main(["watchdog", "--ros-config", str(tmp_path / "none.json5")]) == 2
    assert signal.getsignal(signal.SIGINT) is before  # its handlers are gone with it
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "none.json5" in err[0] and "not found" in err[0]


def test_start_resume_needs_an_anchor_saved_in_the_queue(tmp_path, capsys):
    from ugv_stack.bridge.link_process import free_port

    key = tmp_path / "k.key"
    assert main(["ground", "keygen", "--out", str(key)]) == 0
    capsys.readouterr()
    argv = ["run", "--ros", "--db", str(tmp_path / "q.db"), "--key", str(key),
            "--listen", f"tcp/127.0.0.1:{free_port()}", "--start", "resume"]  # fmt: skip
    assert main(argv) == 2
    one_line_error(capsys, "--start resume", "no saved anchor", "--start x,y,yaw")
    from ugv_stack.bridge.resume import AnchorStore, SavedAnchor, field_fingerprint
    from ugv_stack.field import DEMO_FIELD, load_field
    from ugv_stack.messages import Pose2D

    fp = field_fingerprint(load_field(DEMO_FIELD))
    for robot, field, needle in (
        ("ugv2", fp, "for robot 'ugv2'"),
        ("ugv1", "0" * 16, "another field"),
    ):
        store = AnchorStore(tmp_path / "q.db")
        store.save(SavedAnchor(Pose2D(1, 2, 0), Pose2D(0, 0, 0), "ab", 5, robot, "", field, 1.0))
        store.close()
        assert main(argv) == 2
        one_line_error(capsys, "--start resume", needle)


def test_demo_status_says_whether_the_job_was_done_safely():
    ok = {"plant_contacts": 0, "person_contacts_while_moving": 0, "gave_up": False}
    assert demo_status(ok) == 0
    assert demo_status({**ok, "gave_up": True}) == 1
    assert demo_status({**ok, "plant_contacts": 1}) == 1
    assert demo_status({**ok, "person_contacts_while_moving": 2}) == 1
    assert demo_status({k: v for k, v in ok.items() if k != "gave_up"}) == 0  # in-process demo


def test_keygen_names_a_folder_and_a_bad_robot_name(tmp_path, capsys):
    assert main(["ground", "keygen", "--out", str(tmp_path), "--force"]) == 2
    one_line_error(capsys, "is a folder")
    assert not list(tmp_path.iterdir())  # no stray temporary key left behind
    assert main(["ground", "keygen", "--robot", "a/b*", "--out", str(tmp_path / "k")]) == 2
    one_line_error(capsys, "--robot", "'a/b*'")


def test_demo_takes_the_goal_files_that_ground_send_takes(tmp_path):
    """A plain list of goals without schema, ids or times (what a ground-station script
    writes) is a valid demo goal file, with the same deterministic ids as ``ground send``."""
    from ugv_stack.commands.demo import load_goals_file
    from ugv_stack.commands.ground import load_goal_file
    from ugv_stack.field import DEMO_FIELD, load_field

    f = tmp_path / "list.json"
    f.write_text(
        '[{"x": 2.7, "y": 2.8, "crop_id": "R3-P5"}, {"x": 3.0, "y": 2.8, "crop_id": "R3-P6"}]'
    )
    goals = load_goals_file(f, load_field(DEMO_FIELD))
    sent = load_goal_file(f)
    assert sorted(g.goal_id for g in goals) == sorted(g["goal_id"] for g in sent)
    assert {g.crop_id for g in goals} == {"R3-P5", "R3-P6"}


def test_demo_gui_without_a_display_is_one_line(tmp_path, capsys, monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    assert main(["demo", "--gui", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "--gui: running in one process" in err  # --gui implies --in-process
    assert "needs a display" in err.strip().splitlines()[-1] and "Traceback" not in err


def test_link_serve_refuses_a_telemetry_rate_that_would_flood_the_link(tmp_path, capsys):
    argv = ["link", "serve", "--robot", "ugv1", "--db", str(tmp_path / "q.db")]
    assert main([*argv, "--telemetry-hz", "1e9"]) == 2
    one_line_error(capsys, "--telemetry-hz", "at most 50 Hz")
    assert not (tmp_path / "q.db").exists()  # refused before anything was opened


def test_a_model_that_sees_people_beyond_the_scan_range_names_the_flag(tmp_path, capsys):
    """A model trained to see people to 8 m (an LDS-02) under the default 3.5 m scan range:
    `run` and `bench sil` refuse it in one line that names --scan-range-m, before any work."""
    from test_eval_policy import _onnx_model

    from ugv_stack.policy.observation import DEFAULT_LAYOUT, ObservationLayout

    lay = ObservationLayout(**{**DEFAULT_LAYOUT.with_conflict().to_dict(), "people_range_m": 8.0})
    model = str(_onnx_model(tmp_path / "far.onnx", lay.size, lay))
    key = tmp_path / "k.key"
    assert main(["ground", "keygen", "--out", str(key)]) == 0
    capsys.readouterr()
    run = ["run", "--sim", "--db", str(tmp_path / "q.db"), "--key", str(key), "--model", model]
    assert main(run) == 2
    one_line_error(capsys, "--scan-range-m", "people to 8 m", "reaches 3.5 m")
    assert not (tmp_path / "q.db").exists()  # refused before the goal queue was opened
    sil = ["bench", "sil", "--model", model, "--episodes", "1", "--workers", "1"]
    assert main([*sil, "--lidar", "lds02", "--scan-range-m", "6"]) == 2
    one_line_error(capsys, "--scan-range-m", "people to 8 m", "reaches 6 m")
    with pytest.raises(SystemExit):
        main([*sil, "--scan-range-m", "0.1"])
    one_line_error(capsys, "--scan-range-m", "from 0.5 to 30")


@pytest.mark.parametrize("package, extra", [("numba", "the core"), ("torch", "'train' extra")])
def test_a_missing_package_is_one_line_naming_what_to_install(package, extra):
    """An installation without a package a command needs (a robot without numba, a ground
    station without torch): one line naming the package and what installs it, no traceback."""
    import subprocess
    import sys

    code = (
        "import sys\n"
        f"sys.modules[{package!r}] = None\n"  # as if it were not installed
        "from ugv_stack.cli import main\n"
        "args = ['bench', 'runtime', '--goals', '1', '--json'] if sys.argv[1] == 'numba' else "
        "['export', 'nowhere.pt', '--out', 'nowhere.onnx']\n"
        "sys.exit(main(args))\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code, package], capture_output=True, text=True, timeout=120
    )
    err = out.stderr.strip()
    assert out.returncode == 1 and "Traceback" not in err, err
    assert len(err.splitlines()) == 1 and err.startswith("ugv-stack: error:"), err
    assert repr(package) in err and extra in err, err


def _dist_key(name: str) -> str:
    """A distribution's name as PEP 503 normalises it ("stable_baselines3" = "stable-baselines3")."""
    return re.sub(r"[-_.]+", "-", name).lower()


def test_the_missing_package_hint_agrees_with_pyproject_s_extras():
    """``cli.EXTRA_OF`` (import name -> extra, written by hand because import names are not
    distribution names) names, for each optional package, the extra that pyproject.toml lists it
    in, and leads to every installed package of the extras by one of its import names."""
    tomllib = pytest.importorskip("tomllib")  # Python 3.11+
    extras = tomllib.loads((Path(__file__).parents[1] / "pyproject.toml").read_text())["project"][
        "optional-dependencies"
    ]
    extra_of_dist = {
        _dist_key(re.split(r"[<>=!~\[; ]", req, maxsplit=1)[0]): extra
        for extra, reqs in extras.items()
        if extra != "dev"
        for req in reqs
        if not req.startswith("ugv-stack")
    }
    dists_of_import = md.packages_distributions()
    for name, extra in EXTRA_OF.items():
        dists = {_dist_key(d) for d in dists_of_import.get(name, [name])}
        assert {extra_of_dist.get(d) for d in dists} == {extra}, (name, extra, dists)
    names_of_dist: dict[str, set[str]] = {}
    for name, dists in dists_of_import.items():
        for d in dists:
            names_of_dist.setdefault(_dist_key(d), set()).add(name)
    for d, extra in extra_of_dist.items():
        if d in names_of_dist:  # installed: one of its import names leads to its extra
            assert any(EXTRA_OF.get(n) == extra for n in names_of_dist[d]), (d, extra)
