"""Reports of the benchmark: held-out summaries, leaderboard order and files, frequency responses."""

from __future__ import annotations

import csv
import io
import math

import numpy as np
import pytest

from exo_gym.analysis import benchmark as ab
from exo_gym.control.irc import IRCInnerGains
from exo_gym.sim.metrics import Metrics


def _metrics(rmse, failed):
    rmse = np.asarray(rmse, dtype=float)
    n = rmse.shape[0]
    f = np.asarray(failed, dtype=bool)
    return Metrics(rmse_deg=rmse, chattering_index=rmse * 100, control_energy=rmse * 2, ci_per_s=rmse,
                   hf_share=np.full((n, 3), 0.5), s_p2p=rmse / 10, max_error_deg=rmse, max_torque=rmse,
                   steps=np.full(n, 10), failed=f, fail_reason=["x" if v else "" for v in f],
                   fail_time=np.where(f, 1.0, np.nan))


def test_episode_summary_counts_failures_and_summarises_completed_episodes():
    rmse = [[1.0, 2.0, 3.0], [3.0, 2.0, 1.0], [50.0, 50.0, 50.0]]
    s = ab.episode_summary(_metrics(rmse, [False, False, True]), [1.0, 3.0, 60.0])
    assert s["episodes"] == 3 and s["failure_rate"] == pytest.approx(1 / 3)
    assert s["J"]["mean"] == pytest.approx(64 / 3)        # J over every episode, failure scored
    assert s["J"]["cvar90"] == 60.0
    assert s["rmse_deg"]["mean"] == [2.0, 2.0, 2.0]         # over the completed episodes only
    assert s["rmse_deg"]["std"] == [1.0, 0.0, 1.0]
    assert s["s_p2p"] == pytest.approx([0.2, 0.2, 0.2])
    none = ab.episode_summary(_metrics(rmse, [True, True, True]), [60.0, 60.0, 60.0])
    assert none["rmse_deg"] is None and none["failure_rate"] == 1.0


def _result(overlap: bool = False):
    """A benchmark result in the current format: per controller the test pool's summaries, the IQM
    estimate with its interval per gain set (here +-0.1, apart unless ``overlap``), the runs of its
    tuner seeds and the one the selection pool picked."""
    def ev(j, fail=0.0):
        return {"episodes": 2, "failure_rate": fail, "J": {"mean": j, "std": 0.1, "cvar90": j + 0.1},
                "rmse_deg": {"mean": [0.1, 0.2, 0.3], "std": [0, 0, 0], "cvar90": [0.1, 0.2, 0.3]},
                "chattering_index": {"mean": [10.0, 20.0, 30.0], "std": [0, 0, 0], "cvar90": [1, 2, 3]},
                "control_energy": {"mean": [1.0, 1.0, 1.0], "std": [0, 0, 0], "cvar90": [1, 1, 1]},
                "s_p2p": [0.1, 0.1, 0.1], "hf_share": [0.5, 0.4, 0.3]}

    def est(j, wide=0.1):
        return {"iqm": j, "low": j - wide, "high": j + wide, "run_iqms": [j], "spread": [j, j], "runs": 1,
                "episodes": 2}

    def ctrl(jt, jd, wide_tuned=0.1):
        return {"held_out": {"tuned": ev(jt), "default": ev(jd)},
                "estimate": {"tuned": est(jt, wide_tuned), "default": est(jd)},
                "probability_of_improvement": {"point": 1.0, "low": 1.0, "high": 1.0},
                "runs": [{"de_seed": 7, "J_test_mean": jt}], "selected_run": 0,
                "tuning": {"J_tuned": jt, "J_default": jd}}

    return {"settings": {"scenario": "stress", "evaluation": "2 held-out seeds", "budget": 20,
                         "tuning_seeds_text": "2 tuning seeds", "hf_cutoff_hz": 25.0, "held_out_seeds": 2,
                         "tuner_seeds": 1, "de_seeds": [7], "interval": "IQM, 95 % interval",
                         "budget_per_side": {"per_controller": 20, "all_controllers": 60},
                         "objective": {"definition": "J"}},
            "controllers": {"smc": ctrl(3.0, 6.0, 0.45 if overlap else 0.1), "ctc": ctrl(1.0, 2.0),
                            "smc_lpf": ctrl(4.0, 2.5)}}


def test_leaderboard_ranks_every_row_by_the_iqm_of_held_out_j():
    rows = ab.leaderboard_rows(_result())
    assert [(r["controller"], r["gains"]) for r in rows] == [
        ("ctc", "tuned"), ("ctc", "default"), ("smc_lpf", "default"), ("smc", "tuned"), ("smc_lpf", "tuned"),
        ("smc", "default")]
    assert [r["rank"] for r in rows] == list(range(1, 7)) and not any(r["tie"] for r in rows)
    md = ab.leaderboard_markdown(_result())
    assert md.count("\n| ") >= 6 + 3 and "| 1 | CTC (PD) | tuned | 1 | 0.9 - 1.1 |" in md
    assert "| SMC | 6 | 3 | 6 | 3 | 1.00 (1.00 - 1.00) | 7, 3 |" in md
    table = list(csv.DictReader(io.StringIO(ab.leaderboard_csv(_result()))))
    assert len(table) == 6 and table[0]["controller"] == "ctc"
    assert float(table[0]["ci_ankle"]) == 30.0 and "hf_share_hip" in table[0]


def test_rows_whose_intervals_overlap_tie():
    """SMC tuned's interval [2.55, 3.45] overlaps SMC + LPF default's [2.4, 2.6]: both tie, and
    each lists the other; the rows above and below keep their ranks."""
    rows = {(r["controller"], r["gains"]): r for r in ab.leaderboard_rows(_result(overlap=True))}
    a, b = rows["smc", "tuned"], rows["smc_lpf", "default"]
    assert a["tie"] and b["tie"]
    assert ("smc_lpf", "default") in a["ties_with"] and ("smc", "tuned") in b["ties_with"]
    assert a["rank"] == b["rank"] == 3
    assert rows["ctc", "tuned"]["rank"] == 1 and not rows["ctc", "tuned"]["tie"]


def test_first_order_filter_response():
    pytest.importorskip("control")
    w = np.array([0.01, 10.0, 1e4])
    r = ab.frequency_responses("smc_lpf", {"wc": 10.0}, w)
    mag = r["joints"][0]["mag"]
    assert mag[0] == pytest.approx(1.0, abs=1e-5)
    assert mag[1] == pytest.approx(1 / math.sqrt(2), rel=1e-9)      # -3 dB at wc
    assert r["joints"][0]["phase_deg"][1] == pytest.approx(-45.0, abs=1e-6)


def test_second_order_filter_response_is_the_papers():
    pytest.importorskip("control")
    w = np.array([1.0, 60.0, 600.0])
    r = ab.frequency_responses("smc_irc", None, w)
    wn, z = 60.0, 3.0
    want = np.abs(wn**2 / ((1j * w) ** 2 + 2 * z * wn * 1j * w + wn**2))
    np.testing.assert_allclose(r["joints"][0]["mag"], want, rtol=1e-9)


def test_inner_loop_response_damps_the_resonance_and_keeps_unit_dc_gain():
    pytest.importorskip("control")
    w = np.geomspace(1.0, 2000.0, 3000)
    r = ab.frequency_responses("irc", IRCInnerGains(dfeed=1.5), w)
    j0 = r["joints"][0]
    assert j0["mag"][0] == pytest.approx(1.0, abs=1e-3)
    assert max(j0["mag"]) < 0.5 * max(j0["open_mag"])               # the peak of G(s) is damped
    # collocated IRC: infinite gain margin, about 90 degrees of phase margin (continuous time)
    assert j0["margins"]["gain_margin"] is None and j0["margins"]["phase_margin_deg"] > 80
    assert ab.frequency_responses("smc", None, w) is None
