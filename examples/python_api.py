"""The Python API: one episode, a disturbed and mismatched episode, a parallel batch, the model itself.

    python examples/python_api.py            # the paper's 10 s episodes, a batch of 64: 2.9 s
    python examples/python_api.py --smoke    # 1 s episodes, a batch of 8: 2.3 s

Times once compiled, on a 2-core machine shared with other work (load average 4-9), timed with
``time python examples/python_api.py ...``. The first run on a fresh install compiles the kernels
first (then cached for every later run; ``$EXO_GYM_KERNEL_DIR`` and ``$NUMBA_CACHE_DIR`` empty):
the ``--smoke`` run then took 42 s.
"""

from __future__ import annotations

import argparse

import numpy as np

import exo_gym as eg


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--smoke", action="store_true", help="1 s episodes and a batch of 8 (CI)")
    args = p.parse_args()
    duration, n = (1.0, 8) if args.smoke else (10.0, 64)

    # one episode with Table 3 gains, the paper's setting
    r = eg.simulate("smc_irc", reference="fourier", duration=duration, dt=0.002, substeps=4, gait_period=2.0)
    print("Table 3, nominal: RMSE (deg)", r.metrics.rmse_deg, "CI (Nm)", r.metrics.chattering_index,
          "EN (Nm s)", r.metrics.control_energy)
    print("recorded signals:", {k: getattr(r, k).shape for k in ("t", "q", "q_d", "tau", "s")})

    # other gains (a scalar or one value per joint), a mismatched controller model, a disturbed plant
    r = eg.simulate("smc_irc", wn=120.0, lam=(50, 60, 40), duration=duration,
                    nominal=eg.LegParams(m3=0.7), scenario="realistic", seed=3, record=False)
    print("wn = 120, mismatched model, realistic: failed", r.failed, r.metrics.fail_reason,
          "RMSE (deg)", r.metrics.rmse_deg)

    # many gain sets x seeds in one parallel kernel call
    cfg = eg.SimConfig("smc", scenario="realistic", duration=duration)
    _, table3 = cfg.gains_array()  # the (7, 3) kernel array of Table 3
    batch = cfg.run_batch(np.stack([table3] * n), seeds=range(n))
    print(f"batch of {n} realistic episodes: mean RMSE (deg)", batch.metrics.rmse_deg.mean(axis=0),
          "failure rate", batch.metrics.failed.mean())

    # the model itself: Table 1 parameters; convention="anatomical" is offered
    model = eg.LegModel()
    q, dq = np.radians([-80.0, 20.0, 10.0]), np.radians([30.0, -10.0, 5.0])  # rad, rad/s
    M, C, G = model.mass_matrix(q), model.coriolis_matrix(q, dq), model.gravity(q)
    print("M symmetric:", np.allclose(M, M.T), "eigenvalues", np.linalg.eigvalsh(M))
    print("C dq (Nm)", C @ dq, "G (Nm)", G)


if __name__ == "__main__":
    main()
