"""Evaluate a saved model against the baselines: ``qbm evaluate runs/mppo16/model.zip``.

``qbm evaluate MODEL.zip --seeds 1000-1099 --out runs/mppo16/eval100`` plays the model saved by
``qbm train`` (its ``env_options.json`` beside it says which observation it was trained on)
and the baselines on the same realizations and writes the comparison tables of
``agents.compare`` (``compare.md``, ``compare.csv``, ``episodes.csv``, ``cracks.png``) into
``--out``, a new or empty folder (default: a new folder ``eval-1``, ``eval-2``, ... beside the
model, so the ``eval/`` of ``qbm train`` and earlier evaluations stay as they are). A lattice
of another size than the training's is named in a note, or refused when the model's
observation has another shape there. The lattice and model parameters are those
the model was trained with unless options override them. The model loads from any folder
(``agents`` is installed with the package; its ``agents`` extra brings torch and
stable-baselines3).
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
import zipfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from agents import checks
from agents.compare import check_policy_spec, figure_possible, markdown_table, parse_seeds
from agents.train import BASELINES, evaluate, missing_extra
from qbm_env.config import QBMConfig

#: The env options that shape a model's observation and actions (those ``sb3:PATH`` applies).
SHAPE_OPTIONS = ("observation", "capacity", "k")


def configure_parser(parser: argparse.ArgumentParser) -> None:
    """Options of ``qbm evaluate``."""
    from qbm_env.cli import add_model_options

    parser.add_argument("model", help="the model.zip saved by qbm train")
    parser.add_argument("--seeds", default="1000-1009", help="evaluation seeds [1000-1009]")
    parser.add_argument(
        "--baselines", nargs="*", default=list(BASELINES), help="baseline policies beside it"
    )
    parser.add_argument(
        "--out", default=None, help="output folder [a new eval-1, eval-2, ... beside the model]"
    )
    parser.add_argument("--jobs", type=int, default=1, help="worker processes [1]")
    parser.add_argument("--no-figure", action="store_true", help="skip cracks.png")
    add_model_options(parser)


def run_from_args(args: argparse.Namespace) -> int:
    """Evaluate as the parsed options say; 2 with a one-line message on bad input."""
    try:
        path, config, seeds, note = check_arguments(args)
        out = Path(args.out) if args.out is not None else new_folder(path.parent, "eval")
        if note:
            print(f"qbm evaluate: note: {note}", file=sys.stderr)
        figure = not args.no_figure and figure_possible("qbm evaluate", "cracks.png")
        rows = evaluate(path, config, seeds, args.baselines, args.jobs, figure, out, progress=True)
    except ModuleNotFoundError as exc:
        print(f"qbm evaluate: {missing_extra(exc, what='evaluating a model')}", file=sys.stderr)
        return 2
    except ValueError as exc:
        print(f"qbm evaluate: error: {exc}", file=sys.stderr)
        return 2
    print(markdown_table(rows))
    print(f"saved {out}")
    return 0


def check_arguments(args: argparse.Namespace) -> tuple[Path, QBMConfig, list[int], str]:
    """Check every option before anything runs or is written.

    Returns the model's path, the config, the seeds and a note for the user (empty, or the
    lattice size differing from the training's); raises ``ValueError`` naming the first bad
    option.
    """
    from qbm_env.cli import _MODEL_OPTIONS
    from qbm_env.envs.qbm import QBMEnv

    path = Path(args.model)
    meta_path = path.with_name("env_options.json")
    if not path.is_file():
        raise ValueError(f"no model file {str(path)!r}")
    if not zipfile.is_zipfile(path):
        raise ValueError(f"{str(path)!r} is not a model saved by qbm train (not a zip file)")
    if not meta_path.is_file():
        raise ValueError(f"no {meta_path.name} beside {str(path)!r} (written by qbm train)")
    meta = read_meta(meta_path)
    trained = QBMConfig.from_dict(meta["config"])
    given = {name: getattr(args, name) for name, _, _ in _MODEL_OPTIONS}
    config = trained.replace(**{k: v for k, v in given.items() if v is not None})
    seeds = parse_seeds(args.seeds)
    checks.integer("jobs", args.jobs, 1)
    for spec in args.baselines:
        check_policy_spec(spec)
    if args.out is not None:
        out = Path(args.out)
        if out.is_symlink() or (out.exists() and not out.is_dir()):
            raise ValueError(f"--out {args.out!r}: is a link or a file, not a folder")
        if out.is_dir() and any(out.iterdir()):
            raise ValueError(
                f"--out {args.out!r}: holds files already (an earlier evaluation?); "
                "name a new or empty folder"
            )
    note = ""
    if (config.width, config.height) != (trained.width, trained.height):
        trained_options = meta["env_options"]
        shape = {k: trained_options[k] for k in SHAPE_OPTIONS if k in trained_options}
        before = QBMEnv.from_config(trained, **shape).observation_space
        after = QBMEnv.from_config(config, **shape).observation_space
        sizes = (
            f"the model was trained on {trained.width}x{trained.height}, "
            f"evaluated on {config.width}x{config.height}"
        )
        if before != after:
            raise ValueError(
                f"{sizes}: its {shape['observation']!r} observation has another shape "
                "there (give --width and --height of the training, or train on this size)"
            )
        note = sizes
    return path, config, seeds, note


def read_meta(meta_path: Path) -> dict[str, Any]:
    """The ``env_options.json`` that ``qbm train`` wrote; ``ValueError`` if it is not one."""
    try:
        meta = json.loads(meta_path.read_bytes())
    except (ValueError, UnicodeDecodeError):
        raise ValueError(f"{meta_path}: not the JSON that qbm train writes") from None
    if (
        not isinstance(meta, dict)
        or not isinstance(meta.get("config"), dict)
        or not isinstance(meta.get("env_options"), dict)
    ):
        raise ValueError(f"{meta_path}: has no config and env_options (written by qbm train)")
    return meta


def new_folder(parent: Path, stem: str) -> Path:
    """A folder that did not exist: ``parent/stem-1``, or ``-2``, ... (made here, atomically)."""
    for n in itertools.count(1):
        path = parent / f"{stem}-{n}"
        try:
            path.mkdir()
        except FileExistsError:  # a folder, a file or a link (even dangling): the next name
            continue
        return path
    raise AssertionError("unreachable")


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m agents.evaluate", description=__doc__.split("\n")[0]
    )
    configure_parser(parser)
    return run_from_args(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
