"""The wearer's range of motion: end stops at the joint limits, their metrics and their failure.

    python examples/joint_limits.py            # 4 s episodes of smc_irc: 4.6 s
    python examples/joint_limits.py --smoke    # 1 s episodes (CI): 4.5 s

Times once compiled, on a 2-core machine shared with other work (load average 4-9), timed with
``time python examples/joint_limits.py ...``. The first run on a fresh install compiles the kernels
first (then cached for every later run; ``$EXO_GYM_KERNEL_DIR`` and ``$NUMBA_CACHE_DIR`` empty):
the ``--smoke`` run then took 40 s.
"""

from __future__ import annotations

import argparse

from exo_gym import Scenario, SimConfig


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--smoke", action="store_true", help="1 s episodes (CI)")
    args = p.parse_args()
    duration = 1.0 if args.smoke else 4.0

    # the defaults: the AAOS normal ranges, which the paper's gait stays inside
    wearer = Scenario(name="wearer", joint_limits=True)
    r = SimConfig("smc_irc", scenario=wearer, duration=duration).run(seed=0)
    print("default limits: time beyond (s)", r.metrics.rom_time_s,
          "peak beyond (deg)", r.metrics.rom_peak_deg)

    # a stiff hip that extends only to -14 deg: the gait (down to -16.4 deg) meets the stop
    stiff = wearer.replace(rom_lower_deg=(-14.0, -10.0, -20.0))
    r = SimConfig("smc_irc", scenario=stiff, duration=duration).run(seed=0)
    print("hip limit -14 deg: time beyond (s)", r.metrics.rom_time_s,
          "peak beyond (deg)", r.metrics.rom_peak_deg, "RMSE (deg)", r.metrics.rmse_deg)

    # beyond the limit by more than the margin: a failed episode with its own reason
    r = SimConfig("smc_irc", scenario=stiff.replace(rom_margin_deg=1.0), duration=duration).run(seed=0)
    print("margin 1 deg: failed", r.metrics.failed,
          f"({r.metrics.fail_reason}) at {r.metrics.fail_time:.3f} s")

    # each wearer's limits drawn within +-3 deg: seeded, and shown in the env's observation
    spread = stiff.replace(rom_spread_deg=3.0)
    for seed in (1, 2):
        r = SimConfig("smc_irc", scenario=spread, duration=duration).run(seed=seed)
        print(f"seed {seed}: peak beyond (deg)", r.metrics.rom_peak_deg)


if __name__ == "__main__":
    main()
