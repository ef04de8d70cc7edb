"""The ``qbm run`` command: files written, their format, and clean errors on bad input."""

import json
import subprocess
import sys

import numpy as np
import pytest

from qbm_env import QBMConfig, Simulation
from qbm_env.cli import main
from qbm_env.io import load_crack


def test_run_writes_json_and_png(tmp_path):
    out = tmp_path / "run"
    code = main(
        [
            "run",
            "--width",
            "12",
            "--height",
            "10",
            "--seed",
            "3",
            "--solver",
            "direct",
            "--out",
            str(out),
            "--quiet",
        ]
    )
    assert code == 0
    rec = load_crack(out / "crack.json")
    sim = Simulation(QBMConfig(width=12, height=10, solver="direct"), seed=3).run()
    assert rec["broken"] == sim.order and rec["broken"][0] == rec["seed_bond"]
    assert rec["stop_reason"] == sim.stop_reason and rec["seed"] == 3
    assert len(rec["logy_min"]) == len(rec["energy"]) == len(rec["broken"]) - 1
    assert np.asarray(rec["bonds"]).shape == (sim.lattice.n_bonds, 2)
    assert np.asarray(rec["node_pos"]).shape == (12 * 10, 2)
    assert QBMConfig.from_dict(rec["config"]) == sim.config
    png = (out / "crack.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 5000
    # the record is as readable as the picture (not owner-only like its temporary file)
    assert (out / "crack.json").stat().st_mode & 0o777 == (out / "crack.png").stat().st_mode & 0o777


def test_eta_zero_record_has_null_energies(tmp_path):
    assert (
        main(
            [
                "run",
                "--width",
                "8",
                "--height",
                "8",
                "--eta",
                "0",
                "--out",
                str(tmp_path),
                "--no-picture",
                "--quiet",
            ]
        )
        == 0
    )
    rec = json.loads((tmp_path / "crack.json").read_text())
    assert all(e is None for e in rec["energy"]) and "crack.png" not in {
        p.name for p in tmp_path.iterdir()
    }


@pytest.mark.parametrize(
    "args, name",
    [
        (["--height", "7"], "height"),
        (["--width", "2"], "width"),
        (["--eta", "-1"], "eta"),
        (["--a", "0"], "a="),
        (["--alpha", "0"], "alpha"),
        (["--beta", "-1"], "beta"),
        (["--strain", "0"], "strain"),
        (["--x-sup", "0"], "x_sup"),
        (["--boundary", "round"], "boundary"),
        (["--eta", "nan"], "eta"),
        (["--seed", "-4"], "seed"),
    ],
)
def test_bad_input_exits_2_without_traceback(tmp_path, args, name):
    proc = subprocess.run(
        [sys.executable, "-m", "qbm_env.cli", "run", "--out", str(tmp_path), "--quiet", *args],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 2
    assert name in proc.stderr and "Traceback" not in proc.stderr
