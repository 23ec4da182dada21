"""``ugv/FarmNav-v2``: Gymnasium contract, promised info keys, determinism, observation path."""

import math

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import sim
from sim.env import FarmNavEnv
from sim.randomization import DomainRandomization
from ugv_stack.field import DEMO_FIELD, load_field
from ugv_stack.perception.scan import clean_scan, scan_sectors
from ugv_stack.policy.observation import ObservationLayout, build_observation

INFO_KEYS = {
    "outcome",
    "reward_terms",
    "pose",
    "goal",
    "subgoal",
    "path_length_m",
    "travelled_m",
    "min_person_dist_m",
    "is_success",
}


@pytest.fixture(scope="module")
def demo():
    return load_field(DEMO_FIELD)


def test_gymnasium_check_env_passes(demo):
    env = FarmNavEnv(mode="dynamic", field=demo)
    check_env(env, skip_render_check=True)
    env.close()


def test_registered_and_makes_with_kwargs():
    assert sim.ENV_ID in gym.registry
    env = gym.make(sim.ENV_ID, mode="static", field=str(DEMO_FIELD), reward="progress")
    obs, info = env.reset(seed=0)
    assert obs.shape == (44,) and obs.dtype == np.float32
    assert set(info) >= INFO_KEYS
    env.close()


def _rollout(env, seed, n=60):
    obs, info = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    trace = [obs.astype(np.float64)]
    for _ in range(n):
        obs, r, term, trunc, info = env.step(rng.uniform(-1, 1, 2).astype(np.float32))
        trace += [obs.astype(np.float64), np.array(info["pose"]), [r]]
        if term or trunc:
            break
    return np.concatenate(trace)


@pytest.mark.parametrize("mode", ["static", "dynamic"])
def test_same_seed_same_episode_bit_for_bit(mode):
    kw = {"mode": mode, "randomize": DomainRandomization()}
    a, b = FarmNavEnv(**kw), FarmNavEnv(**kw)
    first = _rollout(a, 11)
    assert np.array_equal(first, _rollout(b, 11))
    _rollout(a, 12)  # history must not matter
    assert np.array_equal(first, _rollout(a, 11))
    assert not np.array_equal(first, _rollout(b, 13))
    a.close()
    b.close()


def test_info_keys_and_observation_bounds(demo):
    env = FarmNavEnv(mode="dynamic", field=demo)
    obs, info = env.reset(seed=3)
    assert set(info) >= INFO_KEYS and info["outcome"] is None and info["reward_terms"] == {}
    rng = np.random.default_rng(0)
    for _ in range(80):
        obs, r, term, trunc, info = env.step(rng.uniform(-1, 1, 2))
        assert env.observation_space.contains(obs)
        assert set(info) >= INFO_KEYS
        assert math.isclose(r, sum(info["reward_terms"].values()))
        assert info["is_success"] == (info["outcome"] == "success")
        if term or trunc:
            assert info["outcome"] is not None
            break
        assert info["outcome"] is None
    env.close()


def test_observation_is_built_by_the_onboard_code(demo):
    env = FarmNavEnv(mode="static", field=demo, lidar=sim.lidar.LidarConfig(noise_std=0.0))
    obs, info = env.reset(seed=5)
    obs, *_, info = env.step(np.array([0.5, -0.2]))
    obs, *_, info = env.step(np.array([0.5, -0.2]))  # a new scan every other step at 5 Hz
    lay = ObservationLayout()
    minima = scan_sectors(clean_scan(env.last_scan), lay.n_sectors, lay.fov_rad).minima
    x, y, yaw = info["pose"]
    sx, sy = info["subgoal"]
    ang = math.atan2(sy - y, sx - x) - yaw
    ang = math.atan2(math.sin(ang), math.cos(ang))
    ref = build_observation(lay, minima, math.hypot(sx - x, sy - y), ang, (0.5, -0.2))
    np.testing.assert_allclose(obs, ref, atol=1e-6)


def test_latency_delays_the_sensor_terms(demo):
    lat = DomainRandomization(None, None, (2, 2), None, None, None)
    quiet = sim.lidar.LidarConfig(noise_std=0.0)
    env = FarmNavEnv(mode="static", field=demo, randomize=lat, lidar=quiet)
    ref = FarmNavEnv(mode="static", field=demo, lidar=quiet)
    o1, _ = env.reset(seed=4)
    o2, _ = ref.reset(seed=4)
    seq1, seq2 = [o1], [o2]
    for _ in range(6):
        seq1.append(env.step(np.array([1.0, 0.3]))[0])
        seq2.append(ref.step(np.array([1.0, 0.3]))[0])
    # sensor part (scan sectors, goal terms) lags 2 steps; previous action is current
    np.testing.assert_array_equal(seq1[6][:42], seq2[4][:42])
    np.testing.assert_array_equal(seq1[6][42:], seq2[6][42:])


def test_time_limit_and_field_seed_pool():
    env = FarmNavEnv(mode="static", field_seeds=[5, 6])
    names = set()
    for s in range(6):
        _, info = env.reset(seed=s)
        names.add(info["field_name"])
        assert env._max_steps == math.ceil((2.5 * info["path_length_m"] / 0.22 + 20.0) / 0.1 - 1e-9)
    assert names <= {"generated-5", "generated-6"} and len(names) == 2
    env.close()


def test_rgb_render(demo):
    env = FarmNavEnv(mode="dynamic", field=demo, render_mode="rgb_array")
    env.reset(seed=0)
    env.step(np.array([1.0, 0.0]))
    img = env.render()
    assert img.ndim == 3 and img.shape[2] == 3 and img.dtype == np.uint8 and img.std() > 0
    env.close()


def _walkway_share(planner, path) -> float:
    """Share of a path's length [m] that lies in people's walkways (0.05 m samples)."""
    seg = np.diff(path, axis=0)
    lens = np.hypot(seg[:, 0], seg[:, 1])
    pts = np.vstack(
        [
            path[i] + seg[i] * f
            for i in range(len(seg))
            for f in np.arange(0, 1, 0.05 / max(lens[i], 1e-9))
        ]
    )
    return float(np.mean([planner.in_walkway(x, y) for x, y in pts]))


def test_subgoals_follow_the_runtimes_plan_not_the_shortest_path(demo):
    """v2: the path the sub-goals follow is the runtime's walkway-aware plan; on the demo field
    (people on the headlands) it spends less of its length in walkways than the shortest path,
    on average over episodes, and "shortest" restores v1's path."""
    from ugv_stack.global_planner import GlobalPlanner
    from ugv_stack.runtime import Runtime, RuntimeConfig

    planner = GlobalPlanner(demo)
    new, old = (
        FarmNavEnv(mode="dynamic", field=demo),
        FarmNavEnv(mode="dynamic", field=demo, global_plan="shortest"),
    )
    shares_new, shares_old = [], []
    for seed in range(12):
        new.reset(seed=seed)
        old.reset(seed=seed)
        t = new.task
        assert np.allclose(old.global_path, old.task.path)
        expect = planner.plan((t.start.x, t.start.y), t.goal)
        assert np.allclose(new.global_path, expect)
        assert np.hypot(*(new.global_path[-1] - np.asarray(t.goal))) < 1e-9
        shares_new.append(_walkway_share(planner, new.global_path))
        shares_old.append(_walkway_share(planner, old.global_path))
    assert np.mean(shares_new) < np.mean(shares_old) - 0.1
    # The same plan the onboard runtime makes for that start and goal.
    rt = Runtime(lambda obs: (0.0, 0.0), demo, RuntimeConfig())
    assert np.allclose(rt.planner.plan((t.start.x, t.start.y), t.goal), new.global_path)
    new.close()
    old.close()
    with pytest.raises(ValueError, match="global_plan"):
        FarmNavEnv(global_plan="straight")


def test_people_estimates_can_come_from_the_onboard_tracker():
    """With ``people_estimates="tracker"`` the people entries are the onboard tracker's tracks
    of the simulated scans: a parked robot 1.5 m from ARENA's walker (x = 1 m, 1 m/s) sees it
    where and as fast as it walks, and deterministically."""
    from tests.sim_fixtures import ARENA

    with pytest.raises(ValueError, match="people_estimates must be one of"):
        FarmNavEnv(mode="dynamic", field=ARENA, people_estimates="oracle")
    opts = {"start": (2.5, 2.0, math.pi), "goal": (3.6, 2.0)}
    runs = []
    for _ in range(2):
        env = FarmNavEnv(mode="dynamic", field=ARENA, people_estimates="tracker")
        env.reset(seed=3, options=opts)
        errs, seen = [], []
        for _ in range(30):  # 3 s parked
            env.step(np.array([-1.0, 0.0]))
            pos, vel = env._people_seen()
            seen.append(pos.copy())
            truth_p, truth_v = env.world.people_positions()[0], env.world.people_velocities()[0]
            if len(pos):
                i = int(np.argmin(np.hypot(*(pos - truth_p).T)))
                errs.append((np.hypot(*(pos[i] - truth_p)), np.hypot(*(vel[i] - truth_v))))
        runs.append(seen)
        env.close()
    # Nothing before a track is confirmed (three scans at 5 Hz), which the noise model lacks.
    assert [len(p) for p in runs[0][:3]] == [0, 0, 0]
    assert len(errs) >= 20
    late = np.array(errs[-10:])  # the walker turns back at y = 3.4 m in these 10 steps
    assert late[:, 0].max() < 0.25 and late[:, 1].max() < 1.0, late
    assert np.median(late[:, 0]) < 0.1 and np.median(late[:, 1]) < 0.2, late
    for a, b in zip(*runs, strict=True):  # same seed, same tracks
        np.testing.assert_array_equal(a, b)


def test_command_contact_uses_the_observations_people_and_pose():
    """The distill teacher's command check: holding (0, 0) is the observation's standing
    motion entry (same estimates, same pose); without people entries it is inf."""
    from tests.sim_fixtures import ARENA
    from ugv_stack.policy.motions import MOTIONS
    from ugv_stack.policy.observation import DEFAULT_LAYOUT

    lay = DEFAULT_LAYOUT.with_walkway().with_conflict(True, walkways=True).with_motions()
    opts = {"start": (2.0, 2.0, math.pi), "goal": (3.6, 2.0)}
    env = FarmNavEnv(mode="dynamic", field=ARENA, layout=lay)
    obs, _ = env.reset(seed=3, options=opts)
    stand = lay.motion_offset + MOTIONS.index((0.0, 0.0, 0.0, 0.0))
    checked = 0
    for _ in range(20):
        c = env.command_contact(0.0, 0.0)[0]
        if math.isfinite(c):
            assert obs[stand] == pytest.approx(
                min(max(c, 0.0) / lay.conflict_norm_m, 1.0), abs=1e-6
            )
            checked += 1
        obs, *_ = env.step(np.array([-1.0, 0.0]))
    assert checked >= 15
    plain = FarmNavEnv(mode="dynamic", field=ARENA)
    plain.reset(seed=3, options=opts)
    assert plain.command_contact(0.0, 0.0) == (math.inf, math.inf)
