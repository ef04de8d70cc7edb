"""No command writes through a symbolic link planted at any file it writes.

One table, :data:`COMMANDS`, lists every command that writes files: how to run it small, the
files its docs name, and the files a link at which stops it (those it appends to, and lock
files). For each command the test runs it once to learn every file it writes (the library's
files included: stable-baselines3's logger, monitor and checkpoints, matplotlib's figures),
then runs it again with a link at every one of those names, dangling and live (the live
targets hold what the first run wrote, so that a command that reads before it writes reads
something sensible), and checks that no target was written or created. A link at a file
written whole is replaced by the new file; a link at a file that is appended to is refused
(exit status 2, one line naming the link), never followed. A command added later gets a row.
"""

from __future__ import annotations

import fnmatch
import importlib.util
import shutil
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import pytest

pytest.importorskip("matplotlib")


def _qbm(argv: list[str]) -> int:
    from qbm_env.cli import main

    return main(argv)


def _study_main(argv: list[str]) -> int:
    from agents.study.cli import main

    return main(argv)


def _objective_main(argv: list[str]) -> int:
    from agents.objective import main

    return main(argv)


def _tune_main(argv: list[str]) -> int:
    from agents.tune import main

    return main(argv)


def _paper_main(argv: list[str]) -> int:
    from qbm_env.experiment.paper.report import main

    return main(argv)


@dataclass(frozen=True)
class Command:
    """One command that writes files into the folder ``{out}`` of its ``argv``.

    ``writes``: patterns of the files its docs name (each must match a file the run writes).
    ``refused``: patterns of the files a link at which stops the command (exit 2).
    ``kept_if_live``: patterns of the files a live link at which may stay (the command finds
    their work done, reads them and writes nothing there). ``inputs``: files put in ``{out}``
    before each run (a page whose marked block it fills), not planted. ``argv`` may name
    ``{model}``, ``{config}``, ``{paper}`` and ``{study}`` besides ``{out}``
    (:class:`Resources`).
    """

    name: str
    argv: tuple[str, ...]
    writes: tuple[str, ...]
    refused: tuple[str, ...] = ()
    kept_if_live: tuple[str, ...] = ()
    inputs: dict[str, str] = field(default_factory=dict)
    main: Callable[[list[str]], int] = _qbm
    marks: tuple[pytest.MarkDecorator, ...] = ()


MODEL = ("--width", "8", "--height", "8")
TRAIN = ("--timesteps", "32", "--n-envs", "2", "--n-steps", "16", "--batch-size", "16")
STUDY_PAGE = "# RL study\n\n<!-- rl-study-report:start -->\n<!-- rl-study-report:end -->\n"
PAPER_PAGE = "# Paper\n\n<!-- paper-report:start -->\n<!-- paper-report:end -->\n"
PAPER_STUDY = ("experiment", "paper_thermal", "--sizes", "64", "--n", "1", "--temperature",
               "0.05", "--interface", "node", "--quiet")  # fmt: skip

COMMANDS = [
    Command(
        "qbm run",
        ("run", *MODEL, "--quiet", "--out", "{out}"),
        ("crack.json", "crack.png"),
    ),
    Command(
        "qbm experiment",
        ("experiment", "grid", "--sizes", "8", "--n", "2", "--quiet", "--out", "{out}"),
        (
            "realizations.jsonl",
            "summary.md",
            "summary.csv",
            "error_vs_cpu.csv",
            "commands.txt",
            "plots/*.png",
        ),  # fmt: skip
        refused=("realizations.jsonl", ".qbm-experiment.lock"),
    ),
    Command(
        "qbm experiment paper",
        (*PAPER_STUDY, "--out", "{out}"),
        ("paper.md", "paper_measurements.jsonl", "img/paper_family.png", "summary.md"),
        refused=("realizations.jsonl", ".qbm-experiment.lock", "paper_measurements.jsonl"),
    ),
    Command(
        "python -m qbm_env.experiment.paper --docs",
        ("{paper}", "--docs", "{out}"),
        ("img/*.png",),
        inputs={"paper.md": PAPER_PAGE},
        main=_paper_main,
    ),
    Command(
        "qbm bench fuzz",
        ("bench", "fuzz", "--count", "2", "--max-size", "6", "--quiet", "--out", "{out}"),
        ("fuzz.jsonl",),
    ),
    Command(
        "qbm bench kernels",
        ("bench", "kernels", "--size", "8", "--repeats", "1", "--out", "{out}"),
        ("kernels.json",),
    ),
    Command(
        "qbm bench sizes",
        ("bench", "sizes", "--sizes", "8", "--out", "{out}"),
        ("sizes.json", "sizes.png"),
    ),
    Command(
        "qbm bench solvers",
        (
            "bench",
            "solvers",
            *MODEL,
            "--seeds",
            "1",
            "--solvers",
            "direct,auto",
            "--cg-tols",
            "1e-8",
            "--out",
            "{out}",
        ),  # fmt: skip
        ("solvers.json", "solvers.png"),
    ),
    Command(
        "qbm train",
        ("train", *MODEL, *TRAIN, "--eval-seeds", "0", "--run-dir", "{out}"),
        (
            "model.zip",
            "env_options.json",
            "training.json",
            "progress.csv",
            "monitor/*.monitor.csv",
            "checkpoints/*.zip",
            "eval/compare.md",
            "eval/compare.csv",
            "eval/episodes.csv",
            "eval/cracks.png",
        ),  # fmt: skip
    ),
    Command(
        "qbm evaluate",
        ("evaluate", "{model}", "--seeds", "0", "--baselines", "extremal", "--out", "{out}"),
        ("compare.md", "compare.csv", "episodes.csv", "cracks.png"),
        refused=("*",),  # --out must be a new or empty folder: a link there is an entry
    ),
    Command(
        "qbm compare",
        (
            "compare",
            "--policies",
            "extremal",
            "random",
            "--seeds",
            "0-1",
            *MODEL,
            "--out",
            "{out}",
        ),  # fmt: skip
        ("episodes.jsonl", "compare.md", "compare.csv", "episodes.csv", "cracks.png"),
    ),
    Command(
        "python -m agents.objective",
        (
            "--policies",
            "extremal",
            "--seeds",
            "0",
            "--rewards",
            "regret",
            "--gamma",
            "1",
            *MODEL,
            "--out",
            "{out}",
        ),  # fmt: skip
        ("objective.md", "objective.csv"),
        main=_objective_main,
    ),
    Command(
        "python -m agents.tune",
        (
            "--env",
            "QBM-Steps-32x32-v0",
            "--trials",
            "1",
            "--timesteps",
            "256",
            "--evaluations",
            "1",
            "--validation-seeds",
            "0",
            "--n-envs",
            "2",
            "--out",
            "{out}",
        ),  # fmt: skip
        (
            "trials.json",
            "trials.csv",
            "best.json",
            "sampler.pkl",
            "trial_000/model.zip",
            "trial_000/training.json",
        ),
        # a resumed search finds its trial done (and reads the sampler it pickled)
        kept_if_live=("trial_000/*", "sampler.pkl"),
        main=_tune_main,
        marks=(
            pytest.mark.skipif(
                importlib.util.find_spec("optuna") is None, reason="optuna: the tune extra"
            ),
        ),
    ),
    Command(
        "qbm study",
        ("study", "--config", "{config}", "--out", "{out}"),
        (
            "episodes.jsonl",
            "costs.json",
            "report.md",
            "summary.json",
            "steps-8/table.md",
            "steps-8/table.csv",
            "steps-8/curves.csv",
            "steps-8/cracks.png",
            "steps-8/train/mppo-s0/model.zip",
            "steps-8/train/mppo-s0/progress.csv",
            "steps-8/train/mppo-s0/monitor/*.monitor.csv",
            "steps-8/train/mppo-s0/checkpoints/*.zip",
        ),  # fmt: skip
        refused=("episodes.jsonl", ".study.lock"),
        kept_if_live=("steps-8/train/*",),  # a training found done is not run again
    ),
    Command(
        "python -m agents.study --docs",
        ("--config", "{config}", "--out", "{study}", "--only", "report", "--docs", "{out}"),
        ("rl-study/*.png",),
        inputs={"rl-study.md": STUDY_PAGE},
        main=_study_main,
    ),
]

TINY_STUDY = """
[evaluation]
seeds = "100-101"
baselines = ["extremal", "random"]

[training]
seeds = [0]
timesteps = 64
hyperparameters = { n_envs = 1, n_steps = 32, batch_size = 32 }

[[agents]]
name = "mppo"
algo = "maskable_ppo"
observation = "interface"

[[tasks]]
name = "steps-8"
reward = "steps"
model = { width = 8, height = 8 }
"""


class Resources:
    """What the commands' ``argv`` refer to besides ``{out}``, made once, when first asked."""

    def __init__(self, root: Path) -> None:
        self.root = root
        self.made: dict[str, str] = {}

    def __getitem__(self, key: str) -> str:
        if key not in self.made:
            self.made[key] = str(getattr(self, f"_make_{key}")())
        return self.made[key]

    def _make_config(self) -> Path:
        path = self.root / "tiny.toml"
        path.write_text(TINY_STUDY)
        return path

    def _make_model(self) -> Path:
        run = self.root / "trained"
        assert _qbm(["train", *MODEL, *TRAIN, "--no-eval", "--run-dir", str(run)]) == 0
        return run / "model.zip"

    def _make_paper(self) -> Path:
        out = self.root / "paper"
        assert _qbm([*PAPER_STUDY, "--no-plots", "--out", str(out)]) == 0
        return out

    def _make_study(self) -> Path:
        out = self.root / "study"
        assert _study_main(["--config", self["config"], "--out", str(out)]) == 0
        return out


@pytest.fixture(scope="module")
def resources(tmp_path_factory: pytest.TempPathFactory) -> Resources:
    return Resources(tmp_path_factory.mktemp("resources"))


def _files(folder: Path) -> list[str]:
    """Every file and link under ``folder``, as relative POSIX paths."""
    return sorted(
        p.relative_to(folder).as_posix() for p in folder.rglob("*") if p.is_symlink() or p.is_file()
    )


def _matches(name: str, patterns: tuple[str, ...]) -> bool:
    return any(fnmatch.fnmatchcase(name, p) for p in patterns)


def _run(command: Command, resources: Resources, out: Path) -> int:
    out.mkdir(parents=True, exist_ok=True)
    for name, text in command.inputs.items():
        (out / name).write_text(text)
    needed = {"out": str(out)}
    for arg in command.argv:
        for key in ("model", "config", "paper", "study"):
            if "{" + key + "}" in arg:
                needed[key] = resources[key]
    return command.main([arg.format(**needed) for arg in command.argv])


def _plant(out: Path, names: list[str], outside: Path, reference: Path | None) -> dict[Path, Path]:
    """A link at each name, to a file in ``outside``: a copy of ``reference/name`` if given
    (a live link), an empty file for a refused name, nothing (a dangling link) otherwise."""
    targets = {}
    for i, name in enumerate(names):
        link, target = out / name, outside / f"target-{i}"
        link.parent.mkdir(parents=True, exist_ok=True)
        if reference is not None:
            shutil.copyfile(reference / name, target)
        link.symlink_to(target)
        targets[link] = target
    return targets


def _snapshot(targets: dict[Path, Path]) -> dict[Path, bytes | None]:
    return {t: t.read_bytes() if t.exists() else None for t in targets.values()}


@pytest.mark.parametrize("command", [pytest.param(c, id=c.name, marks=c.marks) for c in COMMANDS])
def test_no_command_writes_through_a_link_at_any_file_it_writes(
    command: Command, resources: Resources, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    reference = tmp_path / "reference"
    assert _run(command, resources, reference) == 0, capsys.readouterr().err
    written = [n for n in _files(reference) if n not in command.inputs]
    for pattern in command.writes:
        assert any(fnmatch.fnmatchcase(n, pattern) for n in written), (pattern, written)
    hidden = [n for n in written if any(part.startswith(".") for part in n.split("/"))]
    assert all(_matches(n, command.writes + command.refused) for n in hidden), hidden  # no temp
    replaced = [n for n in written if not _matches(n, command.refused)]
    refused = [n for n in written if _matches(n, command.refused)]

    # a link at every file written whole: replaced (or, if live, at most read), never followed
    for live in (False, True):
        mode = "live" if live else "dangling"
        out, outside = tmp_path / mode, tmp_path / f"{mode}-targets"
        outside.mkdir()
        targets = _plant(out, replaced, outside, reference if live else None)
        before = _snapshot(targets)
        capsys.readouterr()
        assert _run(command, resources, out) == 0, capsys.readouterr().err
        assert _snapshot(targets) == before, f"{command.name}: written through a {mode} link"
        for link in targets:  # each file is written again, so its link was replaced
            kept = live and _matches(link.relative_to(out).as_posix(), command.kept_if_live)
            assert kept or (link.is_file() and not link.is_symlink()), link

    # a link at a file that is appended to (or locked): refused, never followed
    for name in refused:
        for live in (False, True):
            mode = "live" if live else "dangling"
            out = tmp_path / f"refused-{mode}-{name.replace('/', '_')}"
            outside = tmp_path / f"refused-{mode}-{name.replace('/', '_')}-targets"
            outside.mkdir()
            link, target = out / name, outside / "target"
            link.parent.mkdir(parents=True, exist_ok=True)
            if live:
                target.write_bytes(b"")
            link.symlink_to(target)
            capsys.readouterr()
            assert _run(command, resources, out) == 2, f"{command.name}: a {mode} link at {name}"
            err = capsys.readouterr().err
            assert "Traceback" not in err and ": error: " in err.splitlines()[-1], err
            assert target.exists() == live and (not live or target.read_bytes() == b""), name
