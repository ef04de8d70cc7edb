"""The study config: the TOML file's tables validated into a :class:`Study`."""

from __future__ import annotations

import math
import os
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from agents.compare import check_policy_spec, parse_seeds
from qbm_env.config import QBMConfig, QBMConfigError
from qbm_env.envs.rewards import REWARD_PRESETS

#: Keys of the TOML file, per table (an unknown key is an error that lists these).
STUDY_KEYS = ("evaluation", "training", "agents", "tasks")
EVALUATION_KEYS = ("seeds", "baselines")
TRAINING_KEYS = ("seeds", "timesteps", "hyperparameters", "zoo")
AGENT_KEYS = (
    "name",
    "algo",
    "observation",
    "hyperparameters",
    "priority",
    "tasks",
    "zoo",
    "timesteps",
)
TASK_KEYS = (
    "name",
    "env",
    "reward",
    "references",
    "timesteps",
    "model",
    "baselines",
    "priority",
    "hyperparameters",
    "agents",
    "evaluation_seeds",
    "training_seeds",
)
#: Arguments of ``agents.train.train`` that the study sets itself (the rest a config may set;
#: ``reward`` there is the *training* reward, e.g. a shaped one: the study always reports the
#: task's own).
_SET_BY_STUDY = ("config", "run_dir", "algo", "observation", "timesteps", "seed", "env_id")
EXTREMAL = "extremal"


class StudyError(QBMConfigError):
    """A study config that cannot run (names the file, the key and what is allowed).

    A :class:`~qbm_env.config.QBMConfigError`, so ``qbm study`` prints it as one line.
    """


@dataclass(frozen=True)
class Agent:
    """A learning algorithm on one observation kind.

    ``tasks``: the names of the tasks it trains on (``None``: every task of the study);
    ``zoo``: whether it trains with the tuned hyperparameters of ``agents.zoo`` (``None``:
    the study's ``[training] zoo``); ``timesteps``: its env steps per training on every task
    (``None``: the task's).
    """

    name: str
    algo: str
    observation: str
    hyperparameters: dict[str, Any] = field(default_factory=dict)
    priority: int = 0
    tasks: tuple[str, ...] | None = None
    zoo: bool | None = None
    timesteps: int | None = None


@dataclass(frozen=True)
class Task:
    """A reward preset on one lattice, with the reference policies that answer it.

    ``env``: the registered task id (``QBM-Strength-32x32-v0``) whose lattice and reward it
    is, or ``None`` for a task given by ``model`` and ``reward`` alone; ``gamma``: the
    discount of the reported return (the registered task's, 1 otherwise), which is also the
    training discount unless a ``hyperparameters`` table sets another.
    ``hyperparameters``: training keywords of this task (over the study's defaults);
    ``agent_hyperparameters``: per agent name, keywords of that agent on this task (over
    everything else); ``evaluation_seeds``: the held-out seeds of this task, a subset of the
    study's (``None``: all of them), for a task whose episodes are too long for all;
    ``training_seeds``: per agent name (:data:`EVERY_AGENT` for all of them), the training
    seeds of that agent on this task instead of the study's, for example more where its
    trainings disagree.
    """

    name: str
    reward: str
    config: QBMConfig
    references: tuple[str, ...] = ()
    timesteps: int | None = None
    baselines: tuple[str, ...] | None = None
    priority: int = 0
    env: str | None = None
    gamma: float = 1.0
    hyperparameters: dict[str, Any] = field(default_factory=dict)
    agent_hyperparameters: dict[str, dict[str, Any]] = field(default_factory=dict)
    evaluation_seeds: tuple[int, ...] | None = None
    training_seeds: dict[str, tuple[int, ...]] = field(default_factory=dict)


#: The key of :attr:`Task.training_seeds` that stands for every agent of the task.
EVERY_AGENT = "*"


@dataclass(frozen=True)
class Study:
    """A parsed study config (see ``agents/studies/rl.toml``)."""

    tasks: tuple[Task, ...]
    agents: tuple[Agent, ...]
    eval_seeds: tuple[int, ...]
    baselines: tuple[str, ...]
    train_seeds: tuple[int, ...]
    timesteps: int
    hyperparameters: dict[str, Any]
    zoo: bool = False
    #: the training seeds a part of the study runs (:func:`select`; ``None``: all)
    only_seeds: tuple[int, ...] | None = None

    def agents_of(self, task: Task) -> tuple[Agent, ...]:
        """The agents that train on ``task``."""
        return tuple(a for a in self.agents if a.tasks is None or task.name in a.tasks)

    def timesteps_of(self, task: Task, agent: Agent | None = None) -> int:
        """Env steps per training: the agent's, else the task's, else the study's."""
        if agent is not None and agent.timesteps is not None:
            return agent.timesteps
        return task.timesteps if task.timesteps is not None else self.timesteps

    def eval_seeds_of(self, task: Task) -> tuple[int, ...]:
        """The held-out seeds ``task`` is evaluated on: its own subset, else the study's."""
        return task.evaluation_seeds if task.evaluation_seeds is not None else self.eval_seeds

    def train_seeds_of(self, task: Task, agent: Agent) -> tuple[int, ...]:
        """Training seeds of ``agent`` on ``task``: the task's for that agent, else the task's
        for every agent, else the study's ``[training] seeds`` (within :func:`select`'s)."""
        own = task.training_seeds
        seeds = own.get(agent.name, own.get(EVERY_AGENT, self.train_seeds))
        if self.only_seeds is not None:
            seeds = tuple(s for s in seeds if s in self.only_seeds)
        return seeds

    def all_train_seeds(self) -> tuple[int, ...]:
        """Every training seed of the study, in order (the study's, then the tasks' others)."""
        seen = list(self.train_seeds)
        for task in self.tasks:
            for seeds in task.training_seeds.values():
                seen += [s for s in seeds if s not in seen]
        if self.only_seeds is not None:
            seen = [s for s in seen if s in self.only_seeds]
        return tuple(seen)

    def baselines_of(self, task: Task) -> tuple[str, ...]:
        """The task's own baselines (if it names them) or the study's."""
        return task.baselines if task.baselines is not None else self.baselines

    def hyperparameters_of(self, task: Task, agent: Agent) -> dict[str, Any]:
        """The training keywords of ``agent`` on ``task``.

        Later wins: the task's discount (``gamma``, the reported objective's), with
        ``zoo = true`` (the agent's, else the study's ``[training]``) the tuned
        hyperparameters of the task's env id and the agent's algorithm
        (:func:`agents.zoo.hyperparameters_for`), the study's
        ``[training.hyperparameters]``, the task's ``hyperparameters``, the agent's, then
        the task's ``agents.NAME`` table. ``training.json`` of each run records what it used.
        """
        tuned: dict[str, Any] = {}
        zoo_on = agent.zoo if agent.zoo is not None else self.zoo
        if zoo_on and task.env is not None:
            from agents import zoo

            tuned = dict(zoo.hyperparameters_for(task.env, agent.algo))
        return {
            "gamma": task.gamma,
            **tuned,
            **self.hyperparameters,
            **task.hyperparameters,
            **agent.hyperparameters,
            **task.agent_hyperparameters.get(agent.name, {}),
        }


def _check_keys(where: str, table: Mapping[str, Any], allowed: Sequence[str]) -> None:
    if not isinstance(table, Mapping):
        raise StudyError(f"{where}: expected a table, got {table!r}")
    unknown = sorted(set(table) - set(allowed))
    if unknown:
        raise StudyError(f"{where}: unknown key(s) {unknown}; valid keys are {list(allowed)}")


def hyperparameter_names() -> tuple[str, ...]:
    """The keyword arguments of :func:`agents.train.train` a config may set."""
    import inspect

    from agents.train import train

    return tuple(n for n in inspect.signature(train).parameters if n not in _SET_BY_STUDY)


#: Training keywords checked before any job starts: name -> (test, what it must be).
_HYPER_CHECKS: dict[str, tuple[Any, str]] = {
    "n_envs": (lambda v: _is_int(v) and v >= 1, "an integer >= 1"),
    "n_steps": (lambda v: _is_int(v) and v >= 2, "an integer >= 2"),
    "batch_size": (lambda v: _is_int(v) and v >= 2, "an integer >= 2"),
    "n_epochs": (lambda v: _is_int(v) and v >= 1, "an integer >= 1"),
    "hidden": (lambda v: _is_int(v) and v >= 1, "an integer >= 1"),
    "k": (lambda v: _is_int(v) and v >= 1, "an integer >= 1"),
    "torch_threads": (lambda v: _is_int(v) and v >= 1, "an integer >= 1"),
    "checkpoints": (lambda v: _is_int(v) and v >= 0, "an integer >= 0"),
    "verbose": (lambda v: _is_int(v) and v in (0, 1, 2), "0, 1 or 2"),
    "capacity": (lambda v: v is None or (_is_int(v) and v >= 1), "an integer >= 1"),
    "learning_rate": (lambda v: _is_real(v) and 0 < v < math.inf, "a number > 0"),
    "gamma": (lambda v: _is_real(v) and 0 < v <= 1, "a number in (0, 1]"),
    "gae_lambda": (lambda v: _is_real(v) and 0 <= v <= 1, "a number in [0, 1]"),
    "ent_coef": (lambda v: _is_real(v) and 0 <= v < math.inf, "a number >= 0"),
    "vf_coef": (lambda v: _is_real(v) and 0 <= v < math.inf, "a number >= 0"),
    "clip_range": (lambda v: _is_real(v) and 0 < v < math.inf, "a number > 0"),
    "reward": (lambda v: v in REWARD_PRESETS, f"one of {sorted(REWARD_PRESETS)}"),
    "net_arch": (
        lambda v: isinstance(v, list) and all(_is_int(x) and x >= 1 for x in v),
        "a list of integers >= 1",
    ),
    "env_kwargs": (lambda v: isinstance(v, Mapping), "a table of env options"),
    "shaping": (lambda v: isinstance(v, bool), "true or false"),
    "warm_start": (lambda v: v is None or isinstance(v, str), "a baseline policy name"),
    "warm_start_episodes": (lambda v: _is_int(v) and v >= 1, "an integer >= 1"),
    "warm_start_scale": (lambda v: _is_real(v) and v > 0, "a number > 0"),
}


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _is_real(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def _hyper(where: str, table: Any) -> dict[str, Any]:
    table = table if table is not None else {}
    _check_keys(where, table, hyperparameter_names())
    for key, value in table.items():
        test, what = _HYPER_CHECKS.get(key, (lambda v: True, ""))
        if not test(value):
            raise StudyError(f"{where}.{key}={value!r}: expected {what}")
    return dict(table)


def _seeds(where: str, value: Any) -> tuple[int, ...]:
    if isinstance(value, str):
        try:
            seeds = parse_seeds(value)
        except ValueError as exc:
            raise StudyError(f"{where}: {exc}") from None
    elif isinstance(value, list) and all(
        isinstance(s, int) and not isinstance(s, bool) for s in value
    ):
        seeds = list(value)
    else:
        raise StudyError(f"{where}={value!r}: expected a list of integers or e.g. '0-99'")
    if not seeds or len(set(seeds)) != len(seeds):
        raise StudyError(f"{where}={value!r}: needs distinct seeds, at least one")
    return tuple(seeds)


def _training_seeds(
    where: str, value: Any, agent_names: Sequence[str]
) -> dict[str, tuple[int, ...]]:
    """A task's ``training_seeds``: seeds for every agent, or a table of seeds per agent."""
    if value is None:
        return {}
    if not isinstance(value, Mapping):
        return {EVERY_AGENT: _train_seeds(where, value)}
    _check_keys(where, value, agent_names)
    return {name: _train_seeds(f"{where}.{name}", seeds) for name, seeds in value.items()}


def _train_seeds(where: str, value: Any) -> tuple[int, ...]:
    """Training seeds: distinct, each a seed numpy and torch take (``0 .. 2**32 - 1``)."""
    from agents import checks

    seeds = _seeds(where, value)
    for s in seeds:
        try:
            checks.seed(where, s)
        except ValueError as exc:
            raise StudyError(str(exc)) from None
    return seeds


def load_study(path: str | os.PathLike[str]) -> Study:
    """Read and validate a study config; every error names the file and the key."""
    path = Path(path)
    try:
        with open(path, "rb") as fh:
            raw = tomllib.load(fh)
    except OSError as exc:
        raise StudyError(f"--config {str(path)!r}: {exc.strerror or exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise StudyError(f"{path}: not valid TOML ({exc})") from None
    try:
        return parse_study(raw)
    except StudyError as exc:
        raise StudyError(f"{path}: {exc}") from None


def parse_study(raw: Mapping[str, Any]) -> Study:
    """A :class:`Study` from the TOML file's content (a mapping)."""
    _check_keys("top level", raw, STUDY_KEYS)
    for name in STUDY_KEYS:
        if name not in raw:
            raise StudyError(f"missing [{name}]")
    ev, tr = raw["evaluation"], raw["training"]
    _check_keys("[evaluation]", ev, EVALUATION_KEYS)
    _check_keys("[training]", tr, TRAINING_KEYS)
    eval_seeds = _seeds("evaluation.seeds", ev.get("seeds"))
    train_seeds = _train_seeds("training.seeds", tr.get("seeds"))
    baselines = _baselines("evaluation.baselines", ev.get("baselines", [EXTREMAL]))
    timesteps = _positive("training.timesteps", tr.get("timesteps"))
    hyper = _hyper("training.hyperparameters", tr.get("hyperparameters"))
    agents = []
    for i, a in enumerate(_list("agents", raw["agents"])):
        where = f"agents[{i}]"
        _check_keys(where, a, AGENT_KEYS)
        for key in ("name", "algo", "observation"):
            if not isinstance(a.get(key), str):
                raise StudyError(f"{where}.{key}: expected a string, got {a.get(key)!r}")
        from agents.train import ALGOS

        if a["algo"] not in ALGOS:
            raise StudyError(f"{where}.algo={a['algo']!r}: must be one of {list(ALGOS)}")
        agents.append(
            Agent(
                a["name"],
                a["algo"],
                a["observation"],
                _hyper(f"{where}.hyperparameters", a.get("hyperparameters")),
                _integer(f"{where}.priority", a.get("priority", 0)),
                _names(f"{where}.tasks", a.get("tasks")),
                _flag(f"{where}.zoo", a.get("zoo")),
                None
                if a.get("timesteps") is None
                else _positive(f"{where}.timesteps", a["timesteps"]),
            )
        )
    agent_names = [a.name for a in agents]
    tasks = []
    for i, t in enumerate(_list("tasks", raw["tasks"])):
        where = f"tasks[{i}]"
        _check_keys(where, t, TASK_KEYS)
        if not isinstance(t.get("name"), str):
            raise StudyError(f"{where}.name: expected a string, got {t.get('name')!r}")
        env_id, gamma, model, reward = _registered(where, t)
        if reward not in REWARD_PRESETS:
            raise StudyError(f"{where}.reward={reward!r}: must be one of {sorted(REWARD_PRESETS)}")
        try:
            config = QBMConfig.from_dict(model)
        except (TypeError, ValueError) as exc:
            raise StudyError(f"{where}.model: {exc}") from None
        per_agent = t.get("agents", {})
        _check_keys(f"{where}.agents", per_agent, agent_names)
        per_agent = {
            name: _hyper(f"{where}.agents.{name}", table) for name, table in per_agent.items()
        }
        refs = tuple(t.get("references", []))
        for spec in refs:
            _check_spec(f"{where}.references", spec)
        steps = t.get("timesteps")
        own = t.get("baselines")
        own_seeds = None
        if t.get("evaluation_seeds") is not None:
            own_seeds = _seeds(f"{where}.evaluation_seeds", t["evaluation_seeds"])
            outside = sorted(set(own_seeds) - set(eval_seeds))
            if outside:
                raise StudyError(
                    f"{where}.evaluation_seeds: {outside[:5]} not among evaluation.seeds "
                    "(a task's held-out seeds are a subset of the study's)"
                )
        own_train = _training_seeds(f"{where}.training_seeds", t.get("training_seeds"), agent_names)
        tasks.append(
            Task(
                t["name"],
                reward,
                config,
                refs,
                None if steps is None else _positive(f"{where}.timesteps", steps),
                None if own is None else _baselines(f"{where}.baselines", own),
                _integer(f"{where}.priority", t.get("priority", 0)),
                env_id,
                gamma,
                _hyper(f"{where}.hyperparameters", t.get("hyperparameters")),
                per_agent,
                own_seeds,
                own_train,
            )
        )
    task_names = [t.name for t in tasks]
    for i, agent in enumerate(agents):
        unknown = [n for n in agent.tasks or () if n not in task_names]
        if unknown:
            raise StudyError(f"agents[{i}].tasks: {unknown} not among the tasks {task_names}")
    runs_on = {a.name: a.tasks for a in agents}
    for i, task in enumerate(tasks):
        named = [(f"agents.{n}", n) for n in task.agent_hyperparameters]
        named += [(f"training_seeds.{n}", n) for n in task.training_seeds if n != EVERY_AGENT]
        for key, name in named:
            own = runs_on[name]
            if own is not None and task.name not in own:
                raise StudyError(
                    f"tasks[{i}].{key}: agent {name!r} does not train on task "
                    f"{task.name!r} (its tasks: {list(own)})"
                )
    zoo = bool(_flag("training.zoo", tr.get("zoo", False)))
    if zoo or any(a.zoo for a in agents):
        from agents import zoo as zoo_module

        if not hasattr(zoo_module, "hyperparameters_for"):
            raise StudyError("zoo = true: agents.zoo has no tuned hyperparameters")
    for what, names in (("task", [t.name for t in tasks]), ("agent", [a.name for a in agents])):
        if len(set(names)) != len(names) or not all(_safe_name(n) for n in names):
            raise StudyError(f"{what} names {names}: must be distinct words of [A-Za-z0-9_.-]")
    return Study(
        tuple(tasks), tuple(agents), eval_seeds, baselines, train_seeds, timesteps, hyper, zoo
    )


def _registered(where: str, t: Mapping[str, Any]) -> tuple[str | None, float, dict[str, Any], Any]:
    """A task's env id, reported discount, model options and reward.

    With ``env``, the lattice and the reward are the registered task's; ``model`` may add
    options it does not fix (for example ``temperature``) and ``reward``, if given, must be
    the task's.
    """
    model = t.get("model", {})
    if not isinstance(model, Mapping):
        raise StudyError(f"{where}.model: expected a table, got {model!r}")
    env_id = t.get("env")
    if env_id is None:
        return None, 1.0, dict(model), t.get("reward")
    from qbm_env.envs.tasks import TASKS_BY_ID

    if env_id not in TASKS_BY_ID:
        raise StudyError(f"{where}.env={env_id!r}: must be one of {sorted(TASKS_BY_ID)}")
    registered = TASKS_BY_ID[env_id]
    options = dict(registered.options)
    reward = options.pop("reward")
    if t.get("reward", reward) != reward:
        raise StudyError(f"{where}.reward={t['reward']!r}: {env_id} fixes reward={reward!r}")
    for key, value in model.items():
        if key in options and options[key] != value:
            raise StudyError(
                f"{where}.model.{key}={value!r}: {env_id} fixes {key}={options[key]!r}"
            )
    return env_id, float(registered.gamma), {**model, **options}, reward


def check_envs(study: Study) -> None:
    """Build every env the study will use (baselines' and each agent's training env) before
    any job starts; a task whose options an env refuses is a :class:`StudyError` naming it."""
    from agents.train import env_options_for
    from qbm_env.envs.qbm import QBMEnv

    for task in study.tasks:
        uses: list[tuple[str, dict[str, Any]]] = [("baselines", {})]
        for agent in study.agents_of(task):
            hyper = study.hyperparameters_of(task, agent)
            options = env_options_for(
                agent.algo,
                agent.observation,
                hyper.get("reward", task.reward),
                hyper.get("capacity"),
                hyper.get("k", 8),
            )
            uses.append((f"agent {agent.name}", {**options, **hyper.get("env_kwargs", {})}))
        for who, options in uses:
            try:
                QBMEnv.from_config(task.config, **options).close()
            except (TypeError, ValueError) as exc:
                msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
                raise StudyError(f"task {task.name!r} ({who}): the env refuses it: {msg}") from None


def _baselines(where: str, value: Any) -> tuple[str, ...]:
    if not isinstance(value, list):
        raise StudyError(f"{where}={value!r}: expected a list of policy names")
    if EXTREMAL not in value:
        raise StudyError(f"{where} must include 'extremal' (the paired reference)")
    for spec in value:
        _check_spec(where, spec)
    return tuple(value)


def _flag(where: str, value: Any) -> bool | None:
    if value is not None and not isinstance(value, bool):
        raise StudyError(f"{where}={value!r}: expected true or false")
    return value


def _names(where: str, value: Any) -> tuple[str, ...] | None:
    if value is None:
        return None
    if not isinstance(value, list) or not value or not all(isinstance(v, str) for v in value):
        raise StudyError(f"{where}={value!r}: expected a list of task names")
    return tuple(value)


def _list(where: str, value: Any) -> list[Any]:
    if not isinstance(value, list):
        raise StudyError(f"[[{where}]]: expected an array of tables")
    return value


def _positive(where: str, value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise StudyError(f"{where}={value!r}: expected an integer >= 1")
    return value


def _integer(where: str, value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise StudyError(f"{where}={value!r}: expected an integer")
    return value


def _safe_name(name: str) -> bool:
    return bool(name) and all(c.isalnum() or c in "_.-" for c in name)


def _check_spec(where: str, spec: Any) -> None:
    if not isinstance(spec, str) or spec.startswith("sb3:"):
        raise StudyError(f"{where}: {spec!r} is not a baseline or reference policy name")
    try:
        check_policy_spec(spec)
    except ValueError as exc:
        raise StudyError(f"{where}: {exc}") from None


def select(
    study: Study,
    tasks: Sequence[str] | None = None,
    agents: Sequence[str] | None = None,
    train_seeds: Sequence[int] | None = None,
) -> Study:
    """The part of ``study`` with only the named tasks, agents and training seeds."""
    from dataclasses import replace

    def pick(what: str, given: Sequence[Any] | None, known: Sequence[Any]) -> list[Any]:
        if given is None:
            return list(known)
        unknown = [g for g in given if g not in known]
        if unknown:
            raise StudyError(f"{what} {unknown} not in the study; it has {list(known)}")
        return [k for k in known if k in given]

    names = pick("task(s)", tasks, [t.name for t in study.tasks])
    kinds = pick("agent(s)", agents, [a.name for a in study.agents])
    seeds = pick("training seed(s)", train_seeds, list(study.all_train_seeds()))
    return replace(
        study,
        tasks=tuple(t for t in study.tasks if t.name in names),
        agents=tuple(a for a in study.agents if a.name in kinds),
        only_seeds=None if train_seeds is None else tuple(seeds),
    )
