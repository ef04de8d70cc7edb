"""The thermal rule (docs/model.md#the-stochastic-relative): T = 0 is the extremal rule bit for
bit, a tiny T gives the extremal sequence, a seed gives one sequence, a large T a uniform choice."""

import json
import subprocess
import sys

import numpy as np
import pytest
from scipy.stats import chisquare

from qbm_env import QBMConfig, QBMConfigError, Simulation
from qbm_env.disorder import draw_z
from qbm_env.dynamics import thermal_generator, thermal_probabilities
from qbm_env.experiment.runner import point_key

SMALL = QBMConfig(width=12, height=12)

# The break sequences of seed 4 on 12 x 12 before the thermal rule existed.
EXTREMAL_12 = {
    "node": [218, 222, 253, 257, 289, 291, 321, 325, 357, 361, 389, 393, 14, 16, 17, 21, 52, 54,
             359, 294, 85, 87, 117, 119, 154, 182, 151, 147, 186, 152, 150],
    "triangle": [218, 222, 253, 257, 289, 291, 321, 325, 357, 361, 359, 389, 393, 17, 21, 52,
                 54, 85, 87, 117, 119, 150, 154, 152, 182, 186],
}  # fmt: skip


@pytest.mark.parametrize("rule", ["node", "triangle"])
def test_zero_temperature_is_the_extremal_rule_of_before(rule):
    config = SMALL.replace(interface=rule, temperature=0.0)
    assert config == SMALL.replace(interface=rule)
    sim = Simulation(config, seed=4)
    assert sim.thermal_rng is None  # T = 0 draws nothing
    assert sim.run().order == EXTREMAL_12[rule]
    # records and experiment keys of the extremal rule are those of before
    assert "temperature" not in config.to_dict()
    assert point_key(QBMConfig(width=12, height=12)) == (
        '{"a":1.0,"alpha":1.0,"beta":0.5,"boundary":"periodic","eta":1.0,"grips":"rigid",'
        '"height":12,"interface":"node","max_steps":null,"strain":0.5,"width":12,"x_sup":0.5}'
    )


@pytest.mark.parametrize("rule", ["node", "triangle"])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_tiny_temperature_gives_the_extremal_sequence(rule, seed):
    config = QBMConfig(width=16, height=16, interface=rule)
    extremal = Simulation(config, seed=seed).run()
    thermal = Simulation(config.replace(temperature=1e-12), seed=seed).run()
    assert thermal.order == extremal.order
    assert thermal.stop_reason == extremal.stop_reason


def test_the_seed_gives_one_sequence_and_leaves_the_disorder_alone():
    config = QBMConfig(width=16, height=16, temperature=0.5)
    first = Simulation(config, seed=3).run()
    assert Simulation(config, seed=3).run().order == first.order
    assert Simulation(config, seed=4).run().order != first.order
    # the disorder is the seed's, whatever the temperature; the draws come from its child
    np.testing.assert_array_equal(first.z, Simulation(config.replace(temperature=0), seed=3).z)
    assert thermal_generator(3).random() == np.random.default_rng(3).spawn(1)[0].random()
    assert thermal_generator(3).random() != np.random.default_rng(3).random()
    # the thermal rule differs from the extremal one at this temperature
    assert first.order != Simulation(config.replace(temperature=0), seed=3).run().order


def test_probabilities_are_exp_minus_log_y_over_t_and_scale_free():
    config = QBMConfig(width=16, height=16, temperature=0.7)
    sim = Simulation(config, seed=1)
    for _ in range(20):
        sim.step()
    logy = sim.log_y()
    expected = np.exp(-logy / 0.7) / np.exp(-logy / 0.7).sum()  # physical units, no shift
    np.testing.assert_allclose(sim.thermal_probabilities(), expected, rtol=1e-9, atol=1e-300)
    # rescaled load and thresholds: the same probabilities, so the same sequence
    scaled = config.replace(strain=5.0, x_sup=2.0, alpha=3.0, beta=1.5)
    assert Simulation(scaled, seed=1).run().order == Simulation(config, seed=1).run().order
    # (a, eta, T) enter through a * eta and a * T
    one = Simulation(config.replace(a=2.0, eta=0.5, temperature=0.25), seed=2).run().order
    assert one == Simulation(config.replace(a=0.5, eta=2.0, temperature=1.0), seed=2).run().order


def test_thermal_probabilities_are_stable():
    p = thermal_probabilities(np.array([1e3, 1e3 + 1.0, np.inf, 1e3 + 2.0]), 1e-100)
    np.testing.assert_array_equal(p, [1.0, 0.0, 0.0, 0.0])  # no overflow, no warning
    p = thermal_probabilities(np.array([-700.0, -699.0, np.inf]), 1.0)
    np.testing.assert_allclose(p, [1 / (1 + np.exp(-1)), np.exp(-1) / (1 + np.exp(-1)), 0.0])
    with pytest.raises(ValueError, match="finite"):
        thermal_probabilities(np.array([np.inf]), 1.0)


def _first_choices(temperature, n_draws):
    """The first bond chosen on one fixed realization by ``n_draws`` independent streams."""
    config = QBMConfig(width=8, height=8, eta=0.0, temperature=temperature, max_steps=1)
    z = draw_z(0, Simulation(config.replace(temperature=0.0), seed=0).lattice.n_bonds)
    sims = [
        Simulation(config, z=z, thermal_rng=np.random.default_rng(k)).run() for k in range(n_draws)
    ]
    interface = Simulation(config, z=z, thermal_rng=np.random.default_rng(0)).interface
    counts = np.array([sum(s.order[1] == b for s in sims) for b in interface])
    return interface, counts, z


def test_large_temperature_approaches_the_uniform_choice():
    interface, counts, z = _first_choices(1e6, 3000)
    assert counts.sum() == 3000 and len(interface) == 10
    assert chisquare(counts).pvalue > 1e-3  # fixed streams: the same counts on every run
    # the test has power: a tiny temperature always takes the extremal bond
    _, cold, _ = _first_choices(1e-12, 200)
    assert cold.max() == 200 and cold[np.argmin(z[interface])] == 200
    # and at T = 0.5 the draws follow the probabilities
    _, warm, _ = _first_choices(0.5, 3000)
    p = thermal_probabilities(np.log(z[interface]), 0.5)  # eta = 0, a = 1: log y = log x
    assert chisquare(warm, 3000 * p).pvalue > 1e-3


@pytest.mark.parametrize("value", [-1.0, float("nan"), float("inf"), 1e-200, "0.5", True])
def test_bad_temperatures_fail_by_name(value):
    with pytest.raises(QBMConfigError, match="temperature=.*0: the extremal rule"):
        QBMConfig(temperature=value)


def test_explicit_z_needs_a_thermal_generator():
    config = QBMConfig(width=8, height=8, temperature=0.5)
    with pytest.raises(QBMConfigError, match="thermal_rng"):
        Simulation(config, z=np.full(176, 0.5))  # 8 x 8 periodic: 176 bonds


def test_qbm_run_takes_the_temperature(tmp_path):
    def run(*args):
        return subprocess.run(
            [sys.executable, "-m", "qbm_env.cli", "run", "--width", "8", "--height", "8",
             "--no-picture", "--quiet", "--out", str(tmp_path), *args],
            capture_output=True, text=True,
        )  # fmt: skip

    done = run("--temperature", "0.5", "--seed", "2")
    assert done.returncode == 0, done.stderr
    record = json.loads((tmp_path / "crack.json").read_text())
    config = QBMConfig.from_dict(record["config"])
    assert config.temperature == 0.5
    assert record["broken"] == Simulation(config, seed=2).run().order
    bad = run("--temperature", "-1")
    assert bad.returncode == 2 and "temperature=-1" in bad.stderr


def test_paper_thermal_study_runs_resumes_and_reports(tmp_path, capsys):
    from qbm_env.cli import main
    from qbm_env.experiment import paper
    from qbm_env.experiment.studies import STUDIES, THERMAL_TEMPERATURES

    study = STUDIES["paper_thermal"]
    assert study.n == 40 and study.axes["size"] == (64,)
    assert study.axes["interface"] == ("node", "triangle")
    assert study.axes["temperature"] == THERMAL_TEMPERATURES and len(THERMAL_TEMPERATURES) >= 7
    out = tmp_path / "thermal"
    argv = ["experiment", "paper_thermal", "--sizes", "8", "--temperature", "0", "0.5"]
    argv += ["--n", "2", "--workers", "1", "--out", str(out), "--quiet", "--no-plots"]
    assert main(argv) == 0
    lines = [json.loads(s) for s in (out / "realizations.jsonl").read_text().splitlines()]
    assert len(lines) == 2 * 2 * 2
    hot = [ln for ln in lines if ln["params"].get("temperature") == 0.5]
    cold = [ln for ln in lines if "temperature" not in ln["params"]]
    assert len(hot) == len(cold) == 4  # T = 0 keeps the extremal rule's point key
    for ln in hot:
        config = QBMConfig.from_dict(ln["params"])
        assert ln["broken"] == Simulation(config, seed=ln["seed"]).run().order
    assert main(argv) == 0  # resumed: nothing left to run
    assert "0 realizations run" in capsys.readouterr().out
    assert "| temperature |" in (out / "summary.md").read_text()
    paper.write_paper_report(out, plots=False, sizes={64: 8})
    text = (out / "paper.md").read_text()
    assert "### The thermal rule" in text
    assert "| node | 0 | 2 |" in text and "| triangle | 0.5 | 2 |" in text
    assert "| L = 64 | beta = 0.5 | 1.22 | 2 |" in text  # the paper's cell: T = 0 cracks only
