"""A scenario of your own: start from a preset, change fields, save it as JSON and run it.

    python examples/custom_scenario.py            # 10 s episode: 3.6 s
    python examples/custom_scenario.py --smoke    # 1 s episode: 3.6 s

Times once compiled, on a 2-core machine shared with other work (load average 4-9), timed with
``time python examples/custom_scenario.py ...``. The first run on a fresh install compiles the kernels
first (then cached for every later run; ``$EXO_GYM_KERNEL_DIR`` and ``$NUMBA_CACHE_DIR`` empty):
the ``--smoke`` run then took 30 s.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

from exo_gym import PRESETS, Scenario, SimConfig, get_scenario


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--smoke", action="store_true", help="a 1 s episode (CI)")
    args = p.parse_args()
    duration = 1.0 if args.smoke else 10.0

    sc = PRESETS["realistic"].replace(name="my-rig", noise_std_deg=0.02, flexible=True, resonance_hz=40.0)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "my-rig.json"
        sc.to_json(path)  # written atomically; torque_limit inf is stored as null
        assert Scenario.from_json(path) == sc
        assert get_scenario(str(path)) == sc  # what --scenario FILE.json and scenario="FILE.json" use
        print(f"wrote and read back {path.name}")

    cfg = SimConfig("smc_irc", scenario=sc, duration=duration)
    r = cfg.run(seed=3)  # the same seed gives the same episode, bit for bit
    again = cfg.run(seed=3)
    print("failed", r.metrics.failed, r.metrics.fail_reason, "RMSE (deg)", r.metrics.rmse_deg)
    print("same seed, same episode:", (r.metrics.rmse_deg == again.metrics.rmse_deg).all())

    for bad in ({"noise_std_deg": -1.0}, {"sensor_noise": 0.1}):
        try:
            sc.replace(**bad)
        except ValueError as exc:  # a bad value or an unknown field is refused, naming it
            print("refused:", exc)


if __name__ == "__main__":
    main()
