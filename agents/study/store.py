"""The study folder's records: ``episodes.jsonl`` (one line per episode) and ``costs.json``."""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from agents.study.config import StudyError
from qbm_env.config import QBMConfig
from qbm_env.files import append_bytes, atomic_write


class EpisodeStore:
    """``episodes.jsonl``: one line per finished episode, keyed by ``(group, policy, seed)``.

    A line cut short by an interruption (no final newline) is dropped when the store opens.
    """

    def __init__(self, path: Path) -> None:
        self.path = path
        self.records: list[dict[str, Any]] = []
        if path.is_symlink():
            raise StudyError(f"{path}: is a symbolic link; the study never writes through one")
        if path.exists():
            raw = path.read_bytes()
            try:
                text = raw.decode("utf-8")
            except UnicodeDecodeError as exc:
                at = raw[: exc.start].count(b"\n") + 1
                raise StudyError(
                    f"{path}: line {at} is not UTF-8 text (byte {exc.start}): not an episode "
                    "record; move the file away to start the episodes afresh"
                ) from None
            complete = text[: text.rfind("\n") + 1]
            if len(complete) != len(text):
                with atomic_write(path) as fh:  # the line an interruption cut short goes
                    fh.write(complete)
            for n, line in enumerate(complete.splitlines(), 1):
                try:
                    rec = json.loads(line)
                    self._key(rec)
                except (ValueError, KeyError, TypeError):
                    raise StudyError(f"{path}: line {n} is not an episode record") from None
                self.records.append(rec)
        self.done = {self._key(r) for r in self.records}

    @staticmethod
    def _key(rec: Mapping[str, Any]) -> tuple[str, str, int]:
        return str(rec["group"]), str(rec["policy"]), int(rec["seed"])

    def missing(self, group: str, label: str, seeds: Sequence[int]) -> tuple[int, ...]:
        return tuple(s for s in seeds if (group, label, s) not in self.done)

    def append(self, records: Sequence[dict[str, Any]]) -> None:
        """Append the records not yet stored, in one ``O_APPEND`` write.

        Two parts of the study running at once, each with its own store, so never
        interleave their lines.
        """
        new = []
        for rec in records:
            key = self._key(rec)
            if key not in self.done:
                new.append(rec)
                self.done.add(key)
        if not new:
            return
        append_bytes(self.path, "".join(json.dumps(rec) + "\n" for rec in new).encode())
        self.records.extend(new)


def lattice_group(config: QBMConfig) -> str:
    """The name under which reward-independent episodes of a lattice are stored."""
    from qbm_env.experiment.runner import point_key

    return point_key(config)


class Costs:
    """``costs.json``: CPU and wall time of every stage and training (adds up across runs)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.data: dict[str, Any] = self._read()

    def _read(self) -> dict[str, Any]:
        if not self.path.exists():
            return {}
        try:
            data = json.loads(self.path.read_bytes())
        except ValueError:  # not UTF-8, or not JSON
            data = None
        if not isinstance(data, dict):
            raise StudyError(
                f"{self.path}: not the study's cost record (garbled JSON); move it away to "
                "start the cost record afresh (the episodes and trainings are kept)"
            )
        return data

    def _reload(self) -> None:
        # another process of the same study (another stage, or other tasks) may have added
        self.data = self._read()

    def add(self, stage: str, result: Mapping[str, Any]) -> None:
        self._reload()
        s = self.data.setdefault(stage, {"cpu_time": 0.0, "wall_time": 0.0, "episodes": 0})
        s["cpu_time"] += sum(float(r["cpu_time"]) for r in result["episodes"])
        s["episodes"] += len(result["episodes"])
        training = result.get("training")
        if training is not None:
            runs = self.data.setdefault("trainings", {})
            runs[training["run_dir"]] = training
        self._save()

    def add_wall(self, stage: str, wall: float) -> None:
        self._reload()
        s = self.data.setdefault(stage, {"cpu_time": 0.0, "wall_time": 0.0, "episodes": 0})
        s["wall_time"] += wall
        self._save()

    def _save(self) -> None:
        with atomic_write(self.path) as fh:
            fh.write(json.dumps(self.data, indent=2) + "\n")
