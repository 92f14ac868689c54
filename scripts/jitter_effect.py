"""What the PILCO toolbox's jitter on the controller's action variance does to the objective.

For each learned controller directory given (``learn.json``, ``model.npz`` and ``policy.npz``,
as the studies write them under ``<out>/policies``), and for a fresh controller of the same seed,
prints one JSON line: the expected return J on the final model, its change with
``learning.policy_jitter: 1e-6`` (the toolbox's ``gp2.m``), the gradient's norm, the norm of its
change and the cosine between the two gradients.

    python scripts/jitter_effect.py runs/thesis/policies/gp-sigma0.01-seed*
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from ros2_pilco.core.backend import enable_jax_x64

JITTER = 1e-6


def effect(directory: Path) -> list[dict[str, float | int | str]]:
    import jax
    import jax.numpy as jnp

    from ros2_pilco.core.config.scenario import Scenario
    from ros2_pilco.core.learning.session import initial_policy, rollout_spec
    from ros2_pilco.core.policy import controllers
    from ros2_pilco.core.prediction.rollout import expected_return
    from ros2_pilco.experiments.common import learned_from_bundle
    from ros2_pilco.experiments.executor import read_bundle

    bundle = read_bundle(directory)
    rec, controller = json.loads(bundle["learn.json"]), learned_from_bundle(directory.name, bundle)
    scn = Scenario.from_dict(rec["scenario"])
    model, m0, s0 = controller.model, scn.initial_state.mu0, scn.initial_state.sigma0
    learned = controller.policy.params
    fresh = initial_policy(scn, np.random.default_rng(rec["seed"])).params
    rows = []
    for which, params in (("learned", learned), ("fresh", fresh)):
        values = []
        for jitter in (0.0, JITTER):
            spec = rollout_spec(scn.with_overrides({"learning.policy_jitter": jitter}))

            def j_of(vec, params=params, spec=spec):
                return expected_return(controllers.unflatten(vec, params), model, m0, s0, spec)

            j, g = jax.value_and_grad(j_of)(jnp.asarray(controllers.flatten(params)))
            values.append((float(j), np.asarray(g)))
        (j0, g0), (j1, g1) = values
        rows.append({"seed": rec["seed"], "policy": which, "J": j0, "dJ": j1 - j0,
                     "grad_norm": float(np.linalg.norm(g0)), "grad_change": float(np.linalg.norm(g1 - g0)),
                     "grad_cosine": float(g0 @ g1 / (np.linalg.norm(g0) * np.linalg.norm(g1)))})
    return rows


def main(argv: list[str]) -> int:
    if not argv:
        print(__doc__, file=sys.stderr)
        return 2
    enable_jax_x64()
    for directory in map(Path, argv):
        for row in effect(directory):
            print(json.dumps(row), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
