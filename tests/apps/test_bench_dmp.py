"""The benchmark script runs end to end and prints figures (it asserts nothing itself)."""

from __future__ import annotations

import json

from cdmp.apps import bench_dmp
from cdmp.apps.bench_demos import hand_2d, sim_guided


def test_json_has_the_promised_keys(capsys, monkeypatch):
    full = bench_dmp.demo_thesis
    monkeypatch.setattr(bench_dmp, "demo_thesis", lambda: full(n=1351))  # keep the test fast
    monkeypatch.setattr(bench_dmp, "recorded_demos", lambda: [
        hand_2d(1), sim_guided(1, duration=1.0, pause=0.2)])
    assert bench_dmp.main(["--json", "--repeat", "1", "--steps", "20"]) == 0
    out = json.loads(capsys.readouterr().out)
    for key in ("learn_ms_2d", "rmse_2d", "learn_ms_thesis", "learn_ms_2d_cold",
                "learn_ms_thesis_cold"):
        assert set(out[key]) == {"ours", "movement_primitives"}
        assert out[key]["ours"] > 0.0
    assert out["step_us_7"] > 0.0 and out["step_us_14"] > 0.0
    assert out["step_steps"] == 20
    assert set(out["cases"]) == {"hand 2-D #1", "sim hand-guided 14-DOF #1"}
    for case in out["cases"].values():
        for key in ("learn_ms", "learn_ms_cold", "rmse"):
            assert case[key]["ours"] > 0.0
        assert case["rmse"]["ours"] < 1e-2


def test_table_is_printed():
    r = {"learn_ms_2d": {"ours": 0.5, "movement_primitives": 5.0},
         "rmse_2d": {"ours": 1e-3, "movement_primitives": 2e-3},
         "learn_ms_thesis": {"ours": 3.0, "movement_primitives": None},
         "learn_ms_2d_cold": {"ours": 0.8, "movement_primitives": 6.0},
         "learn_ms_thesis_cold": {"ours": 4.0, "movement_primitives": None},
         "rmse_thesis": {"ours": 1e-4, "movement_primitives": None},
         "step_us_7": 8.0, "step_us_14": 12.0, "step_us_movement_primitives": None,
         "movement_primitives_available": False}
    table = bench_dmp.format_table(r)
    assert "10.0x" in table and "7.5x" in table and "2.0x lower" in table
    assert "not installed" in table
