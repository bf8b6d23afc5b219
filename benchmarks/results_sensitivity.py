"""The sensitivity of the paper's comparison to its initial state, as JSON.

``exo-gym compare`` prints this table in its ``comparison.md`` but keeps no JSON of it;
``python -m benchmarks.results_sensitivity`` runs the same function with the same arguments
(:func:`exo_gym.analysis.comparison.sensitivity`: 8 starts perturbed by N(0, 1e-9 deg), seed 0)
and writes ``sensitivity.json`` for the results page (:mod:`benchmarks.results`).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from exo_gym.analysis.comparison import sensitivity
from exo_gym.io import atomic_write_json

N, SEED, SCALE_DEG = 8, 0, 1e-9  # the arguments exo-gym compare passes


def main(argv: list[str] | None = None) -> int:
    """Write ``--out``/sensitivity.json; returns the exit status."""
    p = argparse.ArgumentParser(
        prog="python -m benchmarks.results_sensitivity", description=__doc__.splitlines()[0]
    )
    p.add_argument("--reference", default="fourier", help="the reference (default fourier)")
    p.add_argument("--duration", type=float, default=10.0, help="episode length, s (default 10)")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.add_argument(
        "--overwrite", action="store_true", help="accepted for the results script; files are replaced"
    )
    args = p.parse_args(argv)
    if not (args.duration > 0 and np.isfinite(args.duration)):
        p.error(f"--duration must be a positive number of seconds, got {args.duration}")
    sens = sensitivity(args.reference, n=N, seed=SEED, scale_deg=SCALE_DEG, duration=args.duration)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_json(
        out / "sensitivity.json",
        {
            "reference": args.reference,
            "duration": args.duration,
            "starts": N,
            "seed": SEED,
            "scale_deg": SCALE_DEG,
            "controllers": {c: {k: np.asarray(v).tolist() for k, v in s.items()} for c, s in sens.items()},
        },
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
