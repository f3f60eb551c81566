"""A controller of one's own: the best of a few random paths near the particles.

Put this file on PYTHONPATH and name it in a scenario:

    [controller]
    method = "my_controller:FewPaths"
"""

import numpy as np
from tvflow.engine import Controller, Decision, assign, objective


class FewPaths(Controller):
    """Try `PATHS` random paths beside the particles; scan the best one if σ drops."""

    PATHS = 64

    def propose(self, positions, targets, *, assignment=None) -> Decision:
        p = np.asarray(positions, dtype=float)
        t = np.asarray(targets, dtype=float)
        goal = t[assign(p, t) if assignment is None else assignment]
        now = float(objective(p, goal, self.objective))
        k, flow = self.PATHS, self.model.params
        centres = p[self.rng.integers(len(p), size=k)] + self.rng.normal(0.0, 5.0, (k, 2))
        paths = np.column_stack([centres, self.rng.uniform(0.0, 2 * np.pi, k)])
        n = flow.scan_count(self.period)
        final = self.model.trajectories(p, paths, scan_count=n)
        sigma = objective(final, goal, self.objective)
        i = int(np.argmin(sigma))
        best = sigma[i] < now  # otherwise stall: no scan this step
        return Decision(
            path=paths[i] if best else None,
            duration=n / flow.scan_frequency if best else 0.0,
            scan_count=n if best else 0,
            predicted_objective=float(sigma[i]) if best else now,
            current_objective=now,
            candidates_evaluated=k,
            decision_ms=0.0,
            predicted_positions=final[i] if best else p,
        )
