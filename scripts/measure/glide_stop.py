"""Where the retrace glide stops against ``retreat_time``, at the thesis's mirrored speed
(``retreat_speed`` 0), with the contact reaction's braking rule (braking starts when the
retrace's clock plus the braking path ``2 r tau + a tau^2`` reaches ``retreat_time``:
:meth:`generator.reaction.ContactReaction.step_retrace`), on a synthetic 5 s minimum-jerk joint
reach retraced from 30, 49 and 70 % of it. Prints, per case, the ticks until the glide stopped
and how much recorded path it backed out [s]: equal to ``retreat_time`` (or the path's start)
when the glide brakes as designed.

    .venv/bin/python scripts/measure/glide_stop.py
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from generator.retrace_path import RETREAT_SMOOTH, ExecutedPath  # noqa: E402

RATE, DT, T = 1000.0, 1e-3, 5.0


def main() -> int:
    n = int(T * RATE)
    u = np.arange(n) / RATE / T
    s = 10 * u**3 - 15 * u**4 + 6 * u**5
    q0 = np.array([0.0, 0.5, 0.0, -1.2, 0.0, 0.8, 0.0])
    dq = np.array([0.6, 0.3, -0.2, 0.5, 0.1, -0.3, 0.4])
    jac = np.zeros((3, 7))
    jac[0, :] = 0.3  # a fixed Jacobian (the mirrored speed needs none)
    tau = RETREAT_SMOOTH * RATE
    for frac in (0.3, 0.49, 0.7):
        for rt in (0.5, 1.0, 2.0):
            path = ExecutedPath(20000, 7, RATE)
            k = int(frac * n)
            for i in range(k):
                path.record(q0 + s[i] * dq)
            path.start_retrace(path.n)
            out, last, ticks = np.zeros(7), None, 0
            while True:
                ahead = max(2 * path.r * tau + path.a * tau * tau, 0.0) / RATE
                if not path.brake and path.t + ahead >= rt:
                    path.brake = True
                if not path.glide_back(DT, jac, 0.0, path.brake, out):
                    break
                last, ticks = out.copy(), ticks + 1
            recorded = np.array([path.at(i) for i in range(k)])
            j = int(np.argmin(np.linalg.norm(recorded - last, axis=1)))
            print(f"from {frac:.0%} of the reach, retreat_time {rt:.1f} s: stopped after "
                  f"{ticks} ticks, {(k - j) / RATE:.3f} s of path back "
                  f"({k / RATE:.2f} s recorded)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
