"""The config of ``exo-gym sweep``: a YAML file read with ``yaml.safe_load`` and checked field
by field before any folder or Ray exists (one line naming the field, exit 2).  Every field is
documented in docs/sweep.md; :func:`load_sweep_config` returns the resolved config (paths
absolute) that the sweep stores as ``sweep_config.json`` and ``--resume`` reads back.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

from exo_gym.io import first_line, loads_yaml

from .run_config import MODES, load_config

__all__ = ["load_sweep_config", "resolve_sweep", "total_trials", "DISTRIBUTIONS", "SCHEDULERS",
           "PBT_MUTABLE", "METRIC", "TIME_ATTR"]

#: the metric every trial reports: mean J on the training callback's held-out seeds
METRIC = "eval_J"
TIME_ATTR = "timesteps"
#: search-space distributions: name -> what it takes
DISTRIBUTIONS = {"uniform": "[low, high]", "loguniform": "[low, high] (low > 0)",
                 "randint": "[low, high] (integers, both included)", "choice": "a list of values",
                 "grid": "a list of values (every one is run, times num_samples)"}
SCHEDULERS = ("asha", "pbt", "fifo")
#: the hyperparameters a resumed run takes from its config.json (agents.files.load_model): the
#: only ones population-based training can change in a running trial
PBT_MUTABLE = ("learning_rate", "clip_range")
#: train arguments a search key may not set: the trial's length is the sweep's ``train.timesteps``
_FORBIDDEN_SEARCH = {"n_timesteps": "train.timesteps", "timesteps": "train.timesteps"}

_TOP = {"name", "train", "search", "scheduler", "num_samples", "max_concurrent", "resources", "seed",
        "time_budget_s", "max_failures", "evaluation"}
_TRAIN = {"mode", "controller", "scenario", "timesteps", "n_envs", "seed", "config", "set", "time_limit_min"}
_SCHED = {"asha": {"type", "grace_period", "reduction_factor"},
          "pbt": {"type", "perturbation_interval", "quantile_fraction", "resample_probability", "mutate"},
          "fifo": {"type"}}
_EVAL = {"top_k", "episodes", "seed", "scenario", "tuned", "target", "retrain_seeds"}
_RESOURCES = {"cpu"}
#: env arguments that may name files: made absolute, so a trial finds them from its own folder
_FILE_KEYS = ("env_kwargs.gains", "env_kwargs.scenario", "env_kwargs.reference")
SWEEP_FILES = ("sweep.yaml", "sweep_config.json", "sweep.json", "leaderboard.md", "leaderboard.csv",
                "timing.json")


# --- the config ---------------------------------------------------------------------

def _fail(src: str, field: str, msg: str):
    raise ValueError(f"{src}: {field}: {msg}")


def _mapping(v, src: str, field: str, allowed: set | None = None) -> dict:
    if v is None:
        return {}
    if not isinstance(v, dict):
        _fail(src, field, f"must be a mapping, got {v!r}")
    if allowed is not None:
        for k in v:
            if k not in allowed:
                _fail(src, f"{field}.{k}" if field else str(k),
                      f"unknown field (valid: {', '.join(sorted(allowed))})")
    return v


def _int(v, src: str, field: str, low: int = 1, high: int | None = None) -> int:
    if isinstance(v, bool) or not isinstance(v, int):
        _fail(src, field, f"must be an integer, got {v!r}")
    if v < low or (high is not None and v > high):
        _fail(src, field, f"must be {'>=' + str(low) if high is None else f'in [{low}, {high}]'}, got {v}")
    return int(v)


def _num(v, src: str, field: str, low: float | None = None, high: float | None = None,
         low_open: bool = False, high_open: bool = False) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        _fail(src, field, f"must be a finite number, got {v!r}")
    if low is not None and (v < low or (low_open and v == low)):
        _fail(src, field, f"must be {'>' if low_open else '>='} {low:g}, got {v!r}")
    if high is not None and (v > high or (high_open and v == high)):
        _fail(src, field, f"must be {'<' if high_open else '<='} {high:g}, got {v!r}")
    return float(v)


def _str(v, src: str, field: str) -> str:
    if not isinstance(v, str) or not v.strip():
        _fail(src, field, f"must be a non-empty string, got {v!r}")
    return v


def _abs_file(v: str) -> str:
    """A path that names an existing file, made absolute (relative to the command's folder, as
    ``train`` reads it); anything else (a preset name) as it is."""
    p = Path(v)
    return str(p.resolve()) if p.is_file() else v


def _distribution(v, src: str, field: str) -> tuple[str, object]:
    """``{loguniform: [1e-4, 1e-3]}`` -> ("loguniform", [1e-4, 1e-3]), checked."""
    if not isinstance(v, dict) or len(v) != 1:
        _fail(src, field, "must be one distribution, e.g. {loguniform: [1e-4, 1e-3]} or {choice: [a, b]} "
                          f"(valid: {', '.join(DISTRIBUTIONS)}), got {v!r}")
    (kind, args), = v.items()
    if kind not in DISTRIBUTIONS:
        _fail(src, field, f"unknown distribution {kind!r} (valid: {', '.join(DISTRIBUTIONS)})")
    where = f"{field}.{kind}"
    if kind in ("choice", "grid"):
        if not isinstance(args, list) or not args:
            _fail(src, where, f"must be a non-empty list of values, got {args!r}")
        return kind, list(args)
    if not isinstance(args, list) or len(args) != 2:
        _fail(src, where, f"must be {DISTRIBUTIONS[kind]}, got {args!r}")
    if kind == "randint":
        lo, hi = (_int(a, src, where, low=-(2**62)) for a in args)
    else:
        lo, hi = (_num(a, src, where, low=0.0, low_open=True) if kind == "loguniform"
                  else _num(a, src, where) for a in args)
    if not lo < hi:
        _fail(src, where, f"needs low < high, got {args!r}")
    return kind, [lo, hi]


def _set_item(key: str, value) -> str:
    """A ``train --set`` item; JSON is YAML, so ``apply_overrides`` reads the value back unchanged."""
    return f"{key}={json.dumps(value)}"


def _grid_size(search: dict) -> int:
    n = 1
    for kind, args in search.values():
        if kind == "grid":
            n *= len(args)
    return n


def load_sweep_config(path, time_budget_s: float | None = None) -> dict:
    """The sweep config of YAML file ``path``, resolved and checked in full (every trial's train
    configuration included, by :func:`agents.train.resolve`) before anything runs.

    Returns a JSON-able dict (what ``sweep_config.json`` holds).  Raises a one-line
    ValueError naming the field."""
    import yaml

    path = Path(path)
    src = str(path)
    if not path.is_file():
        raise ValueError(f"--config: {path} " + ("does not exist" if not path.exists() else "is not a file"))
    try:
        data = loads_yaml(path.read_text(), src, "a sweep config")
    except (yaml.YAMLError, UnicodeDecodeError) as exc:
        raise ValueError(f"{src}: not valid YAML: {str(exc).splitlines()[0]}") from None
    data = _mapping(data, src, "", _TOP) if data is not None else {}
    if not data:
        raise ValueError(f"{src}: empty sweep config (it needs at least train.timesteps)")
    return resolve_sweep(data, src, path.stem, time_budget_s)


def _plain_key(k, src: str, field: str) -> None:
    if not isinstance(k, str) or not k or any(not p for p in k.split(".")):
        _fail(src, field, f"bad key {k!r}")


def _train_section(data: dict, src: str) -> dict:
    """``train``: the base run of every trial (paths absolute), its ``set`` items checked as keys."""
    from exo_gym.control.registry import CONTROLLERS
    from exo_gym.sim import limits

    tr = _mapping(data.get("train"), src, "train", _TRAIN)
    mode = tr.get("mode", "schedule")
    if mode not in MODES:
        _fail(src, "train.mode", f"must be one of {', '.join(MODES)}, got {mode!r}")
    controller = tr.get("controller", "smc_irc")
    if controller not in CONTROLLERS:
        _fail(src, "train.controller", f"must be one of {', '.join(CONTROLLERS)}, got {controller!r}")
    scenario = tr.get("scenario")
    if scenario is not None:
        scenario = _abs_file(_str(scenario, src, "train.scenario"))
    if "timesteps" not in tr:
        _fail(src, "train.timesteps", "required: the env steps of a trial (the schedulers' max_t)")
    timesteps = _int(tr["timesteps"], src, "train.timesteps")
    n_envs = _int(tr["n_envs"], src, "train.n_envs") if tr.get("n_envs") is not None else None
    seed = limits.check_seed(tr.get("seed", 0), f"{src}: train.seed")
    config = tr.get("config")
    if config is not None:
        config = Path(_str(config, src, "train.config"))
        if not config.is_file():
            _fail(src, "train.config", f"{config} is not a file")
        config = str(config.resolve())
    time_limit = _num(tr.get("time_limit_min", 0), src, "train.time_limit_min", 0.0)
    base_set = {}
    for k, v in _mapping(tr.get("set"), src, "train.set").items():
        _plain_key(k, src, "train.set")
        if k in _FORBIDDEN_SEARCH:
            _fail(src, f"train.set.{k}", f"give the trial's length as {_FORBIDDEN_SEARCH[k]}")
        if k == "env_kwargs.gains" and isinstance(v, str) and v.endswith(".json") and not Path(v).exists():
            # the baseline is another command's result: say which, not only that it is missing
            _fail(src, f"train.set.{k}", f"the baseline gains {v} do not exist yet: make them first with "
                  f"the exo-gym tune command in this config's comments (its --out {Path(v).parent})")
        base_set[k] = _abs_file(v) if k in _FILE_KEYS and isinstance(v, str) else v
    return {"mode": mode, "controller": controller, "scenario": scenario, "timesteps": timesteps,
            "n_envs": n_envs, "seed": seed, "config": config, "set": base_set, "time_limit_min": time_limit}


def _search_key(k, kind: str, args: list, src: str) -> list:
    """The values of search key ``k`` checked as what it searches (seeds, files)."""
    from exo_gym.sim import limits

    field = f"search.{k}"
    if k == "seed":
        if kind in ("uniform", "loguniform"):
            _fail(src, field, f"seeds are integers: use grid, choice or randint, not {kind}")
        for s in args:
            limits.check_seed(s, f"{src}: {field}")
    elif k in _FILE_KEYS:
        args = [_abs_file(a) if isinstance(a, str) else a for a in args]
    return args


def _search_section(data: dict, src: str, train: dict) -> dict:
    """``search``: ``{key: (distribution, arguments)}``, each key given in one place only."""
    search = {}
    for k, v in _mapping(data.get("search"), src, "search").items():
        field = f"search.{k}"
        _plain_key(k, src, "search")
        if k in _FORBIDDEN_SEARCH:
            _fail(src, field, f"not searchable: the trial's length is {_FORBIDDEN_SEARCH[k]}")
        if k in train["set"]:
            _fail(src, field, f"also set in train.set.{k}: give it in one place")
        if k == "n_envs" and train["n_envs"] is not None:
            _fail(src, field, "also given as train.n_envs: give it in one place")
        kind, args = _distribution(v, src, field)
        search[k] = (kind, _search_key(k, kind, args, src))
    return search


def _check_trial_count(num_samples: int, search: dict, src: str) -> None:
    """The sweep's trials, num_samples x the grids' sizes, within ``limits.trials`` (before any
    trial's configuration is built)."""
    from exo_gym.sim import limits

    grids = [f"search.{k}" for k, (kind, _args) in search.items() if kind == "grid"]
    limits.check(num_samples * _grid_size(search), "trials",
                 f"{src}: the sweep's trials (num_samples x {' x '.join(grids) or 'no grid'})")


def _check_evaluation_size(env_kwargs: dict, evaluation: dict, src: str) -> None:
    """The held-out evaluation of the ``top_k`` best trials (policy, Table 3 and the tuned gains on
    ``evaluation.episodes`` seeds each) within the limits, and its scenario usable: refused before
    any trial runs, not after all of them."""
    from exo_gym.sim.limits import LimitError, check

    from .episodes import open_env, sim_config

    if evaluation["top_k"] == 0:
        return
    episodes = evaluation["episodes"]
    check(episodes, "episodes", f"{src}: evaluation.episodes")
    controllers = 2 + (evaluation["tuned"] is not None)
    # the top_k on the selection pool, then the winner and each re-trained run on the test pool
    runs = evaluation["top_k"] + 1 + evaluation["retrain_seeds"]
    kw = dict(env_kwargs)
    if evaluation["scenario"] is not None:
        kw["scenario"] = evaluation["scenario"]
    try:
        env = open_env(kw)
    except (ValueError, TypeError) as exc:
        if isinstance(exc, LimitError) or evaluation["scenario"] is None:
            raise
        _fail(src, "evaluation.scenario", first_line(exc))
    try:
        sim_config(env).check_size(runs * episodes * controllers,
                                   what=f"{src}: the evaluation ((top_k {evaluation['top_k']} + 1 + "
                                        f"retrain_seeds {evaluation['retrain_seeds']}) x "
                                        f"evaluation.episodes {episodes} x {controllers} controllers)")
    finally:
        env.close()


def _check_trials(train: dict, search: dict, src: str) -> dict:
    """Every trial's train configuration, with train's own checks: each candidate value's config,
    and the whole run (env, size of the work) of the first candidates, of the largest and of every
    env argument's value.  Returns the first candidates' resolved configuration."""
    from .run_folder import resolve

    mode, config = train["mode"], train["config"]

    def overrides_with(extra: dict) -> list[str]:
        items = {**train["threads"], **train["set"], **extra}
        return [_set_item(k, v) for k, v in items.items() if k != "seed"]

    def train_error(field: str, exc: Exception) -> ValueError:
        msg = first_line(exc)
        for prefix in ("--set ", f"{config}: " if config else "\0"):
            msg = msg.replace(prefix, "", 1)
        return ValueError(f"{src}: {field}: {msg}")

    candidates = [("train", {})] + [(f"search.{k} value {value!r}", {k: value})
                                    for k, (_kind, args) in search.items() if k != "seed" for value in args]
    for field, extra in candidates:     # the ends of a range, or every choice
        try:
            load_config(mode, config, overrides_with(extra))
        except ValueError as exc:
            raise train_error(field, exc) from None
    confs = []
    for point in _trial_points(search):
        try:
            confs.append(resolve(mode, train["controller"], train["scenario"], train["timesteps"],
                                 train["n_envs"], point.get("seed", train["seed"]), config,
                                 overrides_with(point)))
        except ValueError as exc:
            raise train_error("train", exc) from None
    return confs[0]


def _trial_points(search: dict) -> list[dict]:
    """The search points whose whole run is checked: the first candidates, the largest, and the
    first with each other value of an env argument (whose env is built)."""
    first = {k: args[0] for k, (kind, args) in search.items()}
    largest = {k: max(args) if all(isinstance(a, (int, float)) and not isinstance(a, bool) for a in args)
               else args[0] for k, (kind, args) in search.items()}
    points = [first] if largest == first else [first, largest]
    for k, (_kind, args) in search.items():     # env arguments: build the env of every value
        if k.startswith("env_kwargs."):
            points += [{**first, k: a} for a in args if a != first[k]]
    return points


def _pbt_mutations(sch: dict, src: str, search: dict) -> list[str]:
    """PBT's ``mutate``: searched keys (not grids) that a running trial can change."""
    mutable = [k for k in PBT_MUTABLE if k in search and search[k][0] != "grid"]
    mutate = sch.get("mutate", mutable)
    if not isinstance(mutate, list) or not all(isinstance(m, str) for m in mutate):
        _fail(src, "scheduler.mutate", f"must be a list of search keys, got {mutate!r}")
    for m in mutate:
        if m not in PBT_MUTABLE:
            _fail(src, "scheduler.mutate", f"{m!r} cannot change in a running trial (PBT can mutate "
                                           f"{', '.join(PBT_MUTABLE)})")
        if m not in search or search[m][0] == "grid":
            _fail(src, "scheduler.mutate", f"{m!r} needs a search distribution other than grid")
    if not mutate:
        _fail(src, "scheduler", f"pbt needs a searched {' or '.join(PBT_MUTABLE)} (not a grid) to mutate")
    return list(mutate)


def _scheduler_section(data: dict, src: str, timesteps: int, search: dict) -> dict:
    """``scheduler``: ASHA, PBT or FIFO, with their settings."""
    sch = _mapping(data.get("scheduler"), src, "scheduler")
    stype = sch.get("type", "asha")
    if stype not in SCHEDULERS:
        _fail(src, "scheduler.type", f"unknown scheduler {stype!r} (valid: {', '.join(SCHEDULERS)})")
    _mapping(sch, src, "scheduler", _SCHED[stype])
    scheduler = {"type": stype}
    if stype == "asha":
        scheduler["max_t"] = timesteps
        scheduler["grace_period"] = _int(sch.get("grace_period", max(1, timesteps // 9)), src,
                                         "scheduler.grace_period", 1, timesteps)
        scheduler["reduction_factor"] = _num(sch.get("reduction_factor", 3), src,
                                             "scheduler.reduction_factor", 1.0, low_open=True)
    elif stype == "pbt":
        scheduler["perturbation_interval"] = _int(sch.get("perturbation_interval", max(1, timesteps // 8)),
                                                  src, "scheduler.perturbation_interval", 1, timesteps)
        scheduler["quantile_fraction"] = _num(sch.get("quantile_fraction", 0.25), src,
                                              "scheduler.quantile_fraction", 0.0, 0.5, low_open=True)
        scheduler["resample_probability"] = _num(sch.get("resample_probability", 0.25), src,
                                                 "scheduler.resample_probability", 0.0, 1.0)
        scheduler["mutate"] = _pbt_mutations(sch, src, search)
    return scheduler


def _tuned_file(tuned, src: str, controller: str) -> str | None:
    """``evaluation.tuned``: a tuning result of the controller, as an absolute path."""
    if tuned is None:
        return None
    tp = Path(_str(tuned, src, "evaluation.tuned"))
    if not tp.is_file():
        _fail(src, "evaluation.tuned", f"tuning result {tp} is not a file")
    from exo_gym.control.registry import load_gains_file

    try:
        load_gains_file(tp, controller)
    except (ValueError, KeyError, TypeError, OSError) as exc:
        _fail(src, "evaluation.tuned", first_line(exc))
    return str(tp.resolve())


def _evaluation_section(data: dict, src: str, controller: str) -> dict:
    """``evaluation``: the top-k pick on the selection pool, the re-training of the pick on fresh
    seeds and the final report on the test pool (``seed`` names a block of both pools)."""
    from .episodes import SELECT_BLOCKS

    ev = _mapping(data.get("evaluation"), src, "evaluation", _EVAL)
    tuned = _tuned_file(ev.get("tuned"), src, controller)
    ev_scen = ev.get("scenario")
    if ev_scen is not None:
        ev_scen = _abs_file(_str(ev_scen, src, "evaluation.scenario"))
    return {"top_k": _int(ev.get("top_k", 3), src, "evaluation.top_k", 0),
            "episodes": _int(ev.get("episodes", 100), src, "evaluation.episodes", 1),
            "seed": _int(ev.get("seed", 0), src, "evaluation.seed", 0, SELECT_BLOCKS - 1),
            "retrain_seeds": _int(ev.get("retrain_seeds", 5), src, "evaluation.retrain_seeds", 0, 100),
            "scenario": ev_scen, "tuned": tuned,
            "target": _num(ev.get("target", 0.10), src, "evaluation.target", high=1.0)}


def _time_budget(data: dict, src: str, time_budget_s: float | None) -> float | None:
    """``time_budget_s``, or ``--time-budget-s`` if given."""
    budget = data.get("time_budget_s") if time_budget_s is None else time_budget_s
    if budget is None:
        return None
    return _num(budget, src if time_budget_s is None else "--time-budget-s", "time_budget_s", 0.0,
                low_open=True)


def resolve_sweep(data: dict, src: str, default_name: str, time_budget_s: float | None = None) -> dict:
    """Check and resolve a sweep config given as a mapping (see :func:`load_sweep_config`)."""
    name = _str(data.get("name", default_name), src, "name")
    if any(c in name for c in "/\\") or name in (".", ".."):
        _fail(src, "name", f"must be a plain folder name, got {name!r}")
    train = _train_section(data, src)
    res = _mapping(data.get("resources"), src, "resources", _RESOURCES)
    cpus = _int(res.get("cpu", 1), src, "resources.cpu", 1, 256)
    # a trial's threads match its CPUs unless the config says otherwise
    train["threads"] = {"torch_threads": 1, "numba_threads": cpus}
    search = _search_section(data, src, train)
    num_samples = _int(data.get("num_samples", 1), src, "num_samples", 1, 100_000)
    _check_trial_count(num_samples, search, src)
    first = _check_trials(train, search, src)
    scheduler = _scheduler_section(data, src, train["timesteps"], search)
    evaluation = _evaluation_section(data, src, train["controller"])
    _check_evaluation_size(first["env_kwargs"], evaluation, src)
    budget = _time_budget(data, src, time_budget_s)
    mc = data.get("max_concurrent")
    return {"format": "exo-gym sweep config", "version": 1, "name": name,
            "train": {**{k: train[k] for k in ("mode", "controller", "scenario")},
                      "scenario_label": first["scenario"],
                      **{k: train[k] for k in ("timesteps", "n_envs", "seed", "config", "set", "threads",
                                               "time_limit_min")}},
            "search": {k: {kind: args} for k, (kind, args) in search.items()},
            "scheduler": scheduler,
            "num_samples": num_samples,
            "max_concurrent": None if mc is None else _int(mc, src, "max_concurrent", 1),
            "resources": {"cpu": cpus},
            "seed": _int(data.get("seed", 0), src, "seed", 0, 2**32 - 1),
            "time_budget_s": budget,
            "max_failures": _int(data.get("max_failures", 1), src, "max_failures", 0, 100),
            "evaluation": evaluation}


def _search(spec: dict) -> dict:
    """``{key: (kind, args)}`` of a resolved config."""
    return {k: next(iter(d.items())) for k, d in spec["search"].items()}


def total_trials(spec: dict) -> int:
    return spec["num_samples"] * _grid_size(_search(spec))
