"""The Optuna search of agents.tune and the tuned entries of agents.zoo."""

import json

import pytest

pytest.importorskip("optuna")

from agents.tune import DEFAULTS, SPACE, policy_return, tune  # noqa: E402
from qbm_env import QBMConfig  # noqa: E402

TINY = QBMConfig(width=6, height=6)
FIXED = {"n_envs": 1, "reward": "steps", "batch_size": 32}


@pytest.mark.slow
def test_tune_records_every_trial_starts_from_the_defaults_and_resumes(tmp_path):
    out = tmp_path / "tune"
    best = tune(
        "QBM-v0", out, trials=2, timesteps=256, validation_seeds=[7], fixed=FIXED, config=TINY
    )
    record = json.loads((out / "trials.json").read_text())
    assert [t["number"] for t in record["trials"]] == [0, 1]
    assert record["trials"][0]["params"] == DEFAULTS  # the enqueued first trial
    assert set(record["space"]) == set(SPACE) and record["validation_seeds"] == [7]
    for t in record["trials"]:
        assert t["state"] in ("COMPLETE", "PRUNED") and set(t["params"]) == set(SPACE)
    lines = (out / "trials.csv").read_text().splitlines()
    assert len(lines) == 3 and lines[0].startswith("number,state,value")
    assert best == json.loads((out / "best.json").read_text())
    assert best["keywords"]["n_envs"] == 1 and best["defaults_value"] is not None
    assert best["value"] >= best["defaults_value"]
    # the value is the undiscounted steps return of the trial's model on the validation seed
    from sb3_contrib import MaskablePPO

    from agents.train import env_options_for

    model = MaskablePPO.load(out / f"trial_{best['trial']:03d}" / "model.zip", device="cpu")
    options = env_options_for("maskable_ppo", None, "steps", None, 8)
    assert policy_return(model, "maskable_ppo", TINY, options, "steps", [7]) == best["value"]
    # a second call with more trials runs only the missing one
    tune("QBM-v0", out, trials=3, timesteps=256, validation_seeds=[7], fixed=FIXED, config=TINY)
    again = json.loads((out / "trials.json").read_text())
    assert again["trials"][:2] == record["trials"] and len(again["trials"]) == 3
    with pytest.raises(ValueError, match="recorded for other settings"):
        tune("QBM-v0", out, trials=3, timesteps=512, validation_seeds=[7], fixed=FIXED, config=TINY)


@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"fixed": {"learning_rate": 1e-3}}, "are searched"),
        ({"trials": 0}, "trials=0"),
        ({"evaluations": 0}, "evaluations=0"),
        ({"fixed": {"warm_start": "extremal", "warm_start_episodes": 0}}, "warm_start_episodes"),
        # a cross-entropy clone has no closed form to sharpen
        ({"fixed": {"warm_start": "steps_optimum", "warm_start_scale": 300}}, "closed-form"),
        ({"fixed": {"warm_start": "extremal", "warm_start_scale": -1}}, "warm_start_scale"),
    ],
)
def test_tune_rejects_bad_options_before_training(tmp_path, options, message):
    with pytest.raises(ValueError, match=message):
        tune("QBM-Steps-32x32-v0", tmp_path / "t", **options)
    assert not (tmp_path / "t").exists()


def test_hyperparameters_for_gives_train_keywords():
    import inspect

    from agents.train import train
    from agents.zoo import TUNED, hyperparameters_for, hyperparams

    keywords = set(inspect.signature(train).parameters)
    for env_id, per_algo in TUNED.items():
        for algo, entry in per_algo.items():
            got = hyperparameters_for(env_id, algo)
            assert got == entry and got is not entry  # a copy
            assert set(got) <= keywords
    assert hyperparameters_for("QBM-Regret-64x64-v0", "ppo") == {}
    with pytest.raises(ValueError, match="algo='sac'"):
        hyperparameters_for("QBM-Steps-32x32-v0", "sac")
    with pytest.raises(ValueError, match="env_id='QBM-Nope-v0'"):
        hyperparameters_for("QBM-Nope-v0", "ppo")
    for entry in hyperparams.values():  # the zoo's format: PPO keys and the zoo's own
        assert entry["policy"] == "MlpPolicy" and entry["env_kwargs"]["observation"] == "candidates"


def test_qbm_train_takes_the_tuned_entry_of_its_task_and_the_command_line_over_it(monkeypatch):
    import argparse

    from agents import zoo
    from agents.train import configure_parser, tuned_keywords

    entry = {"learning_rate": 1e-4, "clip_range": 0.1, "warm_start": "smallest_threshold"}
    monkeypatch.setitem(zoo.TUNED, "QBM-Strength-32x32-v0", {"maskable_ppo": entry})
    parser = argparse.ArgumentParser()
    configure_parser(parser)

    def keywords(*argv):
        return tuned_keywords(parser.parse_args(list(argv)))

    task = ("--env", "QBM-Strength-32x32-v0")
    assert keywords(*task) == (entry, "agents.zoo.TUNED['QBM-Strength-32x32-v0']['maskable_ppo']")
    got, source = keywords(*task, "--clip-range", "0.3", "--n-envs", "2")
    assert got == {**entry, "clip_range": 0.3, "n_envs": 2}
    assert source.endswith("and the command line")
    assert keywords(*task, "--no-tuned") == ({}, "defaults")
    assert keywords(*task, "--algo", "ppo") == ({}, "defaults")
    assert keywords() == ({}, "defaults")


def test_the_report_is_the_recorded_search_as_a_table(tmp_path, capsys):
    from agents.tune import main, report

    trial = {"intermediate": {"500": -80.0, "1000": -70.0}, "cpu_time": 12.0, "timesteps": 1000}
    other = {**DEFAULTS, "clip_range": 0.1}
    record = {
        "env_id": "QBM-Steps-32x32-v0",
        "objective": "mean undiscounted 'steps' return of the deterministic policy",
        "validation_seeds": [200000, 200001],
        "timesteps": 1000,
        "sampler": "TPESampler(seed=0, n_startup_trials=4)",
        "pruner": "MedianPruner(n_startup_trials=3, n_warmup_steps=0)",
        "fixed": {"algo": "maskable_ppo"},
        "trials": [
            {**trial, "number": 0, "state": "COMPLETE", "params": DEFAULTS, "value": -70.0},
            {**trial, "number": 1, "state": "COMPLETE", "params": other, "value": -65.0},
            {
                **trial,
                "number": 2,
                "state": "PRUNED",
                "params": other,
                "value": None,
                "intermediate": {"500": -900.0},
            },
        ],
    }
    (tmp_path / "trials.json").write_text(json.dumps(record))
    text = report(tmp_path)
    rows = [ln for ln in text.splitlines() if ln.startswith("| ") and "---" not in ln]
    assert rows[0].startswith("| trial | state | learning_rate") and "at 500 | at 1000" in rows[0]
    assert rows[1].startswith("| 0 (defaults) | COMPLETE | 0.0006 | 0.2 |")
    assert rows[2].startswith("| 1 | COMPLETE | 0.0006 | 0.1 |") and "| -80 | -70 | 12 |" in rows[2]
    assert rows[3].startswith("| 2 | PRUNED |") and rows[3].endswith("| -900 |  | 12 |")
    assert "Best: trial 1, -65 (the defaults: -70); 2 completed, 1 pruned; 36 CPU s" in text
    assert main(["--report", "--out", str(tmp_path)]) == 0
    assert capsys.readouterr().out == text


def _cheap_trials(monkeypatch):
    """Trials without training: a trial's value is a function of its parameters."""
    import math
    from pathlib import Path

    import sb3_contrib

    import agents.train
    import agents.tune

    def train(config, run_dir, **kwargs):
        Path(run_dir).mkdir(parents=True, exist_ok=True)
        return Path(run_dir) / "model.zip"

    monkeypatch.setattr(agents.train, "train", train)
    monkeypatch.setattr(sb3_contrib.MaskablePPO, "load", lambda path, **kw: path)
    seen = {}

    def score(model, *args):
        return -abs(math.log10(seen["lr"]) + 3.5)

    real_sample = agents.tune.sample

    def sample(trial):
        params = real_sample(trial)
        seen["lr"] = params["learning_rate"]
        return params

    monkeypatch.setattr(agents.tune, "sample", sample)
    monkeypatch.setattr(agents.tune, "policy_return", score)


def test_a_resumed_search_draws_what_an_uninterrupted_one_draws(tmp_path, monkeypatch):
    # the sampler made afresh on resume used to draw its first random trial again
    _cheap_trials(monkeypatch)
    run = dict(timesteps=256, validation_seeds=[7], fixed=FIXED, config=TINY)
    tune("QBM-v0", tmp_path / "whole", trials=6, **run)
    for n in (2, 3, 5, 6):  # interrupted after 1, 2, 4 trials, then resumed
        tune("QBM-v0", tmp_path / "parts", trials=n, **run)
    whole = json.loads((tmp_path / "whole" / "trials.json").read_text())["trials"]
    parts = json.loads((tmp_path / "parts" / "trials.json").read_text())["trials"]
    assert [t["params"] for t in parts] == [t["params"] for t in whole]
    assert len({json.dumps(t["params"], sort_keys=True) for t in whole}) == 6  # none repeated
    # a folder recorded without the sampler's state refuses to resume
    (tmp_path / "parts" / "sampler.pkl").unlink()
    with pytest.raises(ValueError, match="without the sampler's state"):
        tune("QBM-v0", tmp_path / "parts", trials=7, **run)


def test_every_tuned_entry_is_the_best_trial_of_a_recorded_search():
    """agents.zoo.TUNED holds what a search in docs/tuning found, not hand-typed values."""
    from pathlib import Path

    from agents.zoo import TUNED

    records = [
        json.loads(p.read_text())
        for p in sorted((Path(__file__).parents[1] / "docs" / "tuning").glob("*.json"))
    ]
    for env_id, per_algo in TUNED.items():
        for algo, entry in per_algo.items():
            found = []
            for rec in records:
                fixed = {k: v for k, v in rec["fixed"].items() if k not in ("algo", "n_envs")}
                done = [t for t in rec["trials"] if t["state"] == "COMPLETE"]
                if rec["env_id"] != env_id or rec["fixed"]["algo"] != algo or not done:
                    continue
                best = max(done, key=lambda t: t["value"])
                found.append(entry == {**fixed, **best["params"]})
            assert any(found), f"{env_id} {algo}: no search in docs/tuning found {entry}"
