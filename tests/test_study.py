"""Reference answers (agents.planning), the compare command's guards, and the RL study pipeline."""

import json
import math
import os
import pickle
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

from agents.compare import main as compare_main
from agents.planning import (
    LookaheadPolicy,
    RolloutPolicy,
    StepsOptimumPolicy,
    replay_steps_optimum,
    steps_optimum,
)
from agents.policies import make_policy
from agents.study import (
    StudyError,
    episode_return,
    load_study,
    mean_ci,
    parse_study,
    run_study,
    two_level_ci,
)
from agents.study import main as study_main
from qbm_env import QBMConfig, Simulation
from qbm_env.envs.qbm import QBMEnv


# --------------------------------------------------------------------------- agents.compare
@pytest.mark.parametrize(
    "typo",
    [
        ["--policies", "extremall"],
        ["--policies", "sb3:no/such/model.zip"],
        ["--reward", "regert"],
        ["--observation", "interfac"],
        ["--seeds", "5-3"],
        ["--seeds", "0-x"],
        ["--jobs", "0"],
        ["--eta", "-1"],
    ],
)
def test_compare_rejects_a_typo_before_it_touches_the_results(tmp_path, typo, capsys):
    out = tmp_path / "cmp"
    out.mkdir()
    log = out / "episodes.jsonl"
    log.write_text('{"policy": "extremal", "seed": 0}\n')
    args = ["--policies", "extremal", "--seeds", "0", "--width", "6", "--height", "6"]
    assert compare_main([*args, "--out", str(out), *typo]) == 2
    assert log.read_text() == '{"policy": "extremal", "seed": 0}\n'
    assert "error:" in capsys.readouterr().err


def test_compare_rejects_an_output_path_under_a_file(tmp_path):
    (tmp_path / "file").write_text("")
    args = ["--policies", "extremal", "--seeds", "0", "--width", "6", "--height", "6"]
    assert compare_main([*args, "--out", str(tmp_path / "file" / "cmp")]) == 2


def test_compare_without_matplotlib_writes_its_tables_and_notes_the_figure(
    tmp_path, monkeypatch, capsys
):
    monkeypatch.setitem(sys.modules, "matplotlib", None)  # import matplotlib -> ImportError
    out = tmp_path / "cmp"
    args = ["--policies", "extremal", "--seeds", "0", "--width", "6", "--height", "6"]
    assert compare_main([*args, "--out", str(out)]) == 0
    assert (out / "compare.md").is_file() and not (out / "cracks.png").exists()
    notes = [line for line in capsys.readouterr().err.splitlines() if "cracks.png" in line]
    assert len(notes) == 1 and "matplotlib" in notes[0]


# --------------------------------------------------------------------------- steps optimum
def brute_force_fewest_bonds(config):
    """Breadth-first search over every reachable crack (all valid actions, the simulator)."""
    sim = Simulation(config, seed=0, track_interface_history=False)
    frontier = {frozenset(sim.order): sim}
    while frontier:
        following = {}
        for key, state in frontier.items():
            snapshot = pickle.dumps(state)
            for bond, logy in zip(state.interface.tolist(), state.log_y().tolist(), strict=True):
                if not math.isfinite(logy) or key | {bond} in following:
                    continue
                child = pickle.loads(snapshot)
                child.break_bond(bond)
                if child.done:
                    return child.n_broken
                following[key | {bond}] = child
        frontier = following
    raise AssertionError("no breakdown reachable")


@pytest.mark.parametrize(
    "width, height, boundary, interface, eta",
    [
        (4, 2, "periodic", "node", 1.0),
        (4, 2, "periodic", "triangle", 1.0),
        (6, 2, "periodic", "node", 1.0),
        (4, 4, "periodic", "triangle", 1.0),
        (4, 4, "periodic", "triangle", 0.0),
        (4, 3, "free", "node", 1.0),
        (5, 3, "free", "node", 1.0),
        (5, 3, "free", "triangle", 1.0),
        (6, 4, "free", "triangle", 1.0),
    ],
)
def test_steps_optimum_equals_a_brute_force_search(width, height, boundary, interface, eta):
    config = QBMConfig(width=width, height=height, boundary=boundary, interface=interface, eta=eta)
    opt = steps_optimum(config)
    assert opt.n_broken == brute_force_fewest_bonds(config)
    sim = replay_steps_optimum(config, seed=7)
    assert sim.stop_reason == "disconnected" and sim.n_broken == opt.n_broken


@pytest.mark.parametrize("boundary", ["periodic", "free"])
@pytest.mark.parametrize("interface", ["node", "triangle"])
@pytest.mark.parametrize("grips", ["rigid", "affine"])
def test_steps_optimum_is_played_by_its_policy_on_any_realization(boundary, interface, grips):
    config = QBMConfig(width=12, height=10, boundary=boundary, interface=interface, grips=grips)
    opt = steps_optimum(config)
    # a straight cut: two dual edges per row (one fewer when the seed sits on the edge)
    assert opt.n_broken == (2 * 10 if boundary == "periodic" else 2 * 10 - 1)
    env = QBMEnv.from_config(config, reward="steps", invalid_action="error")
    policy = StepsOptimumPolicy()
    for seed in (0, 1):
        obs, _ = env.reset(seed=seed)
        total, done = 0.0, False
        while not done:
            obs, reward, terminated, truncated, info = env.step(policy.act(obs, env))
            total += reward
            done = terminated or truncated
        assert info["stop_reason"] == "disconnected" and total == -(opt.n_broken - 1)


def test_steps_optimum_refuses_the_unloaded_breakdown_of_beta_zero():
    with pytest.raises(ValueError, match="beta = 0"):
        steps_optimum(QBMConfig(width=6, height=6, beta=0.0))
    assert steps_optimum(QBMConfig(width=6, height=6, beta=0.0, eta=0.0)).n_broken == 12


# --------------------------------------------------------------------------- look-ahead
@pytest.mark.parametrize("objective", ["strength", "energy"])
def test_lookahead_takes_the_best_successor_of_every_valid_action(objective):
    env = QBMEnv.from_config(QBMConfig(width=8, height=8), reward=objective)
    obs, _ = env.reset(seed=3)
    for _ in range(3):
        env.step(env.extremal_action())
    policy = make_policy(f"lookahead:{objective}")
    assert isinstance(policy, LookaheadPolicy)
    chosen = policy.act(obs, env)
    scores = {}
    for action in env.action_candidates().actions.tolist():
        copy = pickle.loads(pickle.dumps(env))
        _, reward, _, _, info = copy.step(action)
        scores[action] = (reward, info["log_y_min"])
    best = max(scores.values())
    assert scores[chosen][0] == pytest.approx(best[0], abs=1e-12)
    assert scores[chosen][1] == pytest.approx(best[1], abs=1e-9)
    with pytest.raises(ValueError, match="objective"):
        make_policy("lookahead:steps")


# --------------------------------------------------------------------------- statistics
def test_mean_ci_is_the_t_interval_and_returns_follow_the_reward_weights():
    m, half, n = mean_ci([1.0, 2.0, 3.0, None, float("nan")])
    assert (m, n) == (2.0, 3) and half == pytest.approx(4.302653 / math.sqrt(3), rel=1e-6)
    rec = {"components": {"regret": -2.0, "strength": 0.5, "energy": 1.0, "step": -9.0}}
    assert episode_return(rec, "regret") == -2.0
    assert episode_return(rec, "steps") == -9.0
    assert episode_return(rec, "strength") == 0.5


def test_two_level_interval_includes_the_spread_between_trainings():
    rng = np.random.default_rng(0)
    lattice = rng.normal(0.0, 1.0, 100)  # what the evaluation seeds share
    same = np.stack([lattice + rng.normal(0.0, 0.1, 100) for _ in range(3)])
    m, half = two_level_ci(same)
    _, t_half, _ = mean_ci(same.mean(axis=0))
    assert m == pytest.approx(same.mean()) and half == pytest.approx(t_half, rel=0.25)
    # trainings that differ by +-2: the per-seed means hide it, the two-level interval does not
    apart = same + np.array([-2.0, 0.0, 2.0])[:, None]
    _, apart_half = two_level_ci(apart)
    assert mean_ci(apart.mean(axis=0))[1] == pytest.approx(t_half)
    assert apart_half > 5 * t_half
    holes = apart.copy()
    holes[1, :50] = np.nan
    assert math.isfinite(two_level_ci(holes)[1])
    assert two_level_ci(apart) == two_level_ci(apart)  # fixed generator
    assert all(math.isnan(v) for v in two_level_ci(np.full((3, 4), np.nan)))


# --------------------------------------------------------------------------- the study
TINY = """
[evaluation]
seeds = "100-102"
baselines = ["extremal", "random"]

[training]
seeds = [0]
timesteps = 128
hyperparameters = { n_envs = 1, n_steps = 64, batch_size = 32 }

[[agents]]
name = "mppo"
algo = "maskable_ppo"
observation = "interface"

[[agents]]
name = "ppo"
algo = "ppo"
observation = "candidates"

[[tasks]]
name = "steps-8"
reward = "steps"
model = { width = 8, height = 8 }
references = ["steps_optimum"]
"""


def test_the_checked_in_study_config_parses():
    """agents/studies/rl.toml: every task's agent table names an agent that trains there."""
    study = load_study(Path(__file__).parents[1] / "agents" / "studies" / "rl.toml")
    names = {t.name for t in study.tasks}
    assert {"steps-32", "strength-32", "regret-32", "steps-64", "strength-64"} <= names
    for task in study.tasks:
        for agent in study.agents_of(task):
            assert study.hyperparameters_of(task, agent)["gamma"] == 1.0


def test_study_config_errors_name_the_key(tmp_path):
    import tomllib

    raw = tomllib.loads(TINY)
    assert [t.name for t in parse_study(raw).tasks] == ["steps-8"]
    for change, match in [
        (lambda r: r["tasks"][0].update(rewrd="x"), r"tasks\[0\]: unknown key"),
        (lambda r: r["tasks"][0].update(reward="speed"), r"tasks\[0\].reward='speed'"),
        (lambda r: r["evaluation"].update(baselines=["random"]), "must include 'extremal'"),
        (lambda r: r["evaluation"].update(baselines=["extremal", "nobody"]), "nobody"),
        (lambda r: r["agents"][0].update(algo="dqn"), r"agents\[0\].algo='dqn'"),
        (lambda r: r["training"].update(timesteps=0), "training.timesteps=0"),
        (lambda r: r["training"].update(seeds=[0, -1]), "training.seeds=-1: must be an integer"),
        (lambda r: r["training"].update(seeds=[2**32]), "training.seeds=4294967296"),
        (lambda r: r["tasks"][0]["model"].update(width=2), r"tasks\[0\].model"),
    ]:
        bad = tomllib.loads(TINY)
        change(bad)
        with pytest.raises(StudyError, match=match):
            parse_study(bad)
    path = tmp_path / "bad.toml"
    path.write_text("[evaluation\n")
    with pytest.raises(StudyError, match="not valid TOML"):
        load_study(path)
    assert study_main(["--config", str(path), "--out", str(tmp_path / "o")]) == 2
    assert not (tmp_path / "o").exists()


def test_the_whole_study_runs_small_and_resumes(tmp_path):
    config = tmp_path / "tiny.toml"
    config.write_text(TINY)
    out = tmp_path / "study"
    study = load_study(config)
    assert study_main(["--config", str(config), "--out", str(out)]) == 0

    episodes = out / "episodes.jsonl"
    lines = episodes.read_text().splitlines()
    keys = sorted((json.loads(x)["policy"], json.loads(x)["seed"]) for x in lines)
    names = ["extremal", "mppo/s0", "ppo/s0", "random", "steps_optimum"]
    assert keys == [(p, s) for p in names for s in (100, 101, 102)]
    table = (out / "steps-8" / "table.md").read_text()
    for name in names:
        assert f"| {name} | 3 |" in table
    summary = json.loads((out / "summary.json").read_text())
    rows = {r["policy"]: r for r in summary["tasks"]["steps-8"]["rows"]}
    assert rows["steps_optimum"]["n_broken"] == steps_optimum(study.tasks[0].config).n_broken
    assert rows["extremal"]["d_n_broken"] == 0  # compared with itself ...
    assert rows["steps_optimum"]["d_return"] >= 0  # ... the optimum is never worse
    for name in ("cracks.png", "curves.png", "curves.csv", "table.csv"):
        assert (out / "steps-8" / name).stat().st_size > 0
    assert summary["tasks"]["steps-8"]["curves"]["mppo/s0"][0][0] > 0

    # interrupted: a training lost its result, an episode line is cut short, one is missing
    run = out / "steps-8" / "train" / "ppo-s0"
    (run / "env_options.json").unlink()
    kept = out / "steps-8" / "train" / "mppo-s0" / "model.zip"
    stamp = kept.stat().st_mtime_ns
    drop = [x for x in lines if '"policy": "random"' in x and '"seed": 101' in x][0]
    rest = [x for x in lines if x != drop and '"policy": "ppo/s0"' not in x]
    episodes.write_text("\n".join(rest) + "\n" + drop[:40])
    # links planted where the report writes are replaced, their targets left alone
    target = tmp_path / "elsewhere.txt"
    target.write_text("keep")
    for name in ("report.md", "summary.json", "steps-8/table.md", "steps-8/curves.csv"):
        (out / name).unlink()
        (out / name).symlink_to(target)
    run_study(study, out, log=lambda text: None)
    assert target.read_text() == "keep"
    assert not any((out / n).is_symlink() for n in ("report.md", "summary.json"))
    again = episodes.read_text().splitlines()
    assert sorted((json.loads(x)["policy"], json.loads(x)["seed"]) for x in again) == keys
    assert (run / "env_options.json").is_file() and kept.stat().st_mtime_ns == stamp
    assert np.isfinite(json.loads((out / "summary.json").read_text())["costs"]["train"]["cpu_time"])

    # --docs fills the marked block of docs/rl-study.md and copies the figures beside it
    docs = tmp_path / "docs"
    docs.mkdir()
    block = "<!-- rl-study-report:start -->\nold\n<!-- rl-study-report:end -->\n"
    (docs / "rl-study.md").write_text("# RL study\n\nkept\n" + block + "end\n")
    argv = ["--config", str(config), "--out", str(out), "--only", "report", "--docs", str(docs)]
    assert study_main(argv) == 0
    page = (docs / "rl-study.md").read_text()
    assert page.startswith("# RL study\n\nkept\n") and page.endswith("end\n") and "old" not in page
    assert "#### steps-8: reward 'steps'" in page and "| steps_optimum | 3 |" in page
    assert "](rl-study/steps-8-curves.png)" in page
    assert (docs / "rl-study" / "steps-8-cracks.png").stat().st_size > 0
    (docs / "rl-study.md").write_text("no block\n")
    assert study_main(argv) == 2


def test_rollout_of_the_extremal_rule_is_never_weaker_than_it():
    config = QBMConfig(width=8, height=8)
    policy = make_policy("rollout:strength:3")
    assert isinstance(policy, RolloutPolicy) and policy.name == "rollout:strength:3"
    gains = []
    for seed in (0, 1, 2):
        returns = []
        for p in (make_policy("extremal"), policy):
            env = QBMEnv.from_config(config, reward="strength", metrics=())
            obs, _ = env.reset(seed=seed)
            total, done = 0.0, False
            while not done:
                obs, reward, terminated, truncated, _ = env.step(p.act(obs, env))
                total, done = total + reward, terminated or truncated
            returns.append(total)
        gains.append(returns[1] - returns[0])
    assert min(gains) >= -1e-12 and max(gains) > 0
    for bad in ("rollout:strength", "rollout:strength:0", "rollout:energy:2"):
        with pytest.raises(ValueError, match="rollout"):
            make_policy(bad)


def test_the_study_runs_its_jobs_on_a_dask_cluster(tmp_path):
    import tomllib

    distributed = pytest.importorskip("dask.distributed")
    study = parse_study(tomllib.loads(TINY))
    with (
        distributed.LocalCluster(
            n_workers=1, threads_per_worker=1, processes=False, dashboard_address=None
        ) as cluster,
        distributed.Client(cluster) as client,
    ):
        run_study(study, tmp_path, scheduler=client, stages=["references"], log=lambda t: None)
    lines = (tmp_path / "episodes.jsonl").read_text().splitlines()
    assert sorted(json.loads(x)["policy"] for x in lines) == sorted(
        ["extremal", "random", "steps_optimum"] * 3
    )
    costs = json.loads((tmp_path / "costs.json").read_text())
    assert costs["references"]["episodes"] == 9


def test_a_stopped_stage_keeps_the_wall_time_of_its_finished_jobs(tmp_path):
    import tomllib

    study = parse_study(tomllib.loads(TINY))

    def stop_after_the_first_job(line: str) -> None:
        if line.startswith("  done:"):
            raise KeyboardInterrupt  # the study stopped by hand part way through a stage

    with pytest.raises(KeyboardInterrupt):
        run_study(study, tmp_path, stages=["references"], log=stop_after_the_first_job)
    costs = json.loads((tmp_path / "costs.json").read_text())
    assert costs["references"]["episodes"] > 0
    assert costs["references"]["wall_time"] > 0


def test_compare_never_writes_through_a_planted_link(tmp_path):
    pytest.importorskip("matplotlib")
    target = tmp_path / "elsewhere.txt"
    target.write_text("keep")
    out = tmp_path / "cmp"
    out.mkdir()
    names = ("episodes.jsonl", "compare.md", "compare.csv", "episodes.csv", "cracks.png")
    for name in names:
        (out / name).symlink_to(target)
    argv = ["--policies", "extremal", "--seeds", "0", "--width", "8", "--height", "8"]
    assert compare_main([*argv, "--out", str(out)]) == 0
    assert target.read_text() == "keep"
    assert not any((out / name).is_symlink() for name in names)
    assert (out / "episodes.jsonl").read_text().count("\n") == 1


def test_python_m_agents_study_can_be_reimported_by_a_spawned_worker():
    # a spawned worker imports the main module as __mp_main__: that must not start the study
    import runpy

    runpy.run_module("agents.study", run_name="__mp_main__")
    with pytest.raises(SystemExit) as stop:
        runpy.run_module("agents.study", run_name="__main__")  # no options: argparse exits 2
    assert stop.value.code == 2


# --------------------------------------------------------------------------- honest statistics
FAKE = """
[evaluation]
seeds = "0-19"
baselines = ["extremal", "random"]

[training]
seeds = [0, 1, 2, 3, 4]
timesteps = 128

[[agents]]
name = "good"
algo = "maskable_ppo"
observation = "interface"

[[agents]]
name = "poor"
algo = "ppo"
observation = "candidates"

[[tasks]]
name = "steps-a"
reward = "steps"
model = { width = 8, height = 8 }
references = ["steps_optimum"]

[[tasks]]
name = "steps-b"
reward = "steps"
model = { width = 8, height = 6 }
references = ["steps_optimum"]
"""


def _fake_records(study, rng, run_spread=5.0, offsets=None):
    """Episode records of every policy of ``study`` with a known truth: the return of a
    training is ``offset + run effect + lattice noise`` (steps reward: the step count)."""
    from agents.study import lattice_group

    truth = {"extremal": -20.0, "random": -60.0, "steps_optimum": -8.0, "good": -9.0}
    truth["poor"] = -30.0
    truth.update(offsets or {})
    records = []
    for task in study.tasks:
        lattice = rng.normal(0.0, 3.0, len(study.eval_seeds))
        policies = [(p, p, lattice_group(task.config), 0.0) for p in ("extremal", "random")]
        policies += [("steps_optimum", "steps_optimum", task.name, 0.0)]
        for agent in study.agents:
            for s in study.train_seeds_of(task, agent):
                effect = rng.normal(0.0, run_spread)
                policies.append((f"{agent.name}/s{s}", agent.name, task.name, effect))
        for label, kind, group, effect in policies:
            for j, seed in enumerate(study.eval_seeds):
                steps = truth[kind] + effect + lattice[j] + rng.normal(0.0, 1.0)
                records.append(
                    {
                        "group": group,
                        "spec": kind,
                        "policy": label,
                        "seed": seed,
                        "components": {"step": steps, "regret": 0.0, "strength": 0.0},
                        "D_f": 1.2,
                        "chemical_length": 10,
                        "backbone_size": 20,
                        "n_broken": 1 - steps,
                        "log_strength": 1.0,
                        "D_f_range": [1.0, 4.0],
                    }
                )
    return records, truth


def test_a_pooled_row_covers_95_percent_with_five_trainings():
    import tomllib

    from agents.study import task_rows

    study = parse_study(tomllib.loads(FAKE))
    rng = np.random.default_rng(1)
    hits = {"return": 0, "d_return": 0, "gap_steps_optimum": 0, "gap_best": 0}
    trials = 300
    for _ in range(trials):
        records, truth = _fake_records(study, rng)
        rows = {r["policy"]: r for r in task_rows(study, study.tasks[0], records)[0]}
        good = rows["good"]
        assert good["runs"] == 5 and good["best"] == "steps_optimum"
        # the truth of the training procedure on these held-out seeds: its mean return
        lattice_free = {
            "return": truth["good"],
            "d_return": truth["good"] - truth["extremal"],
            "gap_steps_optimum": truth["good"] - truth["steps_optimum"],
            "gap_best": truth["good"] - truth["steps_optimum"],
        }
        for key, target in lattice_free.items():
            # the shared lattice noise moves every policy alike: add it to the absolute mean
            if key == "return":
                target = target + (rows["extremal"]["return"] - truth["extremal"])
            hits[key] += abs(good[key] - target) <= good[key + "_ci"]
    for key, n in hits.items():
        assert 0.91 <= n / trials <= 0.99, (key, n / trials)


def test_the_minus_reference_column_of_a_pooled_row_spreads_like_its_trainings():
    import tomllib

    from agents.study import run_mean_ci, task_rows

    study = parse_study(tomllib.loads(FAKE))
    records, _ = _fake_records(study, np.random.default_rng(2), run_spread=20.0)
    rows = {r["policy"]: r for r in task_rows(study, study.tasks[0], records)[0]}
    per_run = [rows[f"good/s{s}"]["gap_steps_optimum"] for s in range(5)]
    m, half, n = run_mean_ci(np.array(per_run)[:, None])
    good = rows["good"]
    assert good["gap_steps_optimum"] == pytest.approx(m) and n == 5
    assert good["gap_steps_optimum_ci"] == pytest.approx(half)
    # as wide as the return's own interval: minus a fixed policy on the same seeds
    assert good["gap_steps_optimum_ci"] == pytest.approx(good["return_ci"], rel=0.2)
    assert good["gap_steps_optimum_ci"] > 5 * rows["good/s0"]["gap_steps_optimum_ci"]


def test_normalised_scores_and_the_rliable_aggregate():
    pytest.importorskip("rliable")
    import tomllib

    from agents.study.aggregate import aggregate, score_matrices

    study = parse_study(tomllib.loads(FAKE))
    records, truth = _fake_records(study, np.random.default_rng(3), run_spread=0.5)
    scores, tasks, scales = score_matrices(study, records)
    assert tasks == ["steps-a", "steps-b"]
    assert scales["steps-a"]["low_policy"] == "random"
    assert scales["steps-a"]["high_policy"] == "steps_optimum"
    # without a reference, the task's best baseline is its reference answer
    bare = parse_study(tomllib.loads(FAKE.replace('references = ["steps_optimum"]', "", 1)))
    assert score_matrices(bare, records)[2]["steps-a"]["high_policy"] == "extremal"
    better = [dict(r, components={**r["components"], "step": r["components"]["step"] + 50})
              if r["policy"] == "random" else r for r in records]  # fmt: skip
    assert score_matrices(bare, better)[2]["steps-a"]["high_policy"] == "random"
    assert scores["good"].shape == (5, 2) and scores["extremal"].shape == (1, 2)
    # 0 = random, 1 = the reference answer: good sits near (-9 + 60) / (-8 + 60)
    assert np.allclose(scores["good"], 51 / 52, atol=0.05)
    assert np.allclose(scores["extremal"], 40 / 52, atol=0.05)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # nothing of rliable's libraries reaches the report
        result = aggregate(scores)
    iqm = result["aggregate"]["good"]["iqm"]
    assert iqm["low"] <= iqm["point"] <= iqm["high"]
    assert result["aggregate"]["good"]["optimality_gap"]["point"] == pytest.approx(
        1 - scores["good"].mean(), abs=0.02
    )
    assert result["improvement"]["good,extremal"]["point"] == 1.0
    assert result["improvement"]["poor,good"]["point"] == 0.0
    assert result["improvement"]["good,poor"]["point"] == 1.0
    # the same intervals on every call (rliable draws from NumPy's global generator), and the
    # caller's global generator left as it was
    np.random.seed(123)  # noqa: NPY002 (the generator rliable draws from)
    before = np.random.get_state()[1].copy()  # noqa: NPY002
    again = aggregate(scores)
    assert np.array_equal(np.random.get_state()[1], before)  # noqa: NPY002
    assert again == result


# --------------------------------------------------------------------------- the study folder
def test_a_study_refuses_a_locked_folder_and_garbled_records(tmp_path, capsys):
    from qbm_env.files import folder_lock

    config = tmp_path / "tiny.toml"
    config.write_text(TINY)
    out = tmp_path / "study"
    out.mkdir()
    argv = ["--config", str(config), "--out", str(out), "--only", "references"]
    fd = folder_lock(out / ".study.lock", "qbm study")
    try:
        assert study_main(argv) == 2
    finally:
        os.close(fd)
    assert "another qbm study is writing to this folder" in capsys.readouterr().err
    assert not (out / "episodes.jsonl").exists()

    (out / "episodes.jsonl").write_bytes(b'{"group": "g"}\n\xff\xfe garbage\n')
    assert study_main(argv) == 2
    err = capsys.readouterr().err
    assert "line 2 is not UTF-8" in err and "Traceback" not in err
    (out / "episodes.jsonl").unlink()

    for garbled in (b"{not json", b"\xff\xfe", b"[1, 2]"):
        (out / "costs.json").write_bytes(garbled)
        assert study_main(argv) == 2
        err = capsys.readouterr().err
        assert "not the study's cost record" in err and err.count("\n") == 1
    assert not (out / "episodes.jsonl").exists()


def test_a_study_whose_jobs_fail_exits_non_zero_and_names_them(tmp_path, monkeypatch, capsys):
    import agents.study.plan as plan

    def fail(job):
        raise RuntimeError("no luck")

    config = tmp_path / "tiny.toml"
    config.write_text(TINY)
    out = tmp_path / "study"
    monkeypatch.setattr(plan, "run_job", fail)
    argv = ["--config", str(config), "--out", str(out), "--only", "references"]
    assert study_main(argv) == 1
    err = capsys.readouterr().err
    assert "error: 3 job(s) failed: steps_optimum (steps-8), extremal" in err
    monkeypatch.undo()
    assert study_main(argv) == 0  # the same command retries them


def test_a_study_checks_every_env_before_any_job_starts(tmp_path, capsys):
    bad = TINY.replace(
        "hyperparameters = { n_envs = 1, n_steps = 64, batch_size = 32 }",
        "hyperparameters = { n_envs = 1, env_kwargs = { no_such_option = 1 } }",
    )
    config = tmp_path / "bad.toml"
    config.write_text(bad)
    out = tmp_path / "study"
    assert study_main(["--config", str(config), "--out", str(out)]) == 2
    assert "task 'steps-8' (agent mppo): the env refuses it" in capsys.readouterr().err
    assert not out.exists()


def test_the_targets_are_judged_from_the_paired_differences():
    import tomllib

    from agents.study import task_rows
    from agents.study.targets import geometry_markdown, targets_markdown

    study = parse_study(tomllib.loads(FAKE))
    for good, verdict in ((-8.4, "**met**"), (-12.0, "**not met**")):
        records, _ = _fake_records(
            study, np.random.default_rng(4), run_spread=0.2, offsets={"good": good}
        )
        summary = {
            "tasks": {t.name: {"rows": task_rows(study, t, records)[0]} for t in study.tasks}
        }
        text = targets_markdown(study, summary, records)
        line = [x for x in text.splitlines() if x.startswith("- `steps-a`")][0]
        assert "`good` (5 training(s))" in line and line.endswith(f"(within 1 bond: {verdict}).")
        gap = float(line.split("minus `steps_optimum` ")[1].split(" ")[0])
        assert gap == pytest.approx(good + 8.0, abs=0.5)
    table = geometry_markdown(study, summary)
    assert "| steps-a | extremal |" in table and "| steps-a | good |" in table
    assert "| steps-a | steps_optimum |" in table


def test_an_agent_of_some_tasks_trains_there_only_and_aggregates_over_them(tmp_path):
    pytest.importorskip("rliable")
    import tomllib

    from agents.study.aggregate import aggregate, score_matrices
    from agents.study.plan import plan_jobs
    from agents.study.store import EpisodeStore

    extra = (
        '\n[[agents]]\nname = "warm"\nalgo = "maskable_ppo"\nobservation = "interface"\n'
        "timesteps = 64\n"
    )
    raw = tomllib.loads(FAKE.replace("[[tasks]]", extra + '\ntasks = ["steps-a"]\n\n[[tasks]]', 1))
    study = parse_study(raw)
    assert [a.name for a in study.agents_of(study.tasks[1])] == ["good", "poor"]
    _, trainings = plan_jobs(study, tmp_path, EpisodeStore(tmp_path / "episodes.jsonl"))
    warm = [j for j in trainings if "/warm-" in j.run_dir]
    assert len(warm) == 5 and all("steps-a" in j.run_dir for j in warm)
    assert {j.timesteps for j in warm} == {64} and {j.timesteps for j in trainings} == {64, 128}
    records, _ = _fake_records(
        study, np.random.default_rng(5), run_spread=0.2, offsets={"warm": -6.0}
    )
    # runs of an agent taken off a task (left in the folder) are not among the task's rows
    from agents.study.statistics import task_rows

    rows, _ = task_rows(study, study.tasks[1], records)
    assert not [r for r in rows if r["policy"].startswith("warm")]
    assert [r for r in task_rows(study, study.tasks[0], records)[0] if r["policy"] == "warm"]
    records = [
        r for r in records if not (r["policy"].startswith("warm") and r["group"] == "steps-b")
    ]
    scores, tasks, _ = score_matrices(study, records)
    assert tasks == ["steps-a", "steps-b"] and np.isnan(scores["warm"][:, 1]).all()
    result = aggregate(scores, tasks)
    assert result["aggregate"]["warm"]["tasks"] == ["steps-a"]
    assert result["aggregate"]["good"]["tasks"] == tasks
    assert result["improvement"]["warm,good"]["tasks"] == ["steps-a"]
    assert result["improvement"]["warm,good"]["point"] == 1.0
    for bad, match in (
        ('tasks = ["steps-c"]', r"\['steps-c'\] not among"),
        ("tasks = 3", "list of task"),
    ):
        with pytest.raises(StudyError, match=match):
            parse_study(tomllib.loads(FAKE.replace("[[tasks]]", extra + bad + "\n\n[[tasks]]", 1)))
    # a task's table for an agent that does not train on it would be ignored: refused
    only_a = FAKE.replace("[[tasks]]", extra + '\ntasks = ["steps-a"]\n\n[[tasks]]', 1)
    assert FAKE.rstrip().endswith('references = ["steps_optimum"]')  # the last task's table
    with pytest.raises(StudyError, match=r"tasks\[1\].agents.warm: agent 'warm' does not train"):
        parse_study(tomllib.loads(only_a + "agents.warm = { n_epochs = 3 }\n"))
    with pytest.raises(StudyError, match="training.zoo='yes'"):
        parse_study(tomllib.loads(FAKE.replace("timesteps = 128", 'timesteps = 128\nzoo = "yes"')))
    with pytest.raises(StudyError, match=r"agents\[2\].zoo=1"):
        parse_study(tomllib.loads(FAKE.replace("[[tasks]]", extra + "zoo = 1\n\n[[tasks]]", 1)))


@pytest.mark.parametrize("temperature", ["0.5", "inf"])
def test_a_task_at_a_temperature_plays_the_rule_family(tmp_path, temperature):
    """Old code: every episode of a task with a temperature failed ("unknown argument
    temperature"). Now the env takes it: the extremal baseline plays nature's rule, the
    family's draw, and breaks the bonds of ``qbm run --seed s --temperature T``."""
    import tomllib

    from agents.study.config import check_envs
    from agents.study.jobs import EpisodeJob, play

    raw = tomllib.loads(
        TINY.replace(
            "{ width = 8, height = 8 }", f"{{ width = 8, height = 8, temperature = {temperature} }}"
        )
    )
    study = parse_study(raw)
    (task,) = study.tasks
    assert task.config.temperature == float(temperature)
    check_envs(study)  # every env builds
    job = EpisodeJob(task.config.to_dict(), "extremal", "extremal", (100,), {}, "baselines")
    record = play(job, 100)
    assert record["broken"] == Simulation(task.config, seed=100).run().order
    json.dumps(record)  # the record stays JSON, inf included


@pytest.mark.parametrize("temperature", ["-1.0", "1e-200", "nan", '"hot"'])
def test_a_task_at_an_invalid_temperature_fails_before_any_job(tmp_path, temperature, capsys):
    bad = TINY.replace(
        "{ width = 8, height = 8 }", f"{{ width = 8, height = 8, temperature = {temperature} }}"
    )
    config = tmp_path / "bad.toml"
    config.write_text(bad)
    out = tmp_path / "study"
    assert study_main(["--config", str(config), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "tasks[0].model: temperature=" in err and len(err.strip().splitlines()) == 1
    assert not out.exists()


def test_candidate_coverage_counts_the_rows_that_offer_the_optimum():
    from agents.planning import candidate_coverage

    config = QBMConfig(width=8, height=8)
    wide = candidate_coverage(config, [0, 1], k=10_000)
    assert wide.steps == 2 * (steps_optimum(config).n_broken - 1)
    assert wide.mean_offered == 1.0 and wide.log_all_offered == (0.0, 0.0)
    narrow = candidate_coverage(config, [0, 1], k=2)
    assert narrow.steps == wide.steps and narrow.extremal == wide.extremal
    assert 0 < narrow.mean_offered < 1 and max(narrow.log_all_offered) < 0
    # the extremal rule's bond is always a row; the others with chance (k-1)/(loaded-1)
    assert narrow.mean_offered >= narrow.extremal / narrow.steps
    # the k rows of smallest y: all at a large k; at k = 1 exactly the extremal bond
    best = candidate_coverage(config, [0, 1], k=10_000, candidate_order="best")
    assert best.mean_offered == 1.0 and best.log_all_offered == (0.0, 0.0)
    one = candidate_coverage(config, [0, 1], k=1, candidate_order="best")
    assert one.extremal == wide.extremal and one.mean_offered == one.extremal / one.steps
    assert one.log_all_offered == (-math.inf, -math.inf)
    with pytest.raises(ValueError, match="candidate_order='nope'"):
        candidate_coverage(config, [0], candidate_order="nope")


def test_learning_curves_leave_out_an_unfinished_training(tmp_path):
    import tomllib

    from agents.study.figures import learning_curves

    study = parse_study(tomllib.loads(FAKE))
    for seed, finished in ((0, True), (1, False)):
        run = tmp_path / "steps-a" / "train" / f"good-s{seed}"
        (run / "monitor").mkdir(parents=True)
        (run / "monitor" / "0.monitor.csv").write_text('#{"t_start": 0}\nr,l,t\n-70,70,1.0\n')
        if finished:
            (run / "training.json").write_text("{}")
    curves = learning_curves(study, study.tasks[0], tmp_path)
    assert curves == {"good/s0": [[70.0, -70.0]]}


def test_a_task_evaluated_on_a_subset_of_the_held_out_seeds(tmp_path):
    """A task's own ``evaluation_seeds`` (long episodes) plan, count and pool on those only;
    a baseline shared by tasks on one lattice plays the union of their seeds, once."""
    import tomllib

    from agents.study import lattice_group
    from agents.study.plan import plan_jobs
    from agents.study.report import status_markdown
    from agents.study.statistics import policy_episodes
    from agents.study.store import EpisodeStore

    second = (
        '[[tasks]]\nname = "regret-a"\nreward = "regret"\nmodel = { width = 8, height = 8 }\n'
        'evaluation_seeds = "10-12"\n\n[[tasks]]'
    )
    refs = 'references = ["steps_optimum"]'
    text = FAKE.replace("[[tasks]]", second, 1)
    text = text.replace(refs, refs + "\nevaluation_seeds = [0, 1, 2, 3, 4]", 1)
    study = parse_study(tomllib.loads(text))
    regret, steps_a, steps_b = study.tasks
    assert study.eval_seeds_of(regret) == (10, 11, 12)
    assert study.eval_seeds_of(steps_a) == (0, 1, 2, 3, 4)
    assert study.eval_seeds_of(steps_b) == tuple(range(20))
    episodes, trainings = plan_jobs(study, tmp_path, EpisodeStore(tmp_path / "episodes.jsonl"))
    by_job = {(j.group, j.spec): list(j.seeds) for j in episodes}
    group = lattice_group(steps_a.config)
    assert by_job[(group, "extremal")] == [0, 1, 2, 3, 4, 10, 11, 12]
    assert by_job[("steps-a", "steps_optimum")] == [0, 1, 2, 3, 4]
    assert by_job[(lattice_group(steps_b.config), "random")] == list(range(20))
    assert [len(j.evaluation.seeds) for j in trainings if "/regret-a/" in j.run_dir] == [3] * 10
    # every seed played: the subset's tasks count, pool and report their own seeds only
    study_full = parse_study(tomllib.loads(FAKE))
    records, _ = _fake_records(study_full, np.random.default_rng(1))
    records = [dict(r, group="regret-a") if r["group"] == "steps-a" else r for r in records]
    by_policy, _ = policy_episodes(study, regret, records)
    assert sorted(by_policy["extremal"]) == [10, 11, 12]
    assert sorted(by_policy["good/s0"]) == [10, 11, 12]
    status = status_markdown(study, records)
    assert "| regret-a | extremal | 3/3 seeds |  |" in status
    assert "| regret-a | good | 5/5 trainings |  |" in status
    with pytest.raises(StudyError, match=r"tasks\[0\].evaluation_seeds: \[20\] not among"):
        parse_study(tomllib.loads(text.replace('"10-12"', '"18-20"')))


def test_more_training_seeds_for_one_agent_on_one_task(tmp_path):
    """A task's ``training_seeds`` give an agent there more trainings (where they disagree):
    planned, counted, pooled and selected for that pair only."""
    import tomllib

    from agents.study.config import select
    from agents.study.plan import plan_jobs
    from agents.study.report import status_markdown
    from agents.study.statistics import task_rows
    from agents.study.store import EpisodeStore

    refs = 'references = ["steps_optimum"]'
    text = FAKE.replace(refs, refs + '\ntraining_seeds = { good = "0-9" }', 1)
    study = parse_study(tomllib.loads(text))
    (a, b), (good, poor) = study.tasks, study.agents
    assert study.train_seeds_of(a, good) == tuple(range(10))
    assert study.train_seeds_of(a, poor) == study.train_seeds_of(b, good) == (0, 1, 2, 3, 4)
    assert study.all_train_seeds() == tuple(range(10))

    def planned(part):
        _, trainings = plan_jobs(part, tmp_path, EpisodeStore(tmp_path / "episodes.jsonl"))
        return sorted(j.run_dir.split("/")[-3] + "/" + j.run_dir.split("/")[-1] for j in trainings)

    runs = planned(study)
    assert [r for r in runs if r.startswith("steps-a/good")] == [
        f"steps-a/good-s{s}" for s in sorted(range(10), key=str)
    ]
    assert len(runs) == 10 + 5 + 5 + 5
    assert planned(select(study, train_seeds=[7])) == ["steps-a/good-s7"]
    with pytest.raises(StudyError, match=r"training seed\(s\) \[12\] not in the study"):
        select(study, train_seeds=[12])
    records, _ = _fake_records(study, np.random.default_rng(2))
    rows, _ = task_rows(study, a, records)
    by = {r["policy"]: r for r in rows}
    assert by["good"]["runs"] == 10 and by["poor"]["runs"] == 5
    status = status_markdown(study, records)
    assert "| steps-a | good | 10/10 trainings |  |" in status
    assert "| steps-b | good | 5/5 trainings |  |" in status
    # one value for every agent of the task
    every = parse_study(tomllib.loads(FAKE.replace(refs, refs + "\ntraining_seeds = [3, 4]", 1)))
    assert [every.train_seeds_of(every.tasks[0], x) for x in every.agents] == [(3, 4)] * 2
    for bad, message in [
        ('{ nope = "0-3" }', r"tasks\[0\].training_seeds: unknown key"),
        ('{ good = "5-1" }', r"tasks\[0\].training_seeds.good"),
        ("[1, 1]", "distinct seeds"),
        ("[-1]", r"tasks\[0\].training_seeds=-1: must be an integer in 0"),
    ]:
        with pytest.raises(StudyError, match=message):
            parse_study(tomllib.loads(FAKE.replace(refs, refs + f"\ntraining_seeds = {bad}", 1)))
    off = FAKE.replace(
        'observation = "interface"', 'observation = "interface"\ntasks = ["steps-b"]'
    )
    with pytest.raises(StudyError, match=r"training_seeds.good: agent 'good' does not train"):
        parse_study(
            tomllib.loads(off.replace(refs, refs + '\ntraining_seeds = { good = "0-9" }', 1))
        )


def test_training_disagreement_is_the_paired_t_test_for_two_trainings_and_flags_spread():
    """With two trainings the F test of the training seed (lattices as blocks) is the paired
    t test squared; trainings that differ by more than their lattice noise disagree."""
    import tomllib

    from scipy import stats

    from agents.study.report import trainings_markdown
    from agents.study.statistics import disagreement_rows, training_disagreement

    rng = np.random.default_rng(0)
    x = rng.normal(0.0, 1.0, (2, 30)) + rng.normal(0.0, 3.0, 30)  # a shared lattice effect
    f, p = training_disagreement(x)
    t = stats.ttest_rel(x[0], x[1])
    assert f == pytest.approx(t.statistic**2, rel=1e-10) and p == pytest.approx(t.pvalue)
    assert all(math.isnan(v) for v in training_disagreement(x[:1]))
    assert training_disagreement(np.array([[1.0, 2.0], [2.0, 3.0]])) == (math.inf, 0.0)
    study = parse_study(tomllib.loads(FAKE))
    for spread, disagree in ((0.0, False), (5.0, True)):
        records, _ = _fake_records(study, np.random.default_rng(3), run_spread=spread)
        rows = disagreement_rows(study, study.tasks[0], records)
        assert [(r["agent"], r["runs"]) for r in rows] == [("good", 5), ("poor", 5)]
        assert [r["disagree"] for r in rows] == [disagree] * 2
    text = trainings_markdown(study, records)
    assert "| steps-a | good | 5 | " in text and "| yes |" in text
