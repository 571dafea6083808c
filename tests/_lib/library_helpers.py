"""Realistic bodies of each kind, shaped like what the DMP core and the recorder produce."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from library.task import load_task

EXAMPLES = Path(__file__).resolve().parents[2] / "library" / "examples"
JOINTS = [f"A{i}" for i in range(1, 8)]
TCP = ["x", "y", "z", "qw", "qx", "qy", "qz"]


def nd(a: np.ndarray) -> dict[str, Any]:
    """An array the way the bus carries one: shape plus little-endian float64 bytes."""
    a = np.ascontiguousarray(a, dtype="<f8")
    return {"__nd__": [list(a.shape), a.tobytes()]}


def from_nd(d: dict[str, Any]) -> np.ndarray:
    shape, raw = d["__nd__"]
    return np.frombuffer(raw, dtype="<f8").reshape(shape)


def primitive_body(n_basis: int = 100, seed: int = 0) -> dict[str, Any]:
    """A 14-DOF primitive (7 joints + TCP position/quaternion) the size the DMP core makes."""
    rng = np.random.default_rng(seed)
    dofs = JOINTS + TCP
    return {
        "schema": 1,
        "dofs": dofs,
        "groups": {"joint": JOINTS, "task": TCP},
        "n_basis": n_basis,
        "weights": nd(rng.normal(size=(len(dofs), n_basis))),
        "centres": nd(np.exp(-np.linspace(0, 3, n_basis))),
        "widths": nd(np.full(n_basis, 25.0)),
        "y0": nd(rng.normal(size=len(dofs))),
        "goal": nd(rng.normal(size=len(dofs))),
        "normalisation": {"offset": nd(np.zeros(len(dofs))), "scale": nd(np.ones(len(dofs)))},
        "tau": 12.4,
        "alpha_z": 25.0,
        "beta_z": 6.25,
        "alpha_s": 4.0,
        "fit": {"rmse": nd(rng.uniform(0, 0.05, size=len(dofs)))},
        "source_demo": "reach-demo",
    }


def demo_body(n: int = 2000, seed: int = 1) -> dict[str, Any]:
    """A demonstration: t (N,), Y (N, 14), DOF layout and recording metadata."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * 1e-3
    return {
        "schema": 1,
        "t": nd(t),
        "Y": nd(np.cumsum(rng.normal(scale=1e-3, size=(n, 14)), axis=0)),
        "dofs": JOINTS + TCP,
        "groups": {"joint": JOINTS, "task": TCP},
        "rate_hz": 1000.0,
        "mean_tcp_force_n": 6.3,
        "operator": "test",
    }


def task_body() -> dict[str, Any]:
    return load_task(EXAMPLES / "burndy.toml").to_dict()


BODIES = {"primitive": primitive_body, "demo": demo_body, "task": task_body}
