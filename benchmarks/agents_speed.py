"""Speed of the training VecEnv backends and of PPO's update (``python -m benchmarks.agents_speed``
from a source checkout; the ``agents`` section of ``exo-gym bench``).

:func:`bench` times both stable-baselines3 VecEnv backends of :mod:`agents.vec`
(SB3's ``DummyVecEnv`` of single envs and :class:`agents.vec.NativeVecEnv` over the
native vector env) with fixed random actions and no policy, the measurement behind
:data:`agents.vec.PREFERRED_BACKEND`; with ``torch=True`` it also times one PPO update
and one policy forward pass per torch thread count.  It returns a JSON-ready dict,
so ``exo-gym bench`` can collect it beside the other sections.
"""

from __future__ import annotations

import time

import numpy as np

from agents.vec import PREFERRED_BACKEND, NativeVecEnv, dummy_vec_env

__all__ = ["bench", "backend_rates", "torch_update_times", "ppo_end_to_end", "DEFAULT_STEPS",
           "DEFAULT_PPO_STEPS"]

#: Vector steps timed per mode by default (an episodic step runs a whole 10 s episode per env).
DEFAULT_STEPS = {"schedule": 500, "episodic": 20}
#: Steps of the short end-to-end PPO run (:func:`ppo_end_to_end`): 24 rollouts of 4096 steps
DEFAULT_PPO_STEPS = 98_304


class _Timers:
    """Wall time spent in some methods (class attributes, wrapped for the ``with`` block only)."""

    def __init__(self, targets: dict) -> None:
        self.targets = targets            # key -> (class, method name)
        self.s = dict.fromkeys(targets, 0.0)
        self._saved: list = []

    def __enter__(self) -> _Timers:
        for key, (cls, name) in self.targets.items():
            f = cls.__dict__[name]
            self._saved.append((cls, name, f))

            def timed(*a, _f=f, _key=key, **k):
                t = time.perf_counter()
                try:
                    return _f(*a, **k)
                finally:
                    self.s[_key] += time.perf_counter() - t

            setattr(cls, name, timed)
        return self

    def __exit__(self, *exc) -> None:
        for cls, name, f in reversed(self._saved):
            setattr(cls, name, f)


def ppo_end_to_end(timesteps: int = DEFAULT_PPO_STEPS, seed: int = 0) -> dict:
    """Steps/s of ``exo-gym train --mode schedule --scenario realistic`` (the shipped
    ``schedule.yaml``: 16 envs, held-out evaluations, checkpoints, TensorBoard) for ``timesteps``
    steps in a temporary folder, and where its training time goes.

    Returns
    -------
    dict
        ``timesteps`` (trained), ``wall_s`` (the run's wall time, as ``exo-gym train`` reports
        it), ``steps_per_s`` (their ratio), ``steps_per_s_env_free`` (the same without the
        training env's time: the ceiling the rest of the loop sets), ``learn_s`` (``model.learn``)
        and the shares of
        ``learn_s``: ``share_rollout`` (collecting steps, evaluations excluded), within it
        ``share_env`` (the native vector env's step and reset), ``share_adapter``
        (:class:`agents.vec.NativeVecEnv` around it), ``share_wrappers`` (VecNormalize and
        VecMonitor), ``share_policy`` (the policy's forward pass on the batch); then
        ``share_update`` (PPO's update), ``share_eval`` (held-out evaluations) and
        ``share_other`` (checkpoints, TensorBoard, the rest).
    """
    import tempfile

    from stable_baselines3 import PPO
    from stable_baselines3.common.on_policy_algorithm import OnPolicyAlgorithm
    from stable_baselines3.common.policies import ActorCriticPolicy
    from stable_baselines3.common.vec_env import VecNormalize

    from agents import train as tr
    from agents.callbacks import HeldOutEvalCallback
    from exo_gym.envs import ExoLegVectorEnv

    targets = {"learn": (tr, "_learn"), "collect": (OnPolicyAlgorithm, "collect_rollouts"),
               "update": (PPO, "train"), "eval": (HeldOutEvalCallback, "_evaluate"),
               "eval_in_rollout": (HeldOutEvalCallback, "_on_rollout_start"),
               "wrapped": (VecNormalize, "step_wait"), "adapter": (NativeVecEnv, "step_wait"),
               "adapter_reset": (NativeVecEnv, "reset"),
               "env_step": (ExoLegVectorEnv, "step"), "env_reset": (ExoLegVectorEnv, "reset"),
               "policy": (ActorCriticPolicy, "forward")}
    with tempfile.TemporaryDirectory() as tmp, _Timers(targets) as t:
        res = tr.train(mode="schedule", controller="smc_irc", scenario="realistic", timesteps=timesteps,
                       seed=seed, out=f"{tmp}/run", progress=False)
    s = t.s
    learn = max(s["learn"], 1e-12)
    env = s["env_step"] + s["env_reset"]
    rollout = s["collect"] - s["eval_in_rollout"]     # evaluations run at a rollout's start
    out = {"timesteps": res.timesteps, "wall_s": res.wall_time_s,
           "steps_per_s": res.timesteps / res.wall_time_s,
           # the rate if the training env's step and reset took no time: what SB3, torch and the
           # held-out evaluations allow with these hyperparameters, whatever the simulator's speed
           "steps_per_s_env_free": res.timesteps / max(res.wall_time_s - env, 1e-12),
           "learn_s": s["learn"], "share_rollout": rollout / learn, "share_env": env / learn,
           "share_adapter": (s["adapter"] + s["adapter_reset"] - env) / learn,
           "share_wrappers": (s["wrapped"] - s["adapter"]) / learn,
           "share_policy": s["policy"] / learn, "share_update": s["update"] / learn,
           "share_eval": s["eval"] / learn}
    # the evaluations at the start and the end of training are outside the rollouts
    out["share_other"] = 1.0 - out["share_rollout"] - out["share_update"] - out["share_eval"]
    return out


def backend_rates(mode: str, n_envs: int, steps: int) -> dict:
    """Transitions per second of both backends with fixed random actions (no policy).

    Parameters
    ----------
    mode : {"schedule", "episodic"}
        The env's mode; schedule runs on the ``realistic`` scenario, episodic on ``nominal``.
    n_envs : int
        Environments per VecEnv.
    steps : int
        Timed vector steps (after one warm-up step).

    Returns
    -------
    dict
        ``{"dummy": transitions/s, "native": transitions/s}``.
    """
    from stable_baselines3.common.vec_env import VecMonitor

    kw = {"mode": mode, "controller": "smc_irc",
          "scenario": "realistic" if mode == "schedule" else "nominal"}
    out = {}
    for name, make in (("dummy", lambda: dummy_vec_env(kw, n_envs, seed=0)),
                       ("native", lambda: VecMonitor(NativeVecEnv(kw, n_envs, seed=0)))):
        v = make()
        v.reset()
        acts = np.random.default_rng(0).uniform(-0.3, 0.3, (steps + 1, n_envs, v.action_space.shape[0]))
        v.step(acts[0].astype(np.float32))            # compile / warm up
        t = time.perf_counter()
        for a in acts[1:]:
            v.step(a.astype(np.float32))
        out[name] = steps * n_envs / (time.perf_counter() - t)
        v.close()
    return out


def torch_update_times(threads=(1, 2, 1, 2)) -> list[dict]:
    """Seconds per PPO update (4096 samples x 5 epochs, batch 1024) and per policy forward
    pass on 16 observations, for each torch thread count in ``threads`` (in that order).

    Returns
    -------
    list of dict
        ``{"torch_threads", "ppo_update_s", "policy_forward_s"}`` per entry of ``threads``.
    """
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

    kw = {"mode": "schedule", "controller": "smc_irc", "scenario": "realistic"}
    venv = VecNormalize(VecMonitor(NativeVecEnv(kw, 16, seed=0)))
    model = PPO("MlpPolicy", venv, n_steps=256, batch_size=1024, n_epochs=5, seed=0, device="cpu")
    model.learn(4096)                                   # fills the rollout buffer once
    obs = torch.zeros((16, venv.observation_space.shape[0]))
    before = torch.get_num_threads()
    out = []
    try:
        for th in threads:
            torch.set_num_threads(th)
            t = time.perf_counter()
            model.train()
            upd = time.perf_counter() - t
            t = time.perf_counter()
            with torch.no_grad():
                for _ in range(200):
                    model.policy(obs)
            out.append({"torch_threads": th, "ppo_update_s": upd,
                        "policy_forward_s": (time.perf_counter() - t) / 200})
    finally:
        torch.set_num_threads(before)
        venv.close()
    return out


def bench(modes=("schedule", "episodic"), n_envs: int = 16, steps: dict | int | None = None,
          numba_threads: int | None = None, torch: bool = False,
          ppo_steps: int | None = DEFAULT_PPO_STEPS) -> dict:
    """Measure the training backends; returns a JSON-ready dict.

    Parameters
    ----------
    modes : sequence of {"schedule", "episodic"}
    n_envs : int
        Environments per VecEnv.
    steps : int or dict, optional
        Timed vector steps, for every mode or per mode (default :data:`DEFAULT_STEPS`).
    numba_threads : int, optional
        numba's thread count during the measurement (default: leave it; restored after).
    torch : bool
        Also time PPO updates (:func:`torch_update_times`).
    ppo_steps : int or None
        Steps of the end-to-end PPO run (:func:`ppo_end_to_end`); None or 0 skips it.

    Returns
    -------
    dict
        ``n_envs``, ``numba_threads``, ``preferred_backend``, per mode
        ``{"steps", "dummy_transitions_per_s", "native_transitions_per_s", "native_speedup"}``
        and, with ``torch``, ``torch`` (the list of :func:`torch_update_times`); with ``ppo_steps``,
        ``ppo_steps_per_s`` and ``ppo`` (the dict of :func:`ppo_end_to_end`).
    """
    import numba

    before = numba.get_num_threads()
    out: dict = {"n_envs": n_envs, "preferred_backend": PREFERRED_BACKEND}
    try:
        if numba_threads:
            numba.set_num_threads(numba_threads)
        out["numba_threads"] = numba.get_num_threads()
        for mode in modes:
            n = steps if isinstance(steps, int) else {**DEFAULT_STEPS, **(steps or {})}[mode]
            r = backend_rates(mode, n_envs, n)
            out[mode] = {"steps": n, "dummy_transitions_per_s": r["dummy"],
                         "native_transitions_per_s": r["native"], "native_speedup": r["native"] / r["dummy"]}
    finally:
        numba.set_num_threads(before)
    if torch:
        out["torch"] = torch_update_times()
    if ppo_steps:
        out["ppo"] = ppo_end_to_end(ppo_steps)
        out["ppo_steps_per_s"] = out["ppo"]["steps_per_s"]
    return out


def main(argv=None) -> int:
    """``python -m benchmarks.agents_speed``: print :func:`bench`'s figures (``--json``: the dict)."""
    import argparse
    import json

    p = argparse.ArgumentParser(prog="python -m benchmarks.agents_speed",
                                description="time both VecEnv backends")
    p.add_argument("--mode", choices=["episodic", "schedule"], default=None, help="one mode only")
    p.add_argument("--n-envs", type=int, default=16)
    p.add_argument("--steps", type=int, default=None, help="timed vector steps (default: per mode)")
    p.add_argument("--numba-threads", type=int, default=None)
    p.add_argument("--torch", action="store_true", help="time PPO updates with 1 and 2 torch threads instead")
    p.add_argument("--ppo-steps", type=int, default=DEFAULT_PPO_STEPS,
                   help=f"steps of the end-to-end PPO run (default {DEFAULT_PPO_STEPS}; 0: skip it)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    a = p.parse_args(argv)
    modes = () if a.torch else (a.mode,) if a.mode else ("schedule", "episodic")
    res = bench(modes=modes, n_envs=a.n_envs, steps=a.steps, numba_threads=a.numba_threads, torch=a.torch,
                ppo_steps=0 if a.torch else a.ppo_steps)
    if a.json:
        print(json.dumps(res, indent=2))
        return 0
    for mode in ("schedule", "episodic"):
        if mode in res:
            r = res[mode]
            print(f"{mode}, {a.n_envs} envs, numba threads {res['numba_threads']}: "
                  f"dummy {r['dummy_transitions_per_s']:.0f}, native {r['native_transitions_per_s']:.0f} "
                  f"transitions/s ({r['native_speedup']:.2f}x)")
    for t in res.get("torch", ()):
        print(f"torch threads {t['torch_threads']}: PPO update (4096 samples, 5 epochs, batch 1024) "
              f"{t['ppo_update_s']:.3f} s, policy forward (16 obs) {1e3 * t['policy_forward_s']:.3f} ms")
    if "ppo" in res:
        r = res["ppo"]
        print(f"PPO end to end (schedule.yaml, realistic, {r['timesteps']} steps): "
              f"{r['steps_per_s']:.0f} steps/s; "
              + ", ".join(f"{k[6:]} {100 * v:.0f} %" for k, v in r.items() if k.startswith("share_")))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
