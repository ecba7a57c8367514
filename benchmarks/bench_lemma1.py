"""Lemma 1 along the nominal closed loop, by terminal ingredient and by where an update's motion state comes from.

    python benchmarks/bench_lemma1.py [--scenarios paper-triangle ellipse-chain-6] [--steps 250] [--seed 0]

For each scenario, four controllers (``Weights(terminal=...)``: ``"lqr"``, the default, or
``"paper"``; the direction of motion ``phi_e`` and speed error ``eta`` an update starts from:
``commanded``, the default, or ``measured``, the env's) run the same episode, and the table gives
what ``policy.lemma1()`` reports: the updates outside the proof's inequality ``rise <= -stage +
coupling``, those with a positive terminal term, those where ``suboptimality + mismatch > 0``, and
the formation error and return of the episode (after the settling time).
"""

from __future__ import annotations

import argparse

import numpy as np

from controllers import DistributedNMPC, Weights
from controllers.nmpc.lemma import TOLERANCE
from formation_env import FormationParallelEnv
from formation_env.rollout import run_episode


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenarios", nargs="+", default=["paper-triangle", "ellipse-chain-6"])
    ap.add_argument("--steps", type=int, default=250)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    print(
        "| scenario | terminal | phi_e, eta from | outside | terminal > 0 | suboptimality + mismatch > 0 "
        "| formation RMS [m] | formation max [m] | cost |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for scenario in args.scenarios:
        for terminal in ("paper", "lqr"):
            for source in ("measured", "commanded"):
                env = FormationParallelEnv(scenario=scenario, max_steps=args.steps)
                policy = DistributedNMPC(env, weights=Weights(terminal=terminal), motion=source)
                ep = run_episode(env, policy, seed=args.seed)
                lemma, s = policy.lemma1(), ep.summary()
                n = len(lemma.rise)
                sub = int(np.sum(lemma.suboptimality + lemma.mismatch > TOLERANCE))
                print(
                    f"| {scenario} | {terminal} | {source} | {int(lemma.outside.sum())} of {n} "
                    f"| {int(np.sum(lemma.terminal > TOLERANCE))} | {sub} | {s['formation_error_rms']:.2g} "
                    f"| {s['formation_error_max']:.2g} | {-float(np.sum(ep.reward)):.4g} |",
                    flush=True,
                )


if __name__ == "__main__":
    main()
