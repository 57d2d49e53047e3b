"""The report scripts of demos/ regenerate their tables and plots (small versions here)."""
import importlib.util
import json

import numpy as np
import pytest

from conftest import REPO


def load(name):
    spec = importlib.util.spec_from_file_location(name, REPO / "demos" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.slow
def test_compare_models(tmp_path):
    # the report's properties on 500 cells (the report itself runs the delivered 1000, which are
    # within 0.2% of 4000: docs/verification.md, "The interpolated model, refined")
    cells = 500
    rows = {r["model"]: r for r in load("compare_models").main(tmp_path, cells=cells)}
    for f in ("compare.csv", "compare.json", "compare.png"):
        assert (tmp_path / f).is_file()
    sat = rows["saturated"]
    L, eta, R0 = 1000.0, 0.1, 10.0
    # the saturated heap relaxes everywhere and all grains leave: ∫Q dt = R0 L + ηL²/2
    assert sat["front_stop"] == L
    assert sat["outflow_total"] == pytest.approx(R0 * L + 0.5 * eta * L * L, rel=1e-6)
    inter = [rows[f"interpolated xi'={x:g}"] for x in (1.0, 3.0, 10.0)]
    # a larger saturation length means weaker erosion: a lower crest, less outflow, an earlier stop
    assert sat["R_max"] > inter[0]["R_max"] > inter[1]["R_max"] > inter[2]["R_max"]
    assert inter[2]["outflow_total"] < inter[1]["outflow_total"] < sat["outflow_total"]
    assert inter[2]["front_stop"] < inter[1]["front_stop"] < inter[0]["front_stop"] < L
    # the exact edge bounds the stop: x is eroded to θ_n only while x < L − Γd·t, and at most
    # by v_uh·η per unit time, so x_stop ≤ L v_uh/(v_uh + Γd) = 750 (one cell of slack; on 1000 cells
    # the lagging edge without the dead zone gave 751 for ξ' = 3 and 999 for ξ' = 1)
    for r in inter:
        assert r["front_stop"] <= 750.0 + L / cells, r
        assert r["verdict"] == "resolved", r
    # the top is hardly eroded (its cell dies at t = h/(Γd)): the mean slope above the stop is
    # ηL/(L − x_stop) up to that (measured −0.1% … −0.01%), steeper than θ_max
    for r in inter:
        assert r["mean_slope_above_front"] == pytest.approx(eta * L / (L - r["front_stop"]), rel=0.01), r
        assert r["mean_slope_above_front"] > eta
    for r in rows.values():
        assert abs(r["mass_balance"]) <= 1e-10 and r["R_min"] >= -1e-12


def test_seed_figures(tmp_path):
    rows = load("seed_figures").main(tmp_path)
    assert (tmp_path / "seed_figures.png").is_file()
    assert {r["figure"] for r in rows} == {"4b", "5b", "6b", "7"}
    assert max(r["rel_l1_R"] for r in rows if r["rel_l1_R"] is not None) <= 0.01
    assert max(r["linf_R"] for r in rows if r["figure"] == "7") <= 0.01      # outflow error / peak


def test_scaling_small(tmp_path, monkeypatch):
    mod = load("scaling")
    monkeypatch.setattr(mod, "LENGTHS", (1e3, 1e4, 3e4))
    fits = mod.main(tmp_path, cells=300)
    data = json.loads((tmp_path / "scaling.json").read_text())
    assert (tmp_path / "scaling.png").is_file() and len(data["runs"]) == 9
    for alpha, f in fits.items():
        assert f["max_rel_err_fe"] <= 0.01
        assert f["fe_exponent_top_decade"] == pytest.approx(f["exact_exponent_top_decade"], abs=0.01)
        # at large L the exact exponent approaches the seed's 1/(α+1) from above
        assert f["seed_exponent"] - 1e-9 <= f["exact_exponent_top_decade"] <= f["seed_exponent"] + 0.03
    assert np.isclose(fits["0"]["exact_exponent_top_decade"], 1.0)


def test_the_2d_stage_profile_times_the_real_stage(tmp_path):
    """benchmarks/table_profile.py cuts TableScheme.rates into parts: called in turn they give its
    dh/dt and dR/dt bit for bit (DG-P0 and DG-P1), and the report has a row per part and degree."""
    spec = importlib.util.spec_from_file_location("table_profile", REPO / "benchmarks" / "table_profile.py")
    prof = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(prof)
    for assembler in ("dolfinx", "fused"):
        for degree in (0, 1):
            surf, h, R, dh, dR, q = prof.build(1500, degree, assembler=assembler)
            surf.rates(0.0, h, R, dh, dR, q)
            dh2, dR2 = np.full_like(dh, np.nan), np.full_like(dR, np.nan)
            prof.stage_by_parts(surf, h, R, dh2, dR2)
            assert np.array_equal(dh, dh2) and np.array_equal(dR, dR2)
            assert np.any(dh != 0) and np.any(dR != 0)
    rows = prof.main(["--out", str(tmp_path), "--triangles", "1500", "--rounds", "1", "--calls", "1"])
    for f in ("table_profile.csv", "table_profile.json", "table_profile.png"):
        assert (tmp_path / f).is_file()
    names = {(r["assembler"], r["degree"], r["part"]) for r in rows}
    common = {"load", "direction", "exchange", "transport", "stage"}
    dolfinx = common | {"inverse mass", "outflow"}
    assert names == ({("dolfinx", 0, p) for p in dolfinx} | {("dolfinx", 1, p) for p in dolfinx | {"limiter"}}
                     | {("fused", 0, p) for p in common} | {("fused", 1, p) for p in common | {"limiter"}})


def test_table_stage_cost_times_three_stages_of_one_operator():
    """benchmarks/table_stage_cost.py: the hand-written loop (benchmarks/table_reference.py), fem's
    fused stage and DOLFINx's assembler give the same dh/dt, dR/dt and outflow (to 1e-12) before
    any is timed, on a small disc; a ratio is reported."""
    spec = importlib.util.spec_from_file_location("table_stage_cost", REPO / "benchmarks" / "table_stage_cost.py")
    cost = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(cost)
    run = cost.one_run(1500, rounds=1, calls=1)
    assert run["degrees"] == {"cell": 7, "exterior_facet": 8, "interior_facet": 8}
    assert set(run["check"]) == {"fem", "dolfinx", "hand-written"}
    for name, check in run["check"].items():
        assert max(check.values()) <= 1e-12, (name, check)
    assert run["check"]["hand-written"]["dR"] > 0.0          # computed apart, not a copy of fem's rates
    assert run["ratio"] > 0 and all(len(t) == 1 for t in run["times"].values())


def test_the_finite_volume_stage_and_its_one_loop_agree_bitwise():
    """benchmarks/table_fv_stage.py: fem's default stage (TableScheme.rates, the finite volume) and the same
    kernels in one numba function give the same dh/dt and dR/dt bit for bit before either is timed (it
    exits otherwise); every part is timed."""
    spec = importlib.util.spec_from_file_location("table_fv_stage", REPO / "benchmarks" / "table_fv_stage.py")
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    run = bench.one_run(1500, rounds=1, calls=1)
    assert set(run["times"]) == {"fem", "one loop", "heap (gradients, descent, exchange)", "layer gradients",
                                 "layer fluxes"}
    assert run["ratio"] > 0 and all(len(t) == 1 and t[0] > 0 for t in run["times"].values())


def test_the_fitted_stage_benchmark_times_both_hamiltonians():
    """benchmarks/table_fitted_stage.py: one row per Hamiltonian at a size, each timed, and the fitted
    scheme's set-up (its least-squares fits) counted."""
    spec = importlib.util.spec_from_file_location("table_fitted_stage", REPO / "benchmarks" / "table_fitted_stage.py")
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    rows = bench.measure(1500, rounds=1, calls=1)
    assert [r["hamiltonian"] for r in rows] == ["corrected", "fitted"]
    assert all(r["ns_per_triangle"] > 0 and r["setup_s"] > 0 for r in rows) and rows[0]["triangles"] > 1000


def test_the_native_stage_benchmark_runs_both_callbacks_side_by_side():
    """benchmarks/table_native_rhs.py: a row per case with both callbacks timed, the native one used
    and bitwise the Python one's fields (it stops otherwise)."""
    spec = importlib.util.spec_from_file_location("table_native_rhs", REPO / "benchmarks" / "table_native_rhs.py")
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    row = bench.measure("strip30", 4.76, "fitted", 1)
    assert row["native_s"] > 0 and row["python_s"] > 0 and row["steps"] > 10 and row["triangles"] > 100
    assert row["min"] <= row["native_over_python"] <= row["max"]


def test_the_steady_benchmark_compares_the_equilibria():
    """benchmarks/table_steady.py: the time-stepped finite volume and the steady solve of one table, their
    evaluations and solve times side by side, and the steady equilibrium against the time-stepped one."""
    spec = importlib.util.spec_from_file_location("table_steady", REPO / "benchmarks" / "table_steady.py")
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    rows, ratio = bench.measure("lshape", 30.0, 1, False)
    fv, steady = rows
    assert fv["kind"] == "fv" and steady["kind"] == "steady" and fv["triangles"] == steady["triangles"] > 100
    assert fv["stage_evaluations"] > 5 * steady["stage_evaluations"] > 0 and ratio["evaluations_fv_over_steady"] > 5
    assert steady["outflow_rate_rel_max"] <= 1e-3 and steady["dh_rel_l1"] <= 1e-4, steady
    assert len(ratio["history"]) == steady["steps"] + 1 and ratio["history"][-1][1] <= 1e-4


def _bench(name):
    spec = importlib.util.spec_from_file_location(name, REPO / "benchmarks" / f"{name}.py")
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    return bench


def test_the_strip_error_splits_into_its_parts_along_and_across():
    """benchmarks/table_error_parts.py: on the strip an error constant in each bin along it is all "along",
    one with zero mean in every bin all "across" and in the tenth of the width where it lies, and the two
    parts bound any error."""
    from fem.reports.convergence import TableReference
    from fem.table import scene as table_scene

    bench = _bench("table_error_parts")
    ref = TableReference(table_scene.load(REPO / "runs" / "strip30.toml"))
    rng = np.random.default_rng(3)
    n, cells = 4000, 40
    x, y = rng.uniform(0.0, ref.L, n), rng.uniform(-5.0, 5.0, n)         # the strip's own coordinates
    P = np.stack([y, x - 0.5 * ref.L], axis=1) @ ref.back                  # back to the table's
    w = rng.uniform(0.5, 1.5, n)
    exact = ref.R(P, ref.i1)
    norm = np.sum(w * np.abs(exact))
    b = np.clip((x / ref.L * cells).astype(int), 0, cells - 1)             # the benchmark's bins along the strip
    bump = 0.01 * np.sin((b + 0.5) / cells * ref.L / 7.0)                  # constant in each bin
    along = bench.strip_parts(ref, P, w, exact + bump, ref.i1, cells)
    assert along["across"] < 1e-14 and abs(along["along"] - along["rel_l1_R"]) < 1e-14
    assert abs(along["rel_l1_R"] - np.sum(w * np.abs(bump)) / norm) < 1e-14
    wall = np.where(y > 4.0, 0.01, 0.0)                                    # at one wall, less its bin means
    wall -= (np.bincount(b, w * wall, cells) / np.bincount(b, w, cells))[b]
    across = bench.strip_parts(ref, P, w, exact + wall, ref.i1, cells)
    assert across["along"] < 1e-14 and abs(across["across"] - across["rel_l1_R"]) < 1e-14
    assert across["parts"][-1] > 4 * max(across["parts"][:-1])
    both = bench.strip_parts(ref, P, w, exact + 0.01 * np.sin(x / 7.0) + wall, ref.i1, cells)   # any error
    assert both["rel_l1_R"] <= both["along"] + both["across"] + 1e-15


def test_the_scenes_benchmark_runs_a_scene_both_ways():
    """benchmarks/table_scenes.py: a delivered scene with the native stage and petsc4py's callback, the same
    steps, evaluations and last fields (it stops otherwise), both timed, its balance and R ≥ 0."""
    bench = _bench("table_scenes")
    row = bench.measure("seeded_cone", 1)
    assert row["rhs"] == "native" and row["steps"] > 100 and row["min_R"] >= 0 and row["triangles"] > 1000
    assert row["native_median_s"] > 0 and row["python_median_s"] > 0 and abs(row["mass_balance"]) < 1e-10
