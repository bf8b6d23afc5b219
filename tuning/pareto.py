"""CI-RMSE Pareto fronts by the epsilon-constraint method.

For each controller and each ``eps`` of a sweep: minimise the total chattering index subject to
``RMSE_j <= eps`` for every joint (i.e. ``max_j RMSE_j <= eps``) and no failure, over every gain
of the controller (one value shared by the three joints, keeping Table 3's joint ratios, unless
``per_joint``), with :func:`tuning.solvers.solve_de`.  The sweep runs from the loosest bound to
the tightest, each point warm-started from the previous one, and adds one point at the
controller's own Table 3 RMSE: the least chattering at Table 3's tracking.

Finished points are checkpointed (:func:`run_sweep` ``checkpoint=``), so an interrupted sweep
resumes where it stopped with the same result.

Every controller's problem is built, and the sweep's total episodes checked against
:mod:`exo_gym.sim.limits`, before any seed is drawn or any episode run (:func:`sweep_problems`).
"""

from __future__ import annotations

import csv
import io
import json
import math
from pathlib import Path

import numpy as np

from exo_gym.control.registry import CONTROLLERS, colour, get_controller, label
from exo_gym.io import atomic_savefig, atomic_write_json, atomic_write_text, read_json
from exo_gym.physics.model import JOINTS
from exo_gym.sim import limits
from exo_gym.sim.stats import episode_seeds

from .problem import TuningProblem
from .solvers import DE_TOL, FD_STEP, POLISH_SHARE, budget_for, check_budget, min_candidates, solve_de

__all__ = ["DEFAULT_EPS", "run_sweep", "check_resume", "OUTPUTS", "sweep_problems", "sweep_levels",
           "non_dominated", "front_csv", "plot_fronts"]

DEFAULT_EPS = (0.001, 0.003, 0.01, 0.03, 0.1, 0.3, 1.0)

#: the files a sweep writes in its folder (``exo-gym pareto``): what ``--overwrite`` removes first
OUTPUTS = ("checkpoint.json", "pareto.json", "front.csv", "front.png", "timing.json")


def _point(problem: TuningProblem, u, eps, kind: str, evaluations: int, feasible: bool) -> dict:
    ev = problem.evaluate(u)
    garr = problem.space.to_array(u)
    return {"eps_deg": eps, "kind": kind, "feasible": bool(feasible),
            "ci_total": float(ev.ci_mean[0].sum()), "objective": float(ev.objective[0]),
            "rmse_deg": ev.rmse_mean[0].tolist(), "rmse_max_deg": float(ev.rmse[0].max()),
            "energy_total": float(ev.en_mean[0].sum()), "failure_rate": float(ev.fail_rate[0]),
            "gains": problem.space.to_gains(u).to_dict(), "gains_array": garr.tolist(),
            "u": np.asarray(u).tolist(), "evaluations": int(evaluations)}


def _verified(problem: TuningProblem, points: list[dict]) -> list[dict]:
    """Checkpointed points, kept only if re-simulating them (one batch) gives the same numbers.

    Guards against resuming with points computed by a different version of the model or kernel.
    """
    if not points:
        return []
    # a hand-edited or truncated checkpoint is discarded like a stale one
    keys = ("eps_deg", "kind", "feasible", "u", "evaluations", "gains", "gains_array", "ci_total", "rmse_deg")
    if not all(isinstance(p, dict) and all(k in p for k in keys) for p in points):
        return []
    try:
        garr = np.array([p["gains_array"] for p in points], dtype=float)
    except (TypeError, ValueError):
        return []
    if garr.shape != (len(points), *problem.table3_array.shape):
        return []
    ev = problem.evaluate_arrays(garr)   # no cache: no side effects
    same = all(p["ci_total"] == float(ev.ci_mean[i].sum()) and p["rmse_deg"] == ev.rmse_mean[i].tolist()
               for i, p in enumerate(points))
    return list(points) if same else []


def sweep_levels(eps) -> list[float]:
    """The sweep's eps values (deg), loosest first; refuses an empty list or a value <= 0."""
    try:
        levels = sorted({float(e) for e in eps}, reverse=True)
    except (TypeError, ValueError):
        raise ValueError(f"eps must be numbers (deg), got {eps!r}") from None
    if not levels or any(not (math.isfinite(e) and e > 0) for e in levels):
        raise ValueError(f"eps must be finite and > 0 (deg), got {levels}")
    return levels


def sweep_problems(controllers, eps=DEFAULT_EPS, *, scenario="nominal", budget=None, seed: int = 0,
                   n_seeds: int | None = None, n_held_out: int = 16, aggregate: str = "mean", params=None,
                   per_joint: bool = False, **sim) -> tuple[dict, dict]:
    """Every controller's :class:`TuningProblem` and budget per point, checked before any work.

    Each problem reserves ``points x (budget + seeds)`` episodes (one DE per point, and the
    re-simulation of a checkpointed point); the sum over the controllers is checked against the
    limits.  No seed is drawn before that and no episode is run.

    Returns
    -------
    problems : dict
        ``{controller: TuningProblem}`` (with ``rmse_max=None``).
    budgets : dict
        ``{controller: episodes per point}``.
    """
    levels = len(sweep_levels(eps)) + 1          # and the point at Table 3's own RMSE
    for c in controllers:
        if c not in CONTROLLERS:
            raise ValueError(f"controller must be one of {list(CONTROLLERS)} or 'all', got {c!r}")
    problems, budgets = {}, {}
    for ctrl in controllers:
        free = params if params is not None else ",".join(get_controller(ctrl).gain_names)
        given = budget.get(ctrl) if isinstance(budget, dict) else budget

        def reserve(dim: int, n: int, ctrl=ctrl, given=given) -> int:
            b = budget_for(dim, n) if given is None else given
            budgets[ctrl] = check_budget(b, n, min_candidates(dim, "de"), name=f"budget ({ctrl}, per point)")
            return levels * (budgets[ctrl] + n)

        problems[ctrl] = TuningProblem(ctrl, free, per_joint=per_joint, scenario=scenario,
                                       n_seeds=n_seeds, n_held_out=n_held_out, seed=seed, aggregate=aggregate,
                                       rmse_max=None, reserve=reserve, **sim)
    first = next(iter(problems.values()))
    limits.check_work(sum(p.planned_episodes for p in problems.values()), first.config.n_steps,
                      first.config.substeps, f"the sweep ({len(problems)} controller(s) x {levels} points)")
    return problems, budgets


def non_dominated(points: list[dict]) -> list[bool]:
    """Flag the feasible points no other feasible point beats in both CI and max RMSE."""
    out = []
    for p in points:
        if not p["feasible"]:
            out.append(False)
            continue
        dom = any(q["feasible"] and q["ci_total"] <= p["ci_total"] and q["rmse_max_deg"] <= p["rmse_max_deg"]
                  and (q["ci_total"] < p["ci_total"] or q["rmse_max_deg"] < p["rmse_max_deg"])
                  for q in points)
        out.append(not dom)
    return out


def _settings(controllers, eps, budgets, *, scenario, seed, n_seeds, aggregate, params, per_joint,
              polish_method, **sim) -> dict:
    """What a checkpoint must match to be resumed: every setting that changes the sweep's points."""
    return {"controllers": list(controllers), "eps_deg": sweep_levels(eps),
            "scenario": str(getattr(scenario, "name", scenario)), "budget_per_point": dict(budgets),
            "seed": seed, "n_seeds": n_seeds, "aggregate": aggregate, "params": params,
            "per_joint": per_joint, "polish": polish_method,
            "sim": {k: (v if isinstance(v, (int, float, str)) else str(v)) for k, v in sim.items()},
            "solver": {"de_tol": DE_TOL, "polish_share": POLISH_SHARE, "fd_step": FD_STEP}}


def check_resume(checkpoint: Path, controllers, eps, budgets, *, polish_method: str = "slsqp",
                 budget=None, n_held_out: int = 16, seed: int = 0, scenario="nominal", n_seeds=None,
                 aggregate: str = "mean", params=None, per_joint: bool = False, **sim) -> None:
    """Refuse ``--resume`` (one line naming it) unless ``checkpoint`` is a pareto checkpoint made
    with these settings (``budgets``: :func:`sweep_problems`'s); nothing is written."""
    checkpoint = Path(checkpoint)
    if not checkpoint.is_file():
        raise ValueError(f"--resume: no checkpoint in {checkpoint.parent} ({checkpoint.name}); "
                         "run without --resume to start the sweep")
    saved = read_json(checkpoint, "--resume: checkpoint")
    if not isinstance(saved, dict) or not isinstance(saved.get("points"), dict) or "settings" not in saved:
        raise ValueError(f"--resume: {checkpoint} is not a pareto checkpoint; start again with --overwrite")
    now = _settings(controllers, eps, budgets, scenario=scenario, seed=seed, n_seeds=n_seeds,
                    aggregate=aggregate, params=params, per_joint=per_joint, polish_method=polish_method,
                    **sim)
    if json.loads(json.dumps(now)) != saved["settings"]:
        old = saved["settings"] if isinstance(saved["settings"], dict) else {}
        key = next((k for k in now if json.loads(json.dumps(now[k])) != old.get(k)), "settings")
        raise ValueError(f"--resume: the checkpoint {checkpoint} was made with other settings ({key} "
                         "differs); resume with the options it was made with, or start again with "
                         "--overwrite")


def run_sweep(controllers, eps=DEFAULT_EPS, *, scenario="nominal", budget: int | None = None, seed: int = 0,
              n_seeds: int | None = None, n_held_out: int = 16, aggregate: str = "mean", params=None,
              per_joint: bool = False,
              polish_method: str = "slsqp", checkpoint: Path | None = None, on_episodes=None,
              on_point=None, **sim) -> dict:
    """Epsilon-constraint sweep for each controller; returns a JSON-ready dict.

    ``params`` are the free gains of every controller (default: all its gains, one value shared
    by the joints unless ``per_joint``).  ``budget`` is per point (episodes): an int, a dict
    ``{controller: int}`` or None (the default of :func:`tuning.solvers.default_budget`).
    ``checkpoint`` (a JSON path) stores every finished point with the settings; a rerun with the
    same settings skips them.
    """
    eps = sweep_levels(eps)
    problems, budgets = sweep_problems(controllers, eps, scenario=scenario, budget=budget, seed=seed,
                                       n_seeds=n_seeds, n_held_out=n_held_out, aggregate=aggregate,
                                       params=params, per_joint=per_joint, **sim)
    settings = _settings(controllers, eps, budgets, scenario=scenario, seed=seed, n_seeds=n_seeds,
                         aggregate=aggregate, params=params, per_joint=per_joint,
                         polish_method=polish_method, **sim)
    done = {}
    if checkpoint is not None and Path(checkpoint).exists():
        try:
            saved = read_json(checkpoint, "checkpoint")
        except ValueError:          # unreadable: start afresh (it is rewritten after the first point)
            saved = None
        if (isinstance(saved, dict) and saved.get("settings") == settings
                and isinstance(saved.get("points"), dict)):
            done = {c: pts for c, pts in saved["points"].items() if isinstance(pts, list)}
    out = {"settings": settings, "controllers": {}, "evaluations": 0, "new_evaluations": 0,
           "resumed_points": 0, "checkpoint_discarded": 0}
    for ci, ctrl in enumerate(controllers):
        problem = problems[ctrl]
        problem.on_episodes = on_episodes
        t3 = problem.evaluate_arrays(problem.table3_array)
        t3_rmse = float(t3.rmse[0].max())
        sweep = sorted(set(eps) | {t3_rmse}, reverse=True)
        points, prev = _verified(problem, done.get(ctrl, [])), None
        out["checkpoint_discarded"] += len(done.get(ctrl, [])) - len(points)
        for k, e in enumerate(sweep):
            kind = "iso_table3" if e == t3_rmse else "sweep"
            hit = next((p for p in points if p["eps_deg"] == e and p["kind"] == kind), None)
            if hit is None:
                problem.rmse_max = e
                child = episode_seeds((seed, ci, k), 1)[0]
                x0 = prev if prev is not None else np.zeros(problem.dim)
                res = solve_de(problem, budgets[ctrl], seed=child, polish_method=polish_method, x0=x0)
                hit = _point(problem, res.u, e, kind, res.evaluations, res.feasible)
                out["new_evaluations"] += res.evaluations
                points.append(hit)
                if checkpoint is not None:
                    done[ctrl] = points
                    atomic_write_json(checkpoint, {"settings": settings, "points": done})
                if on_point is not None:
                    on_point(ctrl, hit)
            else:
                out["resumed_points"] += 1
            prev = np.asarray(hit["u"]) if hit["feasible"] else prev
        points.sort(key=lambda p: -p["eps_deg"])
        for p, nd in zip(points, non_dominated(points), strict=True):
            p["non_dominated"] = nd
        iso = next(p for p in points if p["kind"] == "iso_table3")
        problem.rmse_max = t3_rmse          # the held-out check tests the iso point's own bound
        held = problem.held_out({"tuned": np.asarray(iso["gains_array"]), "table3": problem.table3_array})
        out["controllers"][ctrl] = {
            "free": list(problem.labels),
            "table3": {"ci_total": float(t3.ci_mean[0].sum()), "rmse_deg": t3.rmse_mean[0].tolist(),
                       "rmse_max_deg": t3_rmse, "energy_total": float(t3.en_mean[0].sum()),
                       "failure_rate": float(t3.fail_rate[0])},
            "points": points, "iso_table3": {"eps_deg": t3_rmse, "feasible": iso["feasible"],
                                             "gains": iso["gains"], "held_out": held},
            "problem": problem.describe()}
        out["evaluations"] += sum(p["evaluations"] for p in points)
    return out


def front_csv(result: dict) -> str:
    """One row per point (and per Table 3), gains per joint."""
    buf = io.StringIO()
    gain_names = tuple(dict.fromkeys(n for c in result["controllers"] for n in get_controller(c).gain_names))
    gain_cols = [f"{g}_{j}" for g in gain_names for j in JOINTS]
    cols = ["controller", "kind", "eps_deg", "feasible", "non_dominated", "ci_total", "rmse_max_deg",
            *[f"rmse_{j}_deg" for j in JOINTS], "energy_total", "failure_rate", "evaluations", *gain_cols]
    w = csv.DictWriter(buf, fieldnames=cols, lineterminator="\n")
    w.writeheader()
    for ctrl, d in result["controllers"].items():
        t3 = get_controller(ctrl).table3()
        rows = [({"kind": "table3", "eps_deg": "", "feasible": "", "non_dominated": "", "evaluations": "",
                  **{k: d["table3"][k] for k in ("ci_total", "rmse_max_deg", "energy_total", "failure_rate")},
                  "rmse_deg": d["table3"]["rmse_deg"]}, t3.to_array())]
        rows += [(p, np.asarray(p["gains_array"])) for p in d["points"]]
        for p, garr in rows:
            row = {"controller": ctrl, **{k: p[k] for k in ("kind", "eps_deg", "feasible", "non_dominated",
                                                             "ci_total", "rmse_max_deg", "energy_total",
                                                             "failure_rate", "evaluations")}}
            row.update({f"rmse_{j}_deg": p["rmse_deg"][i] for i, j in enumerate(JOINTS)})
            gains_cls = get_controller(ctrl).gains
            for g in gain_names:
                for i, j in enumerate(JOINTS):
                    row[f"{g}_{j}"] = garr[gains_cls.row(g), i] if g in gains_cls.gain_names() else ""
            w.writerow(row)
    return buf.getvalue()


def plot_fronts(result: dict, path, tuned: list[dict] | None = None, title: str = "") -> None:
    """All controllers' fronts (log-log), their Table 3 points and any tuned points, as a PNG."""
    from exo_gym.analysis.figures import new_figure

    fig, ax = new_figure(figsize=(9.5, 5.2))
    for ctrl, d in result["controllers"].items():
        col = colour(ctrl)
        feas = [p for p in d["points"] if p["feasible"]]
        nd = sorted((p for p in feas if p["non_dominated"]), key=lambda p: p["rmse_max_deg"])
        ax.plot([p["rmse_max_deg"] for p in nd], [p["ci_total"] for p in nd], "-o", color=col, ms=5,
                label=f"{label(ctrl)} front")
        dom = [p for p in feas if not p["non_dominated"]]
        if dom:
            ax.plot([p["rmse_max_deg"] for p in dom], [p["ci_total"] for p in dom], "x", color=col, ms=6)
        t3 = d["table3"]
        ax.plot(t3["rmse_max_deg"], t3["ci_total"], "*", color=col, ms=16, mec="k",
                label=f"{label(ctrl)} Table 3")
        iso = next((p for p in d["points"] if p["kind"] == "iso_table3" and p["feasible"]), None)
        if iso is not None:
            ax.plot(iso["rmse_max_deg"], iso["ci_total"], "o", mfc="none", mec=col, ms=13, mew=1.5)
    for t in tuned or []:
        known = t["controller"] in CONTROLLERS
        col = colour(t["controller"]) if known else "k"
        name = label(t["controller"]) if known else t["controller"]
        ax.plot(t["rmse_max_deg"], t["ci_total"], "D", color=col, mec="k", ms=8,
                label=f"tuned {name}: {t['label']}")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("max over joints of RMSE (deg)")
    ax.set_ylabel("total chattering index (Nm)")
    ax.set_title(title or "CI-RMSE Pareto fronts (epsilon-constraint); rings: least CI at Table 3's RMSE",
                 fontsize=9)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.tight_layout()
    atomic_savefig(fig, path, dpi=130)


def write_outputs(result: dict, out_dir: Path, tuned: list[dict] | None = None, title: str = "") -> dict:
    """front.csv and front.png in ``out_dir``; returns the names of those files and of pareto.json
    (the caller writes it), relative to ``out_dir`` so that the result does not depend on where
    it was written."""
    out_dir = Path(out_dir)
    names = {"csv": "front.csv", "figure": "front.png", "json": "pareto.json"}
    atomic_write_text(out_dir / names["csv"], front_csv(result))
    plot_fronts(result, out_dir / names["figure"], tuned, title)
    return dict(names)
