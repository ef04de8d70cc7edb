"""Time :func:`qbm_env.measure.measure_crack` per metric on cracks grown by the model.

``python -m qbm_env.measure.bench [--sizes 64 128] [--eta 0 1] [--seed 0]`` grows one crack
per (size, eta) to breakdown and prints a Markdown table of the CPU time of each metric
(measured alone, so shared work such as the backbone is counted in each metric that needs
it) and of ``"all"`` together.
"""

from __future__ import annotations

import argparse
import time

from qbm_env.config import QBMConfig
from qbm_env.dynamics import Simulation
from qbm_env.measure import METRICS, measure_crack


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[64, 128])
    parser.add_argument("--eta", type=float, nargs="+", default=[0.0, 1.0])
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    cols = [*METRICS, "all"]
    print("| W x H | eta | broken | run (s) | " + " | ".join(cols) + " |")
    print("|---" * (4 + len(cols)) + "|")
    for size in args.sizes:
        for eta in args.eta:
            cfg = QBMConfig(width=size, height=size, eta=eta)
            t0 = time.process_time()
            sim = Simulation(cfg, seed=args.seed).run()
            run = time.process_time() - t0
            cells = []
            for name in cols:
                t0 = time.process_time()
                measure_crack(sim, name)
                cells.append(f"{time.process_time() - t0:.3f}")
            print(
                f"| {size} x {size} | {eta:g} | {sim.n_broken} | {run:.1f} | "
                + " | ".join(cells)
                + " |",
                flush=True,
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
