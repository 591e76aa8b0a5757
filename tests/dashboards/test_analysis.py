"""Failure analysis numbers against the rollout specs they were written from, the bootstrap CI
against a direct computation, the Wilson interval against scipy's."""

from __future__ import annotations

import numpy as np
import polars as pl
import pytest

from ghost_logs.analysis import attribution as T
from ghost_logs.analysis import stats as A
from ghost_logs.catalog.catalog import Catalog
from tests.dashboards.conftest import EXTRA_SPECS, ORACLE_SPECS, SPECS


def direct_bootstrap(x: np.ndarray, n_boot: int, seed: int) -> tuple[float, float]:
    """Resample by resample, percentiles by sorting (float64), no shared code with bootstrap_ci."""
    rng = np.random.default_rng(seed)
    means = sorted(float(np.mean(x[rng.integers(0, len(x), size=len(x))])) for _ in range(n_boot))

    def pct(q: float) -> float:  # numpy's "linear" percentile, by hand
        pos = q / 100 * (n_boot - 1)
        lo = int(np.floor(pos))
        return means[lo] + (means[min(lo + 1, n_boot - 1)] - means[lo]) * (pos - lo)

    return pct(2.5), pct(97.5)


@pytest.mark.parametrize("n,p,seed", [(7, 0.4, 0), (20, 0.9, 3), (51, 0.5, 11)])
def test_bootstrap_ci_matches_a_direct_computation(n, p, seed):
    x = (np.random.default_rng(seed + 100).random(n) < p).astype(float)
    ci = A.bootstrap_ci(x, n_boot=1000, seed=seed)
    lo, hi = direct_bootstrap(x, 1000, seed)
    assert ci.mean_pct == pytest.approx(100 * x.mean())
    assert ci.half_width_pct == pytest.approx(100 * (hi - lo) / 2)
    assert ci.low_pct == pytest.approx(max(0.0, ci.mean_pct - ci.half_width_pct))
    assert ci.high_pct == pytest.approx(min(100.0, ci.mean_pct + ci.half_width_pct))
    assert 0 <= ci.low_pct <= ci.mean_pct <= ci.high_pct <= 100


def test_bootstrap_ci_width_follows_the_binomial_standard_error():
    x = np.r_[np.ones(300), np.zeros(700)]
    ci = A.bootstrap_ci(x, n_boot=2000, seed=0)
    normal_hw = 100 * 1.96 * np.sqrt(0.3 * 0.7 / 1000)
    assert abs(ci.half_width_pct - normal_hw) < 0.15 * normal_hw
    assert A.bootstrap_ci(np.ones(5)).half_width_pct == 0.0
    assert np.isnan(A.bootstrap_ci([]).mean_pct)


@pytest.mark.parametrize("k,n", [(0, 2), (2, 2), (1, 3), (7, 20), (0, 1), (51, 60)])
def test_wilson_interval_matches_scipy(k, n):
    from scipy.stats import binomtest

    want = binomtest(k, n).proportion_ci(confidence_level=0.95, method="wilson")
    got = A.wilson_ci(k, n)
    assert (got.low_pct, got.high_pct) == pytest.approx((100 * want.low, 100 * want.high), abs=1e-9)
    assert got.pct == pytest.approx(100 * k / n) and got.n == n
    assert str(A.wilson_ci(0, 2)).endswith("(n = 2)") and A.wilson_ci(0, 2).high_pct > 50  # 0 of 2 is no certainty
    assert np.isnan(A.wilson_ci(0, 0).pct)


def test_kstep_success_counts_match_the_specs(template_ws):
    with Catalog(template_ws) as cat:
        table = A.kstep_success(cat, by=("policy", "task"))
    specs = SPECS + EXTRA_SPECS
    groups = {(s.policy, s.task) for s in specs}
    assert set(zip(table["policy"], table["task"], strict=True)) == groups
    for row in table.iter_rows(named=True):
        mine = [s for s in specs if (s.policy, s.task) == (row["policy"], row["task"])]
        want = sum(s.kstep_success(row["k"]) for s in mine)
        assert (row["n"], row["successes"]) == (len(mine), want), row
        assert row["mean_pct"] == pytest.approx(100 * want / len(mine))


def test_failure_reasons_and_the_episodes_behind_a_bar(template_ws):
    with Catalog(template_ws) as cat:
        reasons = A.failure_reasons(cat)
        behind = A.episodes_behind(cat, k=1, policy="dp", task="mug-in-bin")
    dp = {r["failure_reason"]: r["count"] for r in reasons.filter(policy="dp").iter_rows(named=True)}
    want: dict[str, int] = {}
    for s in SPECS:
        if s.policy == "dp" and not s.success:
            want[s.failure_reason] = want.get(s.failure_reason, 0) + 1
    assert dp == want
    seeds_failing_step1 = [s for s in SPECS if s.policy == "dp" and s.task == "mug-in-bin" and s.steps_completed == 0]
    assert behind.height == len(seeds_failing_step1)
    assert behind["failing_step"].to_list() == [10] * behind.height  # the grasp sub-goal's step (24-step rollouts)


def test_failure_reasons_of_one_kind_count_together():
    """The simulator's reasons carry measured numbers (sim/checks.py, sim/env.py): one kind of failure
    is one bar, whatever its numbers; names (props, tasks) stay."""
    got = pl.DataFrame({"r": [
        "not over the toy_table: [0.069, 0.329] m off centre, limit [0.093, 0.083]",
        "not over the toy_table: [0.11, 0.031] m off centre, limit [0.092, 0.082]",
        "not resting on the toy_table's surface: bottom at 0.091 m, surface at 0.070 m",
        "the red_mug fell off the table", "the mug2 fell", "offset -1.5e-3 m", "x=3.5", "v1.2 build",
        "off by 0.5m", "at (0.1,0.2)", "t=+2E-3s, 7 tries"]}).select(
        A.reason_kind(pl.col("r"))).to_series().to_list()
    assert got == ["not over the toy_table: […] m off centre, limit […]"] * 2 + [
        "not resting on the toy_table's surface: bottom at … m, surface at … m", "the red_mug fell off the table",
        "the mug2 fell", "offset … m", "x=…", "v1.2 build", "off by …m", "at (…,…)", "t=…s, … tries"]


def test_goal_errors_are_the_specs_offsets(template_ws):
    with Catalog(template_ws) as cat:
        errors = A.goal_errors(cat)
    offsets = {s.policy: s.goal_offset_m for s in SPECS}
    for policy, off in offsets.items():
        e = errors.filter(policy=policy)
        assert e.height > 0
        for col in ("mean_error_m", "error_base_m", "error_center_m", "chosen_component_error_m"):
            assert np.allclose(e[col].to_numpy(), off, atol=1e-6), (policy, col)
        assert np.allclose(e["best_component_error_m"].to_numpy(), 0.0, atol=1e-6)
    long = A.goal_errors_long(errors)
    assert long.height == 4 * errors.height and set(long["keypoint"]) == set(A.KEYPOINT_NAMES)


def test_attribution_puts_the_same_scenes_oracle_first(template_ws):
    """GHOST's failures have the oracle (same task, seed and π_lo) beside them: where the oracle
    failed too it is bad execution, where it succeeded a bad goal — whatever the 1 cm error says.
    DP has no oracle: its 8 cm goals exceed the 5 cm default; with a 10 cm threshold they do not."""
    with Catalog(template_ws) as cat:
        attributed = T.attribute(cat)
        loose = T.attribute(cat, bad_goal_m=0.10)
    failed = attributed.filter(~attributed["success"])
    oracles = {(o.task, o.seed): o for o in ORACLE_SPECS}
    ghost = failed.filter(policy="ghost")
    assert ghost.height == len(oracles)
    for r in ghost.iter_rows(named=True):
        o = oracles[(r["task"], r["seed"])]
        assert r["oracle_path"].endswith(f"rollout-oracle-{o.task}-{o.seed}.mcap")
        assert r["oracle_success"] == o.kstep_success(r["subgoal_index"] + 1)
        assert r["attribution"] == ("bad goal" if r["oracle_success"] else "bad execution")
    assert set(ghost["attribution"]) == {"bad goal", "bad execution"}  # one of each in the fixture
    dp = failed.filter(policy="dp")
    assert dp["oracle_path"].null_count() == dp.height and set(dp["attribution"]) == {"bad goal"}
    assert set(dp["precision_source"]) == {"default"} and set(dp["precision_m"]) == {A.BAD_GOAL_M}
    assert set(loose.filter(policy="dp", success=False)["attribution"]) == {"bad execution"}
    counts = T.attribution_counts(attributed).filter(policy="ghost").row(0, named=True)
    assert (counts["failed steps"], counts["bad goal"], counts["with oracle"]) == (2, 1, 2)
    assert counts["bad goal % [95% Wilson]"] == "50 [9, 91]"  # Wilson 1 of 2: 9.5 %..90.5 %


def test_required_precision_reads_the_goal_noise_curve():
    import polars as pl

    curve = pl.DataFrame({"task": ["t"] * 4 + ["u"], "lo": ["a"] * 4 + ["a"],
                          "goal_noise_m": [0.0, 0.01, 0.02, 0.04, 0.0], "pct": [80.0, 72.0, 60.0, 20.0, 50.0]})
    got = T.required_precision(curve, keep=0.8)
    assert got.to_dicts() == [{"task": "t", "lo": "a", "precision_m": 0.01}]  # 72 >= 0.8 * 80 > 60; u: no noise
    assert T.checkpoint_roles("hi=a@2,lo=b@3") == {"hi": "a@2", "lo": "b@3"} and T.checkpoint_roles("run-x/7") == {}


def test_time_to_subgoal_is_the_subgoal_step_minus_the_prediction_step(template_ws):
    """Rollout files record no sub-goals (but 901's): the catalog derives the gripper ones from the
    recorded gripper state, at the spec's grasp and release steps, and never twice."""
    with Catalog(template_ws) as cat:
        errors = A.goal_errors(cat)
        sg = cat.subgoals("source = 'gripper'", columns=["episode_id", "index", "origin"])
    grasp_step, release_step = 10, 20  # synthetic_trajectory's transitions for 24 steps
    want = [((grasp_step if i == 0 else release_step) - s) / 15.0
            for s, i in zip(errors["step"], errors["subgoal_index"], strict=True)]
    assert errors.height and np.allclose(errors["time_to_subgoal_s"].to_numpy(), want)
    assert sg.unique(["episode_id", "index"]).height == sg.height
    assert set(sg["origin"]) == {"trajectory", "file"}


def test_config_diff_lists_only_what_differs_and_final_values_are_the_last_step():
    import polars as pl

    from ghost_logs.analysis import browse

    a = {"model": {"lr": 0.001, "layers": 2}, "split": "s", "only_a": True}
    b = {"model": {"lr": 0.0003, "layers": 2}, "split": "s"}
    diff = browse.config_diff({"a": a, "b": b})
    assert diff.to_dicts() == [{"key": "model.lr", "a": "0.001", "b": "0.0003"},
                               {"key": "only_a", "a": "true", "b": "–"}]
    assert browse.config_diff({"a": a, "b": dict(a)}).height == 0
    m = pl.DataFrame({"run_id": ["a", "a", "a", "b"], "metric": ["loss", "loss", "val", "loss"],
                      "step": [2, 10, 5, 3], "value": [1.0, 0.5, 0.7, None]})
    assert browse.final_values(m).to_dicts() == [{"run_id": "a", "metric": "loss", "step": 10, "value": 0.5},
                                                 {"run_id": "a", "metric": "val", "step": 5, "value": 0.7}]


def test_a_failed_step_opens_where_its_gripper_tried_it():
    from ghost_logs.analysis.stats import _attempt_step

    attempts = [(10, "grasp"), (14, "release"), (17, "grasp"), (23, "final")]
    assert _attempt_step(attempts, "grasp", 23) == 17  # the last close before the runner's end-of-rollout outcome
    assert _attempt_step(attempts, "grasp", 12) == 10
    assert _attempt_step(attempts, "place", 23) == 23  # no sub-goal of that label: the outcome's own step


def test_grasp_landings_match_a_direct_computation(template_ws):
    """Each gripper close against the goal in force (the latest prediction at or before it): the
    distances recomputed step by step from the catalog's raw rows in float64."""
    from ghost_logs.analysis.grasps import CENTRE, grasp_landings

    with Catalog(template_ws) as cat:
        got = grasp_landings(cat)
        steps = cat.steps(A._IN_ROLLOUTS, columns=["episode_id", "step", "gripper_closed", "keypoints_m"])
        gp = cat.goal_predictions(f"{A._IN_ROLLOUTS} AND target_m IS NOT NULL",
                                  columns=["episode_id", "step", "sampled_m", "target_m"])
    want = {}
    preds: dict[str, list] = {}
    for r in gp.sort("step").iter_rows(named=True):
        preds.setdefault(r["episode_id"], []).append(r)
    prev: dict[str, bool] = {}
    for r in steps.sort("episode_id", "step").iter_rows(named=True):
        closing = r["gripper_closed"] and not prev.get(r["episode_id"], False)
        prev[r["episode_id"]] = bool(r["gripper_closed"])
        before = [p for p in preds.get(r["episode_id"], []) if p["step"] <= r["step"]]
        if not closing or not before:
            continue
        land = np.asarray(r["keypoints_m"], dtype=np.float64)[CENTRE]
        g = np.asarray(before[-1]["sampled_m"], dtype=np.float64)[CENTRE]
        t = np.asarray(before[-1]["target_m"], dtype=np.float64)[CENTRE]
        want[(r["episode_id"], r["step"])] = (np.linalg.norm(land - g), np.linalg.norm(g - t), np.linalg.norm(land - t))
    assert len(want) > 0 and got.height == len(want)
    for r in got.iter_rows(named=True):
        assert (r["landing_to_given_m"], r["given_to_true_m"], r["landing_to_true_m"]) == pytest.approx(
            want[(r["episode_id"], r["step"])], abs=1e-12)
    # an oracle is given the true goal (a goal-noise one a displaced goal); GHOST's fixtures an offset one
    assert (got.filter(policy="oracle")["given_to_true_m"] < 1e-9).any()
    assert (got.filter(policy="ghost")["given_to_true_m"] > 1e-3).any()


def test_runs_panels_carry_units_and_keep_each_methods_objective_apart():
    from ghost_logs.analysis.browse import metric_panels, metric_unit

    assert [metric_unit(m) for m in ("val_grasp_err_m", "val_action_rot_err_deg", "samples_per_s", "lr", "loss",
                                     "train_nll")] == ["m", "degrees", "per second", "learning rate", "objective",
                                                       "objective"]
    rows = pl.DataFrame({"run_id": ["h", "d", "h", "d", "h"], "metric": ["loss", "loss", "lr", "lr", "val_grasp_err_m"],
                         "step": [1, 1, 1, 1, 1], "value": [12.0, 0.2, 1e-3, 1e-3, 0.02]})
    panels = metric_panels(rows, {"h": "hi", "d": "dp"})["panel"].to_list()
    assert panels == ["loss (objective, hi)", "loss (objective, dp)", "lr (learning rate)", "lr (learning rate)",
                      "val_grasp_err_m (m)"]
