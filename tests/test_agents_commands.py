"""The agents' commands: their import graph, option validation and the files they write."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _agents_imports(module: str) -> set[str]:
    """The ``agents`` modules that ``agents/<module>.py`` imports, lazy imports included."""
    tree = ast.parse((ROOT / "agents" / f"{module}.py").read_text())
    found: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module:
            names = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
        else:
            continue
        for name in names:
            parts = name.split(".")
            if parts[0] == "agents" and len(parts) > 1:
                if (ROOT / "agents" / f"{parts[1]}.py").exists():
                    found.add(parts[1])
    return found


@pytest.mark.parametrize(("low", "high"), [("planning", "policies"), ("vec", "train")])
def test_agents_modules_import_one_way(low, high):
    """``policies`` and ``train`` may import ``planning`` and ``vec``, never the reverse."""
    assert high not in _agents_imports(low)
    for leaf in ("base", "choices"):
        assert _agents_imports(leaf) == set()


def test_public_names_survive_the_moves():
    from agents import base, choices, planning, policies, train, vec

    assert policies.Policy is base.Policy is planning.Policy
    assert train.VEC_KINDS is vec.VEC_KINDS is choices.VEC_KINDS
    assert train.ALGOS == ("maskable_ppo", "ppo") and train.POLICIES == ("slots", "mlp")
    assert isinstance(policies.make_policy("steps_optimum"), policies.Policy)


# --- every option checked before work starts -------------------------------------------

#: Bad values (as typed) of every option of every command; the test below fails for an option
#: of a parser that has no entry here, so a new option gets its checks.
MODEL_BAD = {
    "--width": ["2"],
    "--height": ["1"],
    "--eta": ["-1"],
    "--a": ["0"],
    "--beta": ["-1"],
    "--alpha": ["0"],
    "--strain": ["0"],
    "--x-sup": ["0"],
    "--boundary": ["x"],
    "--grips": ["x"],
    "--interface": ["x"],
    "--solver": ["x"],
    "--max-steps": ["-1"],
}
PPO_BAD = {
    "--n-envs": ["0"],
    "--n-steps": ["0"],
    "--batch-size": ["0", "1", "65"],
    "--n-epochs": ["0"],
    "--learning-rate": ["0", "-1", "nan", "inf"],
    "--hidden": ["0"],
    "--torch-threads": ["0"],
    "--seed": ["-1", "4294967296"],
}
BAD = {
    "train": {
        **MODEL_BAD,
        **PPO_BAD,
        "--algo": ["x"],
        "--observation": ["x", "image"],
        "--timesteps": ["0", "63"],
        "--run-dir": ["{file}"],
        "--vec": ["x"],
        "--ent-coef": ["-1", "nan"],
        "--policy": ["x"],
        "--reward": ["x"],
        "--capacity": ["0"],
        "--k": ["0"],
        "--eval-seeds": ["5-1", "x", "1,1", "0-1000000000"],
        "--jobs": ["0"],
        "--verbose": ["3", "-1"],
        "--gamma": ["0", "1.5", "nan"],
        "--gae-lambda": ["-0.1", "2"],
        "--env": ["x", "QBM-Strength-32x32-v0"],  # the task's lattice is not --width 8
        "--shaping": [None],
        "--warm-start": ["nope"],
        "--clip-range": ["0", "-1", "nan"],
        # a number > 0, and only with a closed-form --warm-start (none here)
        "--warm-start-scale": ["0", "-1", "nan", "inf", "300"],
        "--warm-start-episodes": ["0"],  # the default reward, regret, has no strength term to shape
    },
    "evaluate": {
        **MODEL_BAD,
        "--width": ["2", "10"],  # 10: the interface model's observation has another shape
        "model": ["{missing}", "{file}", "{zip_without_options}"],
        "--seeds": ["5-1", "x", "1,1"],
        "--baselines": ["nope", "sb3:{missing}"],
        "--out": ["{file}", "{full_folder}"],
        "--jobs": ["0"],
    },
    "compare": {
        **MODEL_BAD,
        "--policies": ["nope", "sb3:{file}", "sb3:{missing}", "thermal:0"],
        "--seeds": ["5-1", "x", "1,1"],
        "--out": ["{file}"],
        "--observation": ["x"],
        "--reward": ["x"],
        "--jobs": ["0"],
    },
    "bench train": {
        **PPO_BAD,
        "--batch-size": ["0", "1", "33"],
        "--sizes": ["2", "0"],
        "--steps": ["0"],
        "--vec": ["x", "subproc"],  # subproc with the cpu clock
        "--clock": ["x"],
    },
}
#: Options without a value to get wrong (a flag that can be wrong has ``[None]`` above).
FLAGS = {"-h", "--no-eval", "--no-figure", "--no-tuned"}


def _parser(command: str):
    import argparse
    import importlib

    module = {
        "train": "agents.train",
        "evaluate": "agents.evaluate",
        "compare": "agents.compare",
        "bench train": "qbm_env.bench.train",
    }[command]
    parser = argparse.ArgumentParser()
    importlib.import_module(module).configure_parser(parser)
    return parser


def _option_names(command: str) -> list[str]:
    names = []
    for action in _parser(command)._actions:
        names.append(action.option_strings[0] if action.option_strings else action.dest)
    return names


def test_every_option_of_every_command_has_its_bad_values_tested():
    for command, bad in BAD.items():
        for name in _option_names(command):
            assert name in FLAGS or bad.get(name), f"qbm {command} {name}: no bad value tested"


CASES = [(c, o, v) for c, bad in BAD.items() for o, values in bad.items() for v in values]


@pytest.fixture
def fake_model(tmp_path):
    """A zip that looks like a saved model (the checks read no more) and its env options."""
    import json
    import zipfile

    from qbm_env.config import QBMConfig

    model = tmp_path / "model" / "model.zip"
    model.parent.mkdir()
    with zipfile.ZipFile(model, "w") as archive:
        archive.writestr("data", "{}")
    meta = {
        "algo": "maskable_ppo",
        "label": "maskable_ppo:interface:slots",
        "env_options": {"observation": "interface", "reward": "regret", "capacity": None},
        "config": QBMConfig(width=8, height=8).to_dict(),
        "timesteps": 64,
    }
    (model.parent / "env_options.json").write_text(json.dumps(meta))
    return model


@pytest.mark.parametrize(("command", "option", "value"), CASES)
def test_a_bad_option_is_one_line_and_exit_2_before_any_work(
    command, option, value, tmp_path, fake_model, monkeypatch, capsys
):
    import zipfile

    import agents.compare
    import agents.train
    import qbm_env.bench.train
    from qbm_env.cli import main as qbm

    def work(*args, **kwargs):
        raise AssertionError("work started before the options were checked")

    monkeypatch.setattr(agents.train, "make_model", work)
    monkeypatch.setattr(agents.train, "compare", work)
    monkeypatch.setattr(agents.compare, "run_episode", work)
    monkeypatch.setattr(qbm_env.bench.train, "time_env", work)
    monkeypatch.chdir(tmp_path)
    (tmp_path / "a_file").write_text("not a folder, not a model\n")
    with zipfile.ZipFile(tmp_path / "bare.zip", "w") as archive:
        archive.writestr("data", "{}")
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "compare.md").write_text("an earlier evaluation\n")
    if value is not None:
        value = value.format(
            file="a_file", missing="no_such.zip", zip_without_options="bare.zip", full_folder="full"
        )
    base = {
        "train": ["train", "--run-dir", "run", "--width", "8", "--height", "8", "--timesteps",
                  "64", "--n-steps", "16", "--batch-size", "32"],
        "evaluate": ["evaluate", str(fake_model), "--seeds", "0"],
        "compare": ["compare", "--out", "out", "--seeds", "0", "--width", "8", "--height", "8"],
        "bench train": ["bench", "train", "--sizes", "6", "--steps", "16", "--n-steps", "8",
                        "--n-envs", "2", "--batch-size", "16"],
    }[command]  # fmt: skip
    if option == "model":
        argv = [base[0], value, *base[2:]]
    else:
        argv = [*base, option] + ([] if value is None else [value])
    before = sorted(p.name for p in tmp_path.iterdir())
    assert qbm(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"qbm {command}: error: ") and err.count("\n") == 1, err
    assert sorted(p.name for p in tmp_path.iterdir()) == before  # nothing made
    assert sorted(p.name for p in fake_model.parent.iterdir()) == ["env_options.json", "model.zip"]


# --- no file written through a link -------------------------------------------------------

TRAIN_ARGV = ["train", "--width", "8", "--height", "8", "--timesteps", "32", "--n-envs", "2",
              "--n-steps", "16", "--batch-size", "16", "--eval-seeds", "0"]  # fmt: skip
COMPARE_ARGV = ["compare", "--policies", "extremal", "random", "--seeds", "0-1", "--width", "8",
                "--height", "8"]  # fmt: skip


def _files(folder: Path) -> list[Path]:
    return sorted(p.relative_to(folder) for p in folder.rglob("*") if p.is_file())


@pytest.fixture(scope="module")
def written(tmp_path_factory):
    """A real tiny training (its run folder under ``root``); every file of every command is
    checked against planted links in ``tests/test_links.py``."""
    from qbm_env.cli import main as qbm

    root = tmp_path_factory.mktemp("reference")
    assert qbm([*TRAIN_ARGV, "--run-dir", str(root / "run")]) == 0
    return {"train": _files(root / "run"), "root": root}


def _untouched(targets: dict[Path, Path], live: bool) -> None:
    for link, target in targets.items():
        if live:
            assert target.read_text() == "untouched\n", f"written through the link at {link}"
        else:
            assert not target.exists(), f"the dangling link at {link} made its target"


@pytest.mark.parametrize("name", ["monitor", "checkpoints", "eval"])
def test_a_link_at_a_folder_of_the_run_is_refused(name, tmp_path, capsys):
    from qbm_env.cli import main as qbm

    run, outside = tmp_path / "run", tmp_path / "outside"
    run.mkdir(), outside.mkdir()
    (run / name).symlink_to(outside, target_is_directory=True)
    assert qbm([*TRAIN_ARGV, "--run-dir", str(run)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("qbm train: error: ") and "link" in err and err.count("\n") == 1
    assert list(outside.iterdir()) == []


def test_links_planted_during_a_training_are_replaced_not_followed(tmp_path, monkeypatch):
    """After the first publication, every public file becomes a link; none is written through."""
    from agents.outputs import StagedOutputs
    from agents.train import train
    from qbm_env.config import QBMConfig

    outside = tmp_path / "outside"
    outside.mkdir()
    run = tmp_path / "run"
    planted: dict[Path, Path] = {}
    publish = StagedOutputs.publish

    def publish_then_plant(self, final=False):
        publish(self, final)
        if not final and not planted:
            public = [p for p in _files(run) if not str(p).startswith(".training-")]
            for i, name in enumerate(public):
                target = outside / f"target-{i}"
                target.write_text("untouched\n")
                (run / name).unlink()
                (run / name).symlink_to(target)
                planted[run / name] = target

    monkeypatch.setattr(StagedOutputs, "publish", publish_then_plant)
    config = QBMConfig(width=8, height=8)
    train(config, run, timesteps=96, n_envs=2, n_steps=16, batch_size=16, checkpoints=3)
    assert {str(p.relative_to(run)) for p in planted} >= {"monitor/0.monitor.csv", "progress.csv"}
    _untouched(planted, live=True)
    for link in planted:  # what was written again replaced its link; a past checkpoint was not
        assert link.is_symlink() == (link.parent.name == "checkpoints"), link


def test_compare_refuses_a_link_planted_at_its_log_while_it_runs(tmp_path, monkeypatch, capsys):
    import agents.compare
    from qbm_env.cli import main as qbm

    out, target = tmp_path / "out", tmp_path / "target"
    target.write_text("untouched\n")
    run_episode = agents.compare.run_episode

    def episode_then_plant(*args, **kwargs):
        record = run_episode(*args, **kwargs)
        if not (out / "episodes.jsonl").is_symlink():
            (out / "episodes.jsonl").unlink()
            (out / "episodes.jsonl").symlink_to(target)
        return record

    monkeypatch.setattr(agents.compare, "run_episode", episode_then_plant)
    assert qbm([*COMPARE_ARGV, "--out", str(out)]) == 2
    assert "symbolic link" in capsys.readouterr().err
    assert target.read_text() == "untouched\n"


# --- qbm evaluate: its own folder, progress, the lattice size --------------------------


def test_evaluate_writes_a_new_folder_each_time_and_leaves_trains_eval(written, tmp_path):
    import shutil

    from qbm_env.cli import main as qbm

    run = tmp_path / "run"
    shutil.copytree(written["root"] / "run", run)
    before = {p: (run / "eval" / p).read_bytes() for p in ("compare.md", "cracks.png")}
    (run / "eval-1").symlink_to(tmp_path / "nowhere")  # a link takes a name, never a write
    argv = ["evaluate", str(run / "model.zip"), "--seeds", "3", "--baselines", "extremal"]
    assert qbm([*argv, "--no-figure"]) == 0
    assert qbm(argv) == 0
    assert {p: (run / "eval" / p).read_bytes() for p in before} == before
    assert not (tmp_path / "nowhere").exists()
    assert sorted(p.name for p in (run / "eval-2").iterdir()) == [
        "compare.csv", "compare.md", "episodes.csv"
    ]  # fmt: skip
    assert (run / "eval-3" / "cracks.png").is_file()


def test_evaluate_without_the_figure_removes_a_stale_one(written, tmp_path):
    import shutil

    from agents.train import evaluate
    from qbm_env.config import QBMConfig

    run = tmp_path / "run"
    shutil.copytree(written["root"] / "run", run)
    evaluate(run / "model.zip", QBMConfig(width=8, height=8), [5], ["extremal"], figure=False)
    assert not (run / "eval" / "cracks.png").exists()
    assert "evaluation seeds [5]" in (run / "eval" / "compare.md").read_text()


def test_evaluate_shows_its_progress_over_the_episodes(written, tmp_path, monkeypatch):
    import tqdm

    from agents.train import evaluate
    from qbm_env.config import QBMConfig

    bars = []

    class Bar(tqdm.tqdm):  # counts its updates (a bar off a terminal counts none)
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            self.updates = 0
            bars.append(self)

        def update(self, n=1):
            self.updates += n
            return super().update(n)

    monkeypatch.setattr(tqdm, "tqdm", Bar)
    model = written["root"] / "run" / "model.zip"
    seeds = [5, 6]
    evaluate(model, QBMConfig(width=8, height=8), seeds, ["extremal"], figure=False,
             out=tmp_path / "e", progress=True)  # fmt: skip
    assert [(bar.total, bar.updates) for bar in bars] == [(4, 4)]


def test_evaluate_names_both_sizes_when_the_lattice_differs(fake_model, monkeypatch, capsys):
    import json

    import agents.evaluate
    from qbm_env.cli import main as qbm

    assert qbm(["evaluate", str(fake_model), "--width", "10", "--height", "10"]) == 2
    err = capsys.readouterr().err
    assert "trained on 8x8, evaluated on 10x10" in err and err.count("\n") == 1
    meta_path = fake_model.with_name("env_options.json")
    meta = json.loads(meta_path.read_text())
    meta["env_options"] = {"observation": "candidates", "reward": "regret", "k": 4}
    meta_path.write_text(json.dumps(meta))  # the compact kind has the same shape at any size
    monkeypatch.setattr(agents.evaluate, "evaluate", lambda *a, **k: [])
    monkeypatch.setattr(agents.evaluate, "markdown_table", lambda rows: "")
    assert qbm(["evaluate", str(fake_model), "--width", "10", "--height", "10"]) == 0
    err = capsys.readouterr().err
    assert err == "qbm evaluate: note: the model was trained on 8x8, evaluated on 10x10\n"


# --- the agents' module commands (python -m agents.objective, python -m agents.tune) ------

MODULE_BAD = {
    "agents.objective": {
        **MODEL_BAD,
        "--policies": ["nope", "thermal:0"],
        "--seeds": ["5-1", "x"],
        "--rewards": ["nope"],
        "--gamma": ["0", "1.5", "nan"],
        "--out": ["", "{file}"],
        "--jobs": ["0", "x"],
    },
    "agents.tune": {
        "--env": ["", "x"],
        "--algo": ["x"],
        "--observation": ["x"],
        "--trials": ["0"],
        "--timesteps": ["0"],
        "--evaluations": ["0"],
        "--validation-seeds": ["5-1", "x"],
        "--seed": ["-1"],
        "--warm-start": ["nope"],
        # without --warm-start, or out of range
        "--warm-start-episodes": ["0", "x", "3"],
        "--warm-start-scale": ["0", "nan", "3"],
        "--shaping": [None],  # the steps task has no strength term to shape
        "--n-envs": ["0"],
        "--out": ["", "{file}"],
        "--report": [None],  # a folder with no search recorded
    },
}
MODULE_BASE = {
    "agents.objective": ["--seeds", "0", "--width", "8", "--height", "8", "--out", "out"],
    "agents.tune": ["--env", "QBM-Steps-32x32-v0", "--out", "out", "--trials", "1"],
}


def test_every_option_of_the_module_commands_has_its_bad_values_tested():
    import importlib

    for module, bad in MODULE_BAD.items():
        parser = importlib.import_module(module).build_parser()
        for action in parser._actions:
            name = action.option_strings[0] if action.option_strings else action.dest
            assert name in FLAGS or bad.get(name), f"python -m {module} {name}: no bad value"


MODULE_CASES = [(m, o, v) for m, bad in MODULE_BAD.items() for o, vs in bad.items() for v in vs]


@pytest.mark.parametrize(("module", "option", "value"), MODULE_CASES)
def test_a_bad_option_of_a_module_command_is_one_line_and_exit_2_before_any_work(
    module, option, value, tmp_path, monkeypatch, capsys
):
    import importlib

    if module == "agents.tune":
        pytest.importorskip("optuna")  # in the test extra; the tuner's options need it
    import agents.objective
    import agents.train

    def work(*args, **kwargs):
        raise AssertionError("work started before the options were checked")

    monkeypatch.setattr(agents.objective, "objective_rows", work)
    monkeypatch.setattr(agents.train, "train", work)
    monkeypatch.chdir(tmp_path)
    (tmp_path / "a_file").write_text("not a folder\n")
    if value is not None:
        value = value.format(file="a_file")
    argv = [*MODULE_BASE[module], option] + ([] if value is None else [value])
    before = sorted(p.name for p in tmp_path.iterdir())
    with pytest.raises(SystemExit) as stop:
        importlib.import_module(module).main(argv)
    assert stop.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith(f"python -m {module}: error: ") and err.count("\n") == 1, err
    assert sorted(p.name for p in tmp_path.iterdir()) == before  # nothing made
