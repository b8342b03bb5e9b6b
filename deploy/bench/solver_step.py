"""`handarm bench solver`: time one full solver step per model.

The step timed is the whole modified scheme: kinematics, the adaptive gain with its cap, all
three null-space terms (a constant policy a = (0.3, 0.7, 0.7) keeps P_F, P_P and the posture
term active), the velocity scaling, along a moving reference, closed on the ideal plant. The
policy is a Python function (`--policy python`: the step's two compiled calls, the policy
called between them) or the same alphas as a `gains.Constant` (`--policy compiled`: one
compiled call, as for the named behaviours).
Where the optional `pin` extra is installed, the same step with Pinocchio's kinematics runs in
the same invocation and the ratio ours / Pinocchio-backed is printed.
"""

from __future__ import annotations

import argparse
import gc
import json
import time
from collections.abc import Callable
from dataclasses import replace
from typing import Any

import numpy as np

from handarm.console import ProgressLine, table
from handarm.kinematics import gains, models, solver
from handarm.kinematics.models import Model
from handarm.kinematics.solver import Reference
from handarm.kinematics.solver_params import SolverParams

from . import pinocchio_peer


def _all_terms(inputs: gains.GainInputs, state: gains.LatchState,
               ) -> tuple[gains.Alphas, gains.LatchState]:
    return (0.3, 0.7, 0.7), state


POLICIES: dict[str, gains.GainPolicy] = {"python": _all_terms,
                                         "compiled": gains.Constant((0.3, 0.7, 0.7))}


def time_steps(model: Model, steps: int, progress: Callable[[float], None] | None = None,
               policy: str = "python") -> np.ndarray:
    """Wall time (s) of each of `steps` solver steps on `model` (after a warm-up)."""
    params = replace(SolverParams(), behaviour=POLICIES[policy])
    ws = solver.make_workspace(model)
    state = solver.initial_state(model)
    q = model.q0.copy()
    x0 = model.task(q)
    amplitude = np.zeros(model.m)
    amplitude[list(model.layout.position)[:2]] = 0.01
    out = np.empty(steps)
    warmup = 200
    gc.collect()
    gc.disable()
    try:
        for k in range(steps + warmup):
            t = k * params.dt
            phase = np.array([np.sin(t), 1.0 - np.cos(t)])
            x_d = x0.copy()
            x_d[list(model.layout.position)[:2]] += amplitude[list(model.layout.position)[:2]] \
                * phase
            ref = Reference(x=x_d)
            t0 = time.perf_counter()
            qdot, state, _ = solver.step(model, state, q, ref, None, params, ws)
            t1 = time.perf_counter()
            q = q + params.dt * qdot
            if k >= warmup:
                out[k - warmup] = t1 - t0
            if progress is not None and k % 1000 == 0:
                progress(k / (steps + warmup))
    finally:
        gc.enable()
    return out


def _stats(samples: np.ndarray) -> dict[str, float]:
    us = samples * 1e6
    return {"median_us": float(np.median(us)), "p99_us": float(np.percentile(us, 99))}


def bench(names: list[str], steps: int, progress: ProgressLine | None,
          policy: str = "python") -> dict[str, Any]:
    results: dict[str, Any] = {}
    for name in names:
        ours = _stats(time_steps(models.get(name), steps, progress and (
            lambda f, n=name: progress.update(f"bench {n}", f)), policy))
        peer_model = pinocchio_peer.pinocchio_model(name)
        if peer_model is None:
            ours.update(peer_median_us=None, ratio=None)
        else:
            theirs = _stats(time_steps(peer_model, steps, progress and (
                lambda f, n=name: progress.update(f"bench {n} (pinocchio)", f)), policy))
            ours.update(peer_median_us=theirs["median_us"],
                        ratio=ours["median_us"] / theirs["median_us"])
        if progress:
            progress.update(f"bench {name}", 1.0)
        results[name] = ours
    return {"models": results, "steps": steps, "policy": policy,
            "peer": pinocchio_peer.describe()}


def register_bench(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("solver", help="time one full solver step for each model")
    p.add_argument("--steps", type=int, default=10_000, help="timed steps per model (>= 10000 "
                   "for the reported figures)")
    p.add_argument("--model", action="append", choices=list(models.names()),
                   help="only these models (repeatable)")
    p.add_argument("--policy", choices=list(POLICIES), default="python",
                   help="the constant alphas as a Python function (two compiled calls per "
                   "step) or as a gains.Constant (one)")
    p.add_argument("--json", action="store_true", help="print the results as JSON")
    p.set_defaults(func=cmd_bench)


def cmd_bench(args: argparse.Namespace) -> int:
    if args.steps < 1:
        raise ValueError("--steps must be >= 1")
    names = args.model or list(models.names())
    result = bench(names, args.steps, None if args.json else ProgressLine(), args.policy)
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    rows = [[n, r["median_us"], r["p99_us"], r["peer_median_us"], r["ratio"]]
            for n, r in result["models"].items()]
    print(table(["model", "median us", "p99 us", "pinocchio median us", "ratio"], rows))
    print(f"{args.steps} steps per model; policy: {args.policy}; peer: {result['peer']}")
    return 0
