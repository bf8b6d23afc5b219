"""Reports of ``exo-gym benchmark``: held-out summaries, the leaderboard, the CI-RMSE scatter and
the frequency responses of each filter or inner loop.

The driver that tunes and evaluates lives in :mod:`tuning.benchmark` (it needs the tuners, and
``exo_gym`` never imports ``tuning``); everything here works on its JSON-ready result dict.

Frequency responses use python-control (``pip install control``, the ``analysis`` extra) when
it is installed; without it the Bode figures are skipped with a note.
"""

from __future__ import annotations

import csv
import io
import math

import numpy as np

from exo_gym.control.registry import colour, get_controller, label, make_gains
from exo_gym.physics.model import JOINTS
from exo_gym.sim.stats import summary

__all__ = ["episode_summary", "TIE_RTOL", "CI_FLOOR_RTOL", "overlaps", "rank_with_ties", "leaderboard_rows",
           "leaderboard_markdown", "leaderboard_csv",
           "movement_markdown", "scatter_figure", "frequency_responses", "bode_figure", "HAS_BODE"]

#: Controllers whose filter or inner loop has a frequency response here.
HAS_BODE = ("smc_irc", "smc_lpf", "irc")


def _finite_rows(x: np.ndarray, ok: np.ndarray) -> np.ndarray:
    return np.asarray(x, dtype=float)[ok]


def episode_summary(metrics, j_values) -> dict:
    """Summary of a batch of held-out episodes of one gain set.

    Parameters
    ----------
    metrics : exo_gym.sim.metrics.Metrics
        A batch (B episodes).
    j_values : array_like, shape (B,)
        J of each episode (a failed one scores the penalty).

    Returns
    -------
    dict
        ``episodes``, ``failure_rate``, ``J`` (mean, std, cvar90 over every episode) and, over the
        completed episodes, ``rmse_deg``, ``chattering_index``, ``control_energy`` (mean, std,
        cvar90 per joint), ``s_p2p`` and ``hf_share`` (mean per joint); None when every episode
        failed.
    """
    failed = np.asarray(metrics.failed, dtype=bool)
    ok = ~failed
    out = {"episodes": int(failed.size), "failure_rate": float(failed.mean()),
           "J": summary(np.asarray(j_values, dtype=float))}
    for key in ("rmse_deg", "chattering_index", "control_energy"):
        out[key] = summary(_finite_rows(getattr(metrics, key), ok)) if ok.any() else None
    for key in ("s_p2p", "hf_share"):
        out[key] = _finite_rows(getattr(metrics, key), ok).mean(axis=0).tolist() if ok.any() else None
    return out


def _name(ctrl: str) -> str:
    try:
        return label(ctrl)
    except ValueError:
        return ctrl


#: Relative tolerance of the tie rule: intervals that miss each other by rounding alone still tie
#: (two controllers that run the same law score the same J to about 1e-14).
TIE_RTOL = 1e-9


def _widened(e: tuple) -> tuple[float, float, float]:
    tol = TIE_RTOL * max(abs(e[1]), abs(e[2]), 1.0)
    return e[0], e[1] - tol, e[2] + tol


def overlaps(a: tuple, b: tuple) -> bool:
    """Whether ``(point, low, high)`` estimates tie: their intervals overlap
    (:func:`~exo_gym.sim.stats.intervals_overlap`), to :data:`TIE_RTOL`."""
    from exo_gym.sim.stats import intervals_overlap

    return intervals_overlap(_widened(a), _widened(b))


#: On a deterministic scenario, tuned rows whose total CI is within this share of the lowest
#: tuned one sit at the same chattering floor (the torque the reference itself needs) and tie.
CI_FLOOR_RTOL = 0.01


def rank_with_ties(estimates: list[tuple[float, float, float]], tied=None) -> list[int]:
    """Ranks of ``(point, low, high)`` estimates of a score where lower is better: one plus the
    number of estimates whose interval lies wholly below this one's and that it does not tie
    with.  Rows tie when their intervals overlap (:func:`overlaps`) or ``tied(i, j)`` says so;
    two rows get different ranks only when some interval separates them."""
    tied = tied or (lambda _i, _j: False)
    return [1 + sum(1 for j, o in enumerate(estimates)
                    if o[2] < e[1] and not overlaps(o, e) and not tied(i, j))
            for i, e in enumerate(estimates)]


def _floor_ties(rows: list[dict], deterministic: bool):
    """``tied(i, j)`` of the CI floor: on a deterministic scenario, two tuned rows whose total CI
    are both within :data:`CI_FLOOR_RTOL` of the lowest tuned total CI (what is left between
    them is tracking error of the order of 1e-4 deg, docs/benchmark.md)."""
    if not deterministic:
        return lambda _i, _j: False
    ci = [sum(r["ci"]) if r["gains"] == "tuned" and r["ci"] else math.inf for r in rows]
    floor = min(ci)
    at = [c <= floor * (1 + CI_FLOOR_RTOL) for c in ci]
    return lambda i, j: at[i] and at[j]


def leaderboard_rows(result: dict) -> list[dict]:
    """One row per controller and gain set (tuned over every tuner seed, default), ranked by the
    IQM of J on the test pool with ties where the 95 % intervals overlap (:func:`rank_with_ties`)
    and, on the deterministic nominal scenario, among the tuned rows at the CI floor."""
    rows = []
    for ctrl, d in result["controllers"].items():
        for which in ("tuned", "default"):
            ev, est = d["held_out"][which], d["estimate"][which]
            rm, ci, en = ev["rmse_deg"], ev["chattering_index"], ev["control_energy"]
            rows.append({
                "controller": ctrl, "label": _name(ctrl), "gains": which,
                "J_iqm": est["iqm"], "J_low": est["low"], "J_high": est["high"],
                "J_spread_min": est["spread"][0], "J_spread_max": est["spread"][1], "runs": est["runs"],
                "J_mean": ev["J"]["mean"], "J_std": ev["J"]["std"], "J_cvar90": ev["J"]["cvar90"],
                "failure_rate": ev["failure_rate"],
                "rmse_deg": rm["mean"] if rm else None, "rmse_std_deg": rm["std"] if rm else None,
                "rmse_cvar90_deg": rm["cvar90"] if rm else None,
                "ci": ci["mean"] if ci else None, "ci_std": ci["std"] if ci else None,
                "ci_cvar90": ci["cvar90"] if ci else None,
                "en": en["mean"] if en else None, "en_std": en["std"] if en else None,
                "en_cvar90": en["cvar90"] if en else None,
                "s_p2p": ev["s_p2p"], "hf_share": ev["hf_share"]})
    est = [(r["J_iqm"], r["J_low"], r["J_high"]) for r in rows]
    floor = _floor_ties(rows, not result["settings"]["held_out_seeds"])
    for r, k in zip(rows, rank_with_ties(est, floor), strict=True):
        r["rank"] = k
    for i, r in enumerate(rows):
        r["ties_with"] = [(o["controller"], o["gains"]) for j, o in enumerate(rows)
                          if j != i and (overlaps(est[i], est[j]) or floor(i, j))]
        r["tie"] = bool(r["ties_with"])
    rows.sort(key=lambda r: (r["rank"], r["J_iqm"], r["controller"], r["gains"]))
    return rows


def _f(v, fmt: str = ".4g") -> str:
    if v is None:
        return "-"
    if isinstance(v, (list, tuple)):
        return " / ".join(_f(x, fmt) for x in v)
    return format(float(v), fmt) if math.isfinite(float(v)) else "-"


def _total(v) -> float | None:
    return None if v is None else float(sum(v))


def leaderboard_markdown(result: dict) -> str:
    """The leaderboard as a Markdown table (per joint: hip / knee / ankle)."""
    s = result["settings"]
    b = s["budget_per_side"]
    lines = [f"# Benchmark: {s['scenario']} scenario",
             "",
             f"Reported on {s['evaluation']}.  J = {s['objective']['definition']}.",
             f"Tuning: every gain per joint, differential evolution + SLSQP, {s['budget']} episodes per "
             f"controller and tuner seed on {s['tuning_seeds_text']}, {s['tuner_seeds']} tuner seeds "
             f"(DE seeds {', '.join(str(x) for x in s['de_seeds'])}): {b['per_controller']} episodes per "
             f"controller, {b['all_controllers']} in all.",
             f"J: {s['interval']}; \"(tie)\": the row's interval overlaps another's (listed with its "
             "rank).  Spread: min - max over tuner seeds of each one's IQM of test J.",
             *([f"Deterministic scenario: tuned rows whose total CI is within {CI_FLOOR_RTOL:.0%} of the "
                "lowest tuned one also tie (the CI floor)."] if not s["held_out_seeds"] else []),
             "",
             "| rank | controller | gains | J IQM | 95 % interval | spread | ties with | failed | "
             "RMSE hip / knee / ankle (deg) | CI total (Nm) | EN total (Nm s) | "
             "s p2p hip / knee / ankle (rad/s) | "
             "HF share > " + f"{s['hf_cutoff_hz']:g} Hz hip / knee / ankle |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    rows = leaderboard_rows(result)
    rank_of = {(r["controller"], r["gains"]): r["rank"] for r in rows}
    for r in rows:
        rank = f"{r['rank']} (tie)" if r["tie"] else str(r["rank"])
        ties = ", ".join(f"{_name(c)} {g} ({rank_of[c, g]})" for c, g in r["ties_with"]) or "-"
        lines.append(f"| {rank} | {r['label']} | {r['gains']} | {_f(r['J_iqm'])} | "
                     f"{_f(r['J_low'])} - {_f(r['J_high'])} | {_f(r['J_spread_min'])} - "
                     f"{_f(r['J_spread_max'])} | {ties} | {r['failure_rate']:.0%} | "
                     f"{_f(r['rmse_deg'], '.3g')} | "
                     f"{_f(_total(r['ci']), '.4g')} | {_f(_total(r['en']), '.4g')} | "
                     f"{_f(r['s_p2p'], '.3g')} | {_f(r['hf_share'], '.2f')} |")
    lines += ["", movement_markdown(result)]
    return "\n".join(lines) + "\n"


def movement_markdown(result: dict) -> str:
    """Tuned against default gains, per controller: J on the tuning pool, the test pool's IQM, the
    probability that tuned beats default on a test episode (with its interval), and the gains the
    selection pool picked, on the test pool."""
    lines = ["| controller | J default (tuning) | J tuned, picked run (tuning) | J IQM default (test) | "
             "J IQM tuned (test) | P(tuned < default) (test) | picked run: DE seed, J mean (test) |",
             "|---|---|---|---|---|---|---|"]
    for ctrl, d in result["controllers"].items():
        e, p = d["estimate"], d["probability_of_improvement"]
        run = d["runs"][d["selected_run"]]
        lines.append(f"| {_name(ctrl)} | {_f(d['tuning']['J_default'])} | {_f(d['tuning']['J_tuned'])} | "
                     f"{_f(e['default']['iqm'])} | {_f(e['tuned']['iqm'])} | {_f(p['point'], '.2f')} "
                     f"({_f(p['low'], '.2f')} - {_f(p['high'], '.2f')}) | {run['de_seed']}, "
                     f"{_f(run['J_test_mean'])} |")
    return "\n".join(lines)


def leaderboard_csv(result: dict) -> str:
    """Every leaderboard number, per joint in columns."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    per_joint = ("rmse_deg", "rmse_std_deg", "rmse_cvar90_deg", "ci", "ci_std", "ci_cvar90", "en", "en_std",
                 "en_cvar90", "s_p2p", "hf_share")
    head = ["rank", "tie", "controller", "gains", "J_iqm", "J_low", "J_high", "J_spread_min", "J_spread_max",
            "J_mean", "J_std", "J_cvar90", "failure_rate"]
    head += [f"{k}_{j}" for k in per_joint for j in JOINTS]
    w.writerow(head)
    for r in leaderboard_rows(result):
        row = [r["rank"], int(r["tie"]), r["controller"], r["gains"], r["J_iqm"], r["J_low"], r["J_high"],
               r["J_spread_min"], r["J_spread_max"], r["J_mean"], r["J_std"], r["J_cvar90"],
               r["failure_rate"]]
        for k in per_joint:
            row += list(r[k]) if r[k] is not None else [""] * 3
        w.writerow(["" if v is None else (repr(float(v)) if isinstance(v, float) else v) for v in row])
    return buf.getvalue()


def _colour(ctrl: str) -> str:
    try:
        return colour(ctrl)
    except ValueError:
        return "k"


def scatter_figure(result: dict, path, pareto: dict | None = None) -> None:
    """CI against RMSE on the held-out episodes: each controller's tuned point (filled), its
    default point (open) joined by an arrow, and, from a ``pareto.json``, its front."""
    from exo_gym.analysis.figures import new_figure
    from exo_gym.io import atomic_savefig

    fig, ax = new_figure(figsize=(9.0, 5.2))
    for ctrl, d in result["controllers"].items():
        col = _colour(ctrl)
        pts = {}
        for which in ("default", "tuned"):
            ev = d["held_out"][which]
            if ev["rmse_deg"] is None:
                continue
            pts[which] = (max(ev["rmse_deg"]["mean"]), sum(ev["chattering_index"]["mean"]))
        if "default" in pts:
            ax.plot(*pts["default"], "o", mfc="none", mec=col, ms=10, mew=1.5)
        if "tuned" in pts:
            ax.plot(*pts["tuned"], "o", color=col, mec="k", ms=9, label=f"{_name(ctrl)} (open: default)")
        if len(pts) == 2:
            ax.annotate("", xy=pts["tuned"], xytext=pts["default"],
                        arrowprops={"arrowstyle": "->", "color": col, "lw": 1.0})
        if pareto and ctrl in pareto.get("controllers", {}):
            front = sorted((p for p in pareto["controllers"][ctrl]["points"]
                            if p.get("feasible") and p.get("non_dominated")), key=lambda p: p["rmse_max_deg"])
            if front:
                ax.plot([p["rmse_max_deg"] for p in front], [p["ci_total"] for p in front], "--", color=col,
                        lw=1.0, label=f"{_name(ctrl)} Pareto front ({pareto['settings']['scenario']})")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("max over joints of mean RMSE (deg), held out")
    ax.set_ylabel("total chattering index (Nm), held out")
    ax.set_title(f"Benchmark, {result['settings']['scenario']} scenario: tuned (filled) and default (open)",
                 fontsize=9)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.tight_layout()
    atomic_savefig(fig, path, dpi=120)


def _design_transmission():
    from exo_gym.control.irc import DESIGN_TRANSMISSION, transmission

    return transmission(**DESIGN_TRANSMISSION)


def frequency_responses(controller: str, gains, omega: np.ndarray) -> dict | None:
    """Per joint, the continuous-time frequency response of the controller's filter or inner loop.

    ``smc_irc``: the paper's filter ``wn^2 / (s^2 + 2 zeta wn s + wn^2)``; ``smc_lpf``:
    ``wc / (s + wc)``; ``irc``: the inner loop's ``tau* -> tau_s`` on the nominal transmission
    (locked link) beside the open transmission ``G(s)``, with python-control's stability margins of
    the inner loop.  None for other controllers, or without python-control.

    Returns
    -------
    dict or None
        ``{"omega", "joints": [{"mag", "phase_deg", ("open_mag", "margins")}]}``.
    """
    if controller not in HAS_BODE:
        return None
    try:
        import control
    except ImportError:
        return None
    g = make_gains(controller, gains)
    joints = []
    for j in range(3):
        extra = {}
        if controller == "smc_irc":
            wn, z = g.per_joint("wn")[j], g.per_joint("zeta")[j]
            sys = control.tf([wn * wn], [1.0, 2 * z * wn, wn * wn])
        elif controller == "smc_lpf":
            wc = g.per_joint("wc")[j]
            sys = control.tf([wc], [1.0, wc])
        else:
            from exo_gym.control.irc import irc_parameters

            kt, bt, jm = (float(a[j]) for a in _design_transmission())
            p = irc_parameters(float(g.per_joint("dfeed")[j]), float(g.per_joint("gamma")[j]), kt, jm)
            d = -p["D"]
            plant = control.tf([bt, kt], [jm, bt, kt])
            h = control.tf([p["Gamma"]], [1.0, p["Gamma"] * d])     # v = H (tau_s - tau*)
            sys = control.minreal(plant * (1 - h) / (1 - plant * h), verbose=False)
            # Aphale et al.'s loop: the integrator Gamma / s on -(G + D) = d - G, negative feedback
            loop = control.tf([p["Gamma"]], [1.0, 0.0]) * (d - plant)
            gm, pm, _, _ = control.stability_margins(loop)[:4]
            open_resp = control.frequency_response(plant, omega)
            extra = {"open_mag": np.abs(open_resp.complex).ravel().tolist(),
                     "margins": {"gain_margin": None if not math.isfinite(gm) else float(gm),
                                 "phase_margin_deg": None if not math.isfinite(pm) else float(pm)}}
        resp = control.frequency_response(sys, omega)
        c = np.asarray(resp.complex).ravel()
        joints.append({"mag": np.abs(c).tolist(), "phase_deg": np.degrees(np.unwrap(np.angle(c))).tolist(),
                       **extra})
    return {"omega": np.asarray(omega, dtype=float).tolist(), "joints": joints}


def bode_figure(controller: str, responses: dict, path) -> None:
    """Bode plot of ``responses`` ({gain set name: :func:`frequency_responses` output})."""
    from exo_gym.analysis.figures import new_figure
    from exo_gym.io import atomic_savefig

    fig, (ax_m, ax_p) = new_figure(2, 1, figsize=(8.0, 6.0), sharex=True)
    styles = {"default": "--", "tuned": "-"}
    cols = ("tab:red", "tab:blue", "tab:green")
    for which, resp in responses.items():
        if resp is None:
            continue
        hz = np.asarray(resp["omega"]) / (2 * math.pi)
        for j, jr in enumerate(resp["joints"]):
            ax_m.plot(hz, 20 * np.log10(np.maximum(jr["mag"], 1e-12)), styles.get(which, "-"), color=cols[j],
                      label=f"{which} {JOINTS[j]}")
            ax_p.plot(hz, jr["phase_deg"], styles.get(which, "-"), color=cols[j])
            if "open_mag" in jr and which == "default" and j == 0:
                ax_m.plot(hz, 20 * np.log10(np.maximum(jr["open_mag"], 1e-12)), ":", color="k",
                          label="open transmission G(s)")
    what = {"smc_irc": "the paper's second-order filter", "smc_lpf": "the first-order low-pass filter",
            "irc": "IRC inner loop tau* -> tau_s on the nominal transmission (locked link)"}[controller]
    ax_m.set_title(f"{_name(controller)}: {what}", fontsize=9)
    ax_m.set_ylabel("magnitude (dB)")
    ax_p.set_ylabel("phase (deg)")
    ax_p.set_xlabel("frequency (Hz)")
    ax_m.set_xscale("log")
    for ax in (ax_m, ax_p):
        ax.grid(True, which="both", alpha=0.3)
    ax_m.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    atomic_savefig(fig, path, dpi=110)


def gains_text(controller: str, gains: dict) -> str:
    """Gains as ``name=v`` or ``name=hip/knee/ankle`` (for the report)."""
    names = get_controller(controller).gain_names
    parts = []
    for n in names:
        v = gains[n]
        parts.append(f"{n}={_f(v, '.4g')}" if not isinstance(v, list)
                     else f"{n}={'/'.join(_f(x) for x in v)}")
    return ", ".join(parts)
