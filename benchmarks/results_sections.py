"""The sections of the results pages: per section, the commands it runs and the JSON it keeps.

One :class:`Section` per part of ``docs/results.md`` (and the plug-in points of
``docs/benchmark.md`` and ``docs/sweep.md``); its tables are in :mod:`benchmarks.results_tables`.
A command's ``argv`` is its published size; ``ci`` is appended at ``--size ci`` (argparse keeps an
option's last value, so ``--episodes 4`` after ``--episodes 200`` wins) and shrinks it to seconds
without changing what the tables hold, so the tables keep their shape.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

#: appended at --size ci to every command that simulates: 0.4 s episodes
SHORT = ("--duration", "0.4")


@dataclass(frozen=True)
class Command:
    """One ``exo-gym`` command of a section.

    Attributes
    ----------
    name : str
        Its output folder's name under the section's run folder, and the stem of what it keeps.
    argv : tuple of str
        The ``exo-gym`` arguments at the published size, without ``--out``; ``{work}`` stands for
        the section's run folder (files a ``prepare`` step wrote).
    ci : tuple of str
        Appended at ``--size ci``.
    keep : tuple of (str, str)
        (file in its output folder, name under ``docs/results/<section>/``) pairs.
    prepare : callable or None
        Called with the section's run folder before the command runs (writes its input files).
    module : str
        The module ``python -m`` runs: ``exo_gym.cli`` (the ``exo-gym`` command) unless a
        helper of ``benchmarks/`` writes what a command prints but keeps no JSON of.
    """

    name: str
    argv: tuple[str, ...]
    ci: tuple[str, ...] = SHORT
    keep: tuple[tuple[str, str], ...] = ()
    prepare: Callable[[Path], None] | None = None
    module: str = "exo_gym.cli"

    def argv_for(self, size: str, work: Path) -> list[str]:
        """The arguments to run at ``size``, writing to ``work/<name>``."""
        extra = list(self.ci) if size == "ci" else []
        base = [a.replace("{work}", str(work)) for a in self.argv]
        return [*base, *extra, "--out", str(work / self.name), "--overwrite"]

    def shown(self, size: str, work: str = "runs/results/SECTION") -> str:
        """The command as a user types it (``--out`` left out: the script chooses it)."""
        extra = list(self.ci) if size == "ci" else []
        prog = "exo-gym" if self.module == "exo_gym.cli" else f"python -m {self.module}"
        return " ".join([prog, *[a.replace("{work}", work) for a in self.argv], *extra])


@dataclass(frozen=True)
class Section:
    """A part of a results page: its commands, and whether this script re-runs them.

    ``regenerated=False`` marks a section whose commands do not fit a session (PPO runs of millions
    of steps, hours of sweeps); its commands are listed (``--list``) and its page says that its
    numbers were not regenerated at the current code. ``manual`` lists commands the page names
    that this script does not run (for the same reason) beside ones it does.
    """

    name: str
    title: str
    commands: tuple[Command, ...] = ()
    regenerated: bool = True
    manual: tuple[Command, ...] = field(default_factory=tuple)


def _stress_variants(work: Path) -> None:
    """The stress preset at two other transmission resonances, as scenario files."""
    from exo_gym import PRESETS

    work.mkdir(parents=True, exist_ok=True)
    PRESETS["stress"].replace(name="stress-20hz", resonance_hz=20.0).to_json(work / "stress-20hz.json")
    PRESETS["stress"].replace(name="stress-9.5hz", resonance_hz=9.55).to_json(work / "stress-9.5hz.json")


def _compare(name: str, *args: str, figures: tuple[str, ...] = ()) -> Command:
    keep = (("comparison.json", f"{name}.json"), *((f, f) for f in figures))
    return Command(name, ("compare", *args), ci=SHORT, keep=keep)


_ROB_CI = (*SHORT, "--episodes", "3")
_STRESS = ("robustness", "--controller", "all", "--episodes", "50", "--seed", "0", "--save-episodes")
_TUNE_CI = (*SHORT, "--budget", "24", "--seeds", "2", "--held-out-seeds", "2")
_TUNE_NOMINAL_CI = (*SHORT, "--budget", "24")
_PARETO_CI = (*SHORT, "--budget", "12")
_REALISTIC_TUNE = ("tune", "--scenario", "realistic", "--seeds", "4")

SECTIONS: tuple[Section, ...] = (
    Section(
        "compare",
        "The paper's comparison",
        (
            _compare(
                "comparison",
                "--reference",
                "both",
                "--duration",
                "10",
                "--dt",
                "0.002",
                "--substeps",
                "4",
                "--gait-period",
                "2",
                "--irc-method",
                "zoh",
                figures=("fourier-tracking.png",),
            ),
            Command(
                "sensitivity",
                ("--reference", "fourier"),
                keep=(("sensitivity.json", "sensitivity.json"),),
                module="benchmarks.results_sensitivity",
            ),
            _compare("comparison-euler", "--reference", "fourier", "--irc-method", "euler", "--no-figures"),
        ),
    ),
    Section(
        "gait",
        "On measured gait",
        (
            _compare("fourier-1.1396s", "--reference", "fourier", "--gait-period", "1.1396", "--no-figures"),
            _compare("winter", "--reference", "winter", figures=("winter-tracking.png",)),
            _compare("schwartz", "--reference", "schwartz:*", "--gait-period", "1.1396", "--no-figures"),
            _compare(
                "opensim-subject01", "--reference", "opensim-subject01", "--duration", "2.5", "--no-figures"
            ),
        ),
    ),
    Section(
        "robustness",
        "Robustness",
        (
            Command(
                "realistic",
                ("robustness", "--controller", "all", "--scenario", "realistic", "--episodes", "200"),
                ci=_ROB_CI,
                keep=(("results.json", "realistic.json"),),
            ),
            Command(
                "stress",
                (*_STRESS, "--scenario", "stress"),
                ci=_ROB_CI,
                keep=(("results.json", "stress.json"),),
            ),
            Command(
                "stress-20hz",
                (*_STRESS, "--scenario", "{work}/stress-20hz.json"),
                ci=_ROB_CI,
                keep=(("results.json", "stress-20hz.json"),),
                prepare=_stress_variants,
            ),
            Command(
                "stress-9.5hz",
                (*_STRESS, "--scenario", "{work}/stress-9.5hz.json"),
                ci=_ROB_CI,
                keep=(("results.json", "stress-9.5hz.json"),),
                prepare=_stress_variants,
            ),
        ),
    ),
    Section(
        "tuning",
        "Tuning",
        (
            Command(
                "wn_zeta",
                ("tune", "--controller", "smc_irc", "--params", "wn,zeta"),
                ci=_TUNE_NOMINAL_CI,
                keep=(("result.json", "wn_zeta.json"),),
            ),
            Command(
                "wn_zeta-grid",
                ("tune", "--controller", "smc_irc", "--params", "wn,zeta", "--method", "grid"),
                ci=SHORT,
                keep=(("result.json", "wn_zeta-grid.json"),),
            ),
            Command(
                "pareto-wn_zeta",
                ("pareto", "--controller", "smc_irc", "--params", "wn,zeta"),
                ci=_PARETO_CI,
                keep=(("pareto.json", "pareto-wn_zeta.json"),),
            ),
            Command(
                "pareto-all",
                ("pareto", "--controller", "all"),
                ci=_PARETO_CI,
                keep=(("pareto.json", "pareto-all.json"),),
            ),
            Command(
                "realistic-smc",
                (*_REALISTIC_TUNE, "--controller", "smc", "--rmse-max", "1.5"),
                ci=_TUNE_CI,
                keep=(("result.json", "realistic-smc.json"),),
            ),
            Command(
                "realistic-stsmc",
                (*_REALISTIC_TUNE, "--controller", "stsmc", "--rmse-max", "2.5"),
                ci=_TUNE_CI,
                keep=(("result.json", "realistic-stsmc.json"),),
            ),
            Command(
                "realistic-smc_irc",
                (
                    *_REALISTIC_TUNE,
                    "--controller",
                    "smc_irc",
                    "--params",
                    "lam,K,phi,wn,zeta",
                    "--rmse-max",
                    "1.5",
                ),
                ci=_TUNE_CI,
                keep=(("result.json", "realistic-smc_irc.json"),),
            ),
            Command(
                "realistic-all",
                (
                    "tune",
                    "--controller",
                    "smc_irc",
                    "--params",
                    "all",
                    "--scenario",
                    "realistic",
                    "--rmse-max",
                    "1.5",
                ),
                ci=_TUNE_CI,
                keep=(("result.json", "realistic-all.json"),),
            ),
        ),
    ),
    Section(
        "ppo",
        "PPO gain tuners: the fixed-gain baselines",
        (
            Command(
                "tune-j-nominal",
                (
                    "tune",
                    "--controller",
                    "smc_irc",
                    "--params",
                    "wn,zeta",
                    "--objective",
                    "j",
                    "--rmse-max",
                    "none",
                    "--scenario",
                    "nominal",
                    "--method",
                    "de",
                    "--seed",
                    "0",
                ),
                ci=_TUNE_NOMINAL_CI,
                keep=(("result.json", "tune-j-nominal.json"),),
            ),
            Command(
                "tune-j-realistic",
                (
                    "tune",
                    "--controller",
                    "smc_irc",
                    "--params",
                    "lam,K,phi,wn,zeta",
                    "--objective",
                    "j",
                    "--weights",
                    "1,0.02,0",
                    "--rmse-max",
                    "none",
                    "--scenario",
                    "realistic",
                    "--seeds",
                    "16",
                    "--method",
                    "de",
                    "--seed",
                    "0",
                    "--budget",
                    "12000",
                ),
                ci=_TUNE_CI,
                keep=(("result.json", "tune-j-realistic.json"),),
            ),
        ),
        manual=(
            Command(
                "train-episodic",
                (
                    "train",
                    "--mode",
                    "episodic",
                    "--controller",
                    "smc_irc",
                    "--scenario",
                    "nominal",
                    "--timesteps",
                    "100000",
                    "--seed",
                    "0",
                    "--time-limit",
                    "15",
                ),
            ),
            Command(
                "train-schedule",
                (
                    "train",
                    "--mode",
                    "schedule",
                    "--controller",
                    "smc_irc",
                    "--scenario",
                    "realistic",
                    "--timesteps",
                    "10000000",
                    "--seed",
                    "0",
                    "--time-limit",
                    "30",
                ),
            ),
            Command(
                "evaluate",
                (
                    "evaluate",
                    "--model",
                    "runs/<train run>",
                    "--episodes",
                    "100",
                    "--seed",
                    "0",
                    "--baseline",
                    "table3,tuned:docs/results/ppo/tune-j-realistic.json",
                ),
            ),
        ),
    ),
    # The other pages' sections: their commands take an hour or more at full size (the benchmark
    # page's owner writes docs/results/benchmark/<scenario>.json; the sweep's trials are PPO runs).
    Section(
        "benchmark",
        "Which chattering reduction? (docs/benchmark.md)",
        (),
        regenerated=False,
        manual=(Command("realistic", ("benchmark", "--scenario", "realistic")),),
    ),
    Section(
        "sweep",
        "PPO sweeps (docs/sweep.md)",
        (),
        regenerated=False,
        manual=(
            Command(
                "schedule-realistic",
                (
                    "sweep",
                    "--config",
                    "agents/configs/sweep_schedule_realistic.yaml",
                    "--time-budget-s",
                    "1900",
                ),
            ),
        ),
    ),
)
