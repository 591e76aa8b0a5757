"""Every page under Streamlit's AppTest on a small workspace: what it shows, and what it says when
something is missing. Expected numbers come from the fixture's constants and rollout specs."""

from __future__ import annotations

import html as html_module
import re
from pathlib import Path
from urllib.parse import parse_qs, urlsplit

import polars as pl
import pytest
from streamlit.testing.v1 import AppTest

import dashboards
from ghost_logs.catalog.catalog import Catalog
from ghost_logs.catalog.splits import load_split
from tests.dashboards.conftest import EXTRA_SPECS, NUM_HUMAN, NUM_TELEOP, ORACLE_SPECS, SPECS

APP = str(Path(dashboards.__file__).with_name("app.py"))
NUM_ROLLOUTS = len(SPECS) + len(EXTRA_SPECS)
NUM_FILES = NUM_TELEOP + NUM_HUMAN + NUM_ROLLOUTS + 1  # + the one deleted after indexing


def run_page(monkeypatch, ws: Path, page: str | None = None, **query: str) -> AppTest:
    monkeypatch.setenv("GHOST_WORKSPACE", str(ws))
    at = AppTest.from_file(APP, default_timeout=60)
    for k, v in query.items():
        at.query_params[k] = v
    if page:
        at.switch_page(f"page_scripts/{page}.py")
    at.run()
    assert not at.exception, [e.value for e in at.exception]
    return at


def texts(elements) -> list[str]:
    return [str(e.value) for e in elements]


def html_links(at: AppTest) -> list[tuple[str, dict[str, list[str]]]]:
    """(text, query) of every link of the page's HTML tables (the failure page's lists)."""
    out = []
    for body in html_bodies(at):
        for href, text in re.findall(r'<a href="([^"]*)">([^<]*)</a>', body):
            out.append((html_module.unescape(text), parse_qs(urlsplit(html_module.unescape(href)).query)))
    return out


def html_frames(at: AppTest) -> list[pl.DataFrame]:
    """Every HTML table of the page as a frame of strings (cell text as shown), read with the
    standard library's parser."""
    from html.parser import HTMLParser

    class Tables(HTMLParser):
        def __init__(self) -> None:
            super().__init__()
            self.tables: list[tuple[list[str], list[list[str]]]] = []
            self.cell: list[str] | None = None

        def handle_starttag(self, tag, attrs):  # noqa: ANN001
            if tag == "table":
                self.tables.append(([], []))
            elif tag == "tr" and self.tables:
                self.tables[-1][1].append([])
            elif tag in ("td", "th"):
                self.cell = []

        def handle_data(self, data):  # noqa: ANN001
            if self.cell is not None:
                self.cell.append(data)

        def handle_endtag(self, tag):  # noqa: ANN001
            if tag in ("td", "th") and self.cell is not None:
                head, rows = self.tables[-1]
                (head if tag == "th" else rows[-1]).append("".join(self.cell))
                self.cell = None

    out = []
    for body in html_bodies(at):
        p = Tables()
        p.feed(body)
        for head, rows in p.tables:
            rows = [r for r in rows if r]
            out.append(pl.DataFrame([dict(zip(head, r, strict=True)) for r in rows], schema=dict.fromkeys(head, pl.Utf8)))
    return out


def html_bodies(at: AppTest) -> list[str]:
    return [e.proto.body for e in at.get("html")]


def attributed_rows(ws: Path) -> list[dict]:
    from ghost_logs.analysis import attribution

    with Catalog(ws) as cat:
        return attribution.attribute(cat, 0.05).to_dicts()


def episode_id(ws: Path, name: str) -> str:
    with Catalog(ws) as cat:
        df = cat.episodes(columns=["episode_id", "path"])
    return df.filter(pl.col("path").str.contains(name, literal=True))["episode_id"][0]


def _facet_rows(chart) -> set[str]:  # noqa: ANN001 - an AppTest element of a Vega-Lite chart
    """The ``group`` values in a chart's datasets (a faceted signals chart's rows; empty for others)."""
    import pyarrow as pa

    out: set[str] = set()
    for ds in chart.proto.datasets:
        table = pa.ipc.open_stream(ds.data.data).read_all()
        if "group" in table.column_names:
            out |= set(table.column("group").to_pylist())
    return out


def frame_of(at: AppTest, caption: str) -> pl.DataFrame:
    """The facet-count table shown under ``caption`` (a static table indexed by the facet's values)."""
    for t in at.table:
        if t.value.index.name == caption:
            return pl.from_pandas(t.value.reset_index())
    raise AssertionError(f"no table with column {caption!r}")


# ------------------------------------------------------------------------ Episodes
def test_the_episode_table_pages_and_a_narrowing_filter_returns_to_page_one(monkeypatch, ws):
    from dashboards.episodes import TABLE_ROWS
    from ghost_logs.testing.catalog import append_synthetic_episodes

    append_synthetic_episodes(ws, 2 * TABLE_ROWS + 7, seed=3)
    with Catalog(ws) as cat:
        rows = cat.episodes(columns=["path", "kind"])
    by_path, total = rows.sort("path")["path"].to_list(), rows.height
    humans = rows.filter(pl.col("kind") == "human").height
    assert humans < TABLE_ROWS
    at = run_page(monkeypatch, ws)
    assert at.dataframe[0].value.shape[0] == TABLE_ROWS
    at.number_input(key="table_page").set_value(3).run()
    last = at.dataframe[0].value
    assert last["path"].tolist() == by_path[2 * TABLE_ROWS:]  # the third page: the rest, by path
    assert f"episodes {2 * TABLE_ROWS + 1:,}–{total:,} of {total:,} (by path)" in " ".join(texts(at.caption))
    at.multiselect(key="facet_kind").set_value(["human"]).run()  # one page left: no page box, page 1
    assert not at.exception and at.dataframe[0].value.shape[0] == humans
    assert not [n for n in at.number_input if n.key == "table_page"]


def test_episodes_counts_and_facets(monkeypatch, ws):
    at = run_page(monkeypatch, ws)
    assert f"{NUM_FILES} episodes" in texts(at.subheader)
    kinds = dict(frame_of(at, "kind").iter_rows())
    assert kinds == {"teleop": NUM_TELEOP + 1, "human": NUM_HUMAN, "rollout": NUM_ROLLOUTS}
    at.multiselect(key="facet_kind").set_value(["human"]).run()
    assert f"{NUM_HUMAN} episodes" in texts(at.subheader)
    outcomes = dict(frame_of(at, "outcome").iter_rows())
    assert outcomes == {"success": NUM_HUMAN}
    assert not at.exception


def test_filters_fold_with_the_list_and_keep_their_values(monkeypatch, ws):
    """With an episode open the list and its filter widgets are not drawn; the filter still narrows
    *Open episode*, the sidebar names it, and showing the list again brings the widget back with
    the value the user set."""
    at = run_page(monkeypatch, ws)
    at.multiselect(key="facet_kind").set_value(["human"]).run()
    assert len(at.selectbox(key="open_episode").options) == NUM_HUMAN + 1  # and "—"
    with Catalog(ws) as cat:
        eps = cat.episodes(columns=["episode_id", "kind"])
    at.selectbox(key="open_episode").set_value(eps.filter(kind="human")["episode_id"][0]).run()
    assert not at.exception
    assert not [m for m in at.sidebar.multiselect if m.key == "facet_kind"]  # folded away
    assert any("Filters: kind active" in c for c in texts(at.sidebar.caption))
    assert f"{NUM_HUMAN} episodes" in texts(at.subheader)  # the filter still narrows the list
    assert len(at.selectbox(key="open_episode").options) == NUM_HUMAN + 1
    # a length range kept from before a re-index that narrowed the catalog's lengths: clamped, no error
    lo, hi = at.session_state["_filters_kept"]["length"]
    at.session_state["_filters_kept"] = {**at.session_state["_filters_kept"], "length": (lo - 50, hi + 50)}
    toggle = next(t for t in at.toggle if t.label.startswith("show the episode list"))
    toggle.set_value(True).run()
    assert not at.exception, [e.value for e in at.exception]
    assert at.multiselect(key="facet_kind").value == ["human"] and at.slider(key="length").value == (lo, hi)
    assert f"{NUM_HUMAN} episodes" in texts(at.subheader)


def test_episode_view_of_a_rollout_opens_at_the_linked_step(monkeypatch, ws):
    spec = next(s for s in SPECS if s.policy == "ghost")
    eid = episode_id(ws, f"rollout-ghost-{spec.task}-{spec.seed}")
    at = run_page(monkeypatch, ws, episode=eid, step="5")
    assert at.slider(key="step").value == 5
    assert any("rollout" in h for h in texts(at.header))
    captions = " ".join(texts(at.caption))
    assert "next sub-goal: grasp at step 10 (gripper)" in captions
    assert f"error {spec.goal_offset_m:.3f} m" in captions and "best component 0.000 m" in captions
    assert len(at.image) == 4  # left and right, colour and depth
    metrics = {m.label: m.value for m in at.metric}
    assert metrics["task steps"] == f"{spec.steps_completed}/{spec.steps_total}"
    at.slider(key="step").set_value(12).run()
    assert "next sub-goal: release at step 20 (gripper)" in " ".join(texts(at.caption))
    at.toggle(key="ov_hm").set_value(True).run()
    assert not at.exception
    at.toggle(key="show_signals").set_value(True).run()  # joints, action, ee pose: one facet per group
    assert not at.exception
    facets = {v for c in at.main if getattr(c, "type", "") == "vega_lite_chart" for v in _facet_rows(c)}
    assert {"end effector, world: position (m)", "end effector, world: rotation (deg)",
            "action: position (m)"} <= facets, facets


def test_episode_without_depth_or_predictions_says_so(monkeypatch, ws):
    at = run_page(monkeypatch, ws, episode=episode_id(ws, "oracle-mug-in-bin-900"))
    assert "This episode has no depth stream on any camera." in texts(at.info)
    assert len(at.image) == 3  # left, right and the wrist camera, colour only
    # a rollout of a method without predictions: sub-goals still (from its gripper), no GMM to draw
    at = run_page(monkeypatch, ws, episode=episode_id(ws, "expert-mug-in-bin-902"), step="3")
    assert "next sub-goal: grasp at step 10 (gripper)" in " ".join(texts(at.caption))
    assert at.toggle(key="ov_gmm").disabled and not at.toggle(key="ov_hm").disabled


def test_deleted_file_missing_workspace_empty_and_unindexed(monkeypatch, ws, empty_ws, tmp_path):
    at = run_page(monkeypatch, ws, episode=episode_id(ws, "deleted.mcap"))
    assert any("was indexed but is gone" in e for e in texts(at.error))
    at = run_page(monkeypatch, tmp_path / "nowhere")
    assert any("does not exist" in e for e in texts(at.error))
    (tmp_path / "bare").mkdir()
    at = run_page(monkeypatch, tmp_path / "bare")
    assert any("no catalog yet" in e and "ghost index" in e for e in texts(at.error))
    at = run_page(monkeypatch, empty_ws)
    assert any("no episodes yet" in i for i in texts(at.info))


def test_annotation_add_move_remove_refreshes_the_catalog(monkeypatch, ws):
    eid = episode_id(ws, "teleop0")
    at = run_page(monkeypatch, ws, episode=eid, step="3")
    assert not [t for t in at.text_input if t.key == "ann_label"]  # behind its switch
    at.toggle(key="show_annotate").set_value(True).run()
    at.text_input(key="ann_label").set_value("touch").run()
    at.button(key="ann_add").click().run()
    assert any("catalog refreshed" in s for s in texts(at.success))

    def annotations() -> list[tuple[int, str]]:
        with Catalog(ws) as cat:
            df = cat.subgoals("episode_id = $id AND source = 'annotation'", {"id": eid})
        return list(zip(df["step"].to_list(), df["label"].to_list(), strict=True))

    assert annotations() == [(3, "touch")]
    at.number_input(key="ann_move").set_value(6).run()
    at.button(key="ann_mv").click().run()
    assert annotations() == [(6, "touch")]
    at.slider(key="step").set_value(6).run()
    at.button(key="ann_rm").click().run()
    assert annotations() == []
    at.button(key="ann_rm").click().run()  # nothing left to remove: the library's one-line error
    assert any("no annotation at step 6" in e for e in texts(at.error))
    assert not at.exception


# ------------------------------------------------------------------------ Splits
def test_split_preview_counts_refusals_and_save(monkeypatch, ws):
    at = run_page(monkeypatch, ws, page="splits")
    assert {m.label: m.value for m in at.metric}["matching episodes"] == str(NUM_FILES)
    at.text_area(key="where").set_value("kind = 'rollout' AND policy = 'ghost'").run()
    ghost = sum(s.policy == "ghost" for s in SPECS)
    metrics = {m.label: m.value for m in at.metric}
    assert metrics["matching episodes"] == str(ghost) and metrics["ok (go into the split)"] == str(ghost)
    at.text_area(key="where").set_value("kind = 'rollout'; DROP TABLE episodes").run()
    assert any("';' is not allowed" in e for e in texts(at.error))
    at.text_area(key="where").set_value("read_text('/etc/passwd') IS NOT NULL").run()
    assert any("read_text() is not allowed" in e for e in texts(at.error))
    at.text_area(key="where").set_value("kind = 'rollout' AND policy = 'ghost'").run()
    at.text_input(key="split_name").set_value("ghost-rollouts")
    at.number_input(key="split_val").set_value(0.5)
    at.button[0].click().run()  # the form's submit button
    assert any(f"saved split ghost-rollouts: {ghost} episodes" in s for s in texts(at.success))
    split = load_split(ws, "ghost-rollouts")
    assert split.data["counts"]["total"] == ghost and split.data["val_frac"] == 0.5
    listed = pl.from_pandas(next(d.value for d in at.dataframe if "stratify" in d.value.columns))
    assert listed.filter(name="ghost-rollouts")["total"].to_list() == [ghost]
    at.button(key="check").click().run()
    assert any(f"all {ghost} episode files unchanged" in s for s in texts(at.success))
    assert not at.exception


# ------------------------------------------------------------------------ Failure analysis
def test_failure_analysis_numbers(monkeypatch, ws):
    at = run_page(monkeypatch, ws, page="failures")
    assert {m.label: m.value for m in at.metric}["rollouts"] == str(NUM_ROLLOUTS)
    tables = html_frames(at)
    table = next(t for t in tables if "success (%)" in t.columns)
    specs = SPECS + EXTRA_SPECS
    for row in table.iter_rows(named=True):
        mine = [s for s in specs if (s.policy, s.task) == (row["policy"], row["task"])]
        want = 100 * sum(s.kstep_success(int(row["k"])) for s in mine) / len(mine)
        assert row["success (%)"].split(" [")[0] == f"{round(want, 1)}", row
    summary = next(t for t in tables if "median_error_m" in t.columns)
    for s in SPECS:
        assert float(summary.filter(policy=s.policy)["median_error_m"][0]) == pytest.approx(s.goal_offset_m, abs=1e-4)
    landing = next(t for t in tables if "median_landing_to_given_m" in t.columns)
    assert set(landing["policy"]) <= {s.policy for s in specs} and landing["grasps"].cast(int).sum() > 0
    attributed = next(t for t in tables if "policy" in t.columns and "bad goal" in t.columns).with_columns(
        pl.col("bad goal", "bad execution", "with oracle").cast(int))
    dp_failures = sum(1 for s in SPECS if s.policy == "dp" and not s.success)
    assert attributed.filter(policy="dp")["bad goal"][0] == dp_failures
    ghost = attributed.filter(policy="ghost").row(0, named=True)  # one oracle failed too, one succeeded
    assert (ghost["bad goal"], ghost["bad execution"], ghost["with oracle"]) == (1, 1, len(ORACLE_SPECS))
    assert any("small n" in w for w in texts(at.warning))
    pairs = [q for label, q in html_links(at) if label == "side by side"]
    oracles = {episode_id(ws, f"rollout-oracle-{o.task}-{o.seed}") for o in ORACLE_SPECS}
    assert {q["compare"][0] for q in pairs} == oracles
    for q in pairs:  # each opens the failed GHOST rollout at its failing step, the oracle beside it
        failed = next(r for r in attributed_rows(ws) if r["episode_id"] == q["episode"][0] and not r["success"])
        assert q["step"] == [str(failed["step"])]
    # the diagnostic charts come on demand, beside the tables always shown
    charts = lambda: sum(getattr(c, "type", "") == "vega_lite_chart" for c in at.main)  # noqa: E731
    before = charts()
    at.toggle(key="goal_charts").set_value(True).run()
    at.toggle(key="landing_charts").set_value(True).run()
    assert not at.exception and charts() >= before + 5, (before, charts())


def test_failure_drill_down_links_to_the_failing_step(monkeypatch, ws):
    at = run_page(monkeypatch, ws, page="failures")
    at.selectbox(key="drill_method").set_value("dp")
    at.selectbox(key="drill_task").set_value("mug-in-bin")
    at.selectbox(key="drill_k").set_value(1).run()
    n = sum(1 for s in SPECS if (s.policy, s.task) == ("dp", "mug-in-bin") and s.steps_completed == 0)
    assert any(c.startswith(f"{n} failed rollouts of dp on mug-in-bin at k = 1;") for c in texts(at.caption))
    table = next(b for b in html_bodies(at) if "<th>failure reason</th>" in b)  # the drill-down's own
    rows = re.findall(r"<tr><td>(<a [^>]*>[^<]*</a>)</td><td>(\d+)</td><td>([^<]*)</td></tr>", table)
    assert len(rows) == n
    spec = next(s for s in SPECS if (s.policy, s.task) == ("dp", "mug-in-bin") and s.steps_completed == 0)
    assert ("10", "missed grasp") in {(step, why) for _, step, why in rows}, rows
    for link, step, _ in rows:  # each opens its rollout at the failing step
        assert parse_qs(urlsplit(html_module.unescape(re.search(r'href="([^"]*)"', link)[1])).query)["step"] == [step]
    assert spec.failure_reason in {why for _, _, why in rows}
    assert not at.exception


def test_failure_page_settings_come_back_from_the_url(monkeypatch, ws):
    """The lists' links load pages anew; the settings live in the URL, so Back (or a shared link)
    returns to the same view; a value that is not an option falls back to the first."""
    at = run_page(monkeypatch, ws, page="failures", drill_method="dp", drill_task="mug-in-bin", drill_k="1",
                  drill_failed="failed", bad_goal_m="0.1", goal_charts="true")
    assert (at.selectbox(key="drill_method").value, at.selectbox(key="drill_task").value,
            at.selectbox(key="drill_k").value) == ("dp", "mug-in-bin", 1)
    assert at.number_input(key="bad_goal_m").value == pytest.approx(0.1) and at.toggle(key="goal_charts").value
    n = sum(1 for s in SPECS if (s.policy, s.task) == ("dp", "mug-in-bin") and s.steps_completed == 0)
    assert any(c.startswith(f"{n} failed rollouts of dp on mug-in-bin at k = 1;") for c in texts(at.caption))
    at = run_page(monkeypatch, ws, page="failures", drill_method="no-such-method")
    assert at.selectbox(key="drill_method").value == at.selectbox(key="drill_method").options[0]


def test_failure_analysis_without_rollouts(monkeypatch, empty_ws):
    at = run_page(monkeypatch, empty_ws, page="failures")
    assert any("No rollout episodes" in i for i in texts(at.info))


# ------------------------------------------------------------------------ Runs
def _charts(at: AppTest) -> list:
    return [e for e in at.main if type(e).__name__ == "UnknownElement" and e.type == "vega_lite_chart"] or \
        at.get("vega_lite_chart")


def test_runs_page_empty_and_with_runs(monkeypatch, empty_ws, tmp_path):
    """Runs written by the real trainer (one finished, one paused halfway), mirrored by the real
    indexer: the page shows each run's status and config as its run folder holds them, and its
    curves as its metrics.parquet holds them."""
    import json

    import pyarrow as pa

    from ghost_logs.catalog.indexer import index_workspace
    from tests.training.train_fixtures import make_workspace, tiny_hi
    from training.trainer import train

    at = run_page(monkeypatch, empty_ws, page="runs")
    assert any("No training runs" in i and "ghost train" in i for i in texts(at.info))

    ws = make_workspace(tmp_path / "trained", robot=2, human=1)
    fast = {"eval_every": 2, "save_every": 2, "log_every": 1, "val_max_samples": 8, "action_eval_batches": 1}
    done = train("hi", "all", ws, steps=2, overrides=tiny_hi().to_dict(), train_overrides=fast, progress=False)
    paused = train("hi", "all", ws, steps=4, overrides=tiny_hi().to_dict(), train_overrides=fast, until=2,
                   progress=False)
    (paused / "metrics.parquet").unlink()  # a run whose curves are gone: the page says so, and shows the rest
    index_workspace(ws)
    on_disk = {r.name: json.loads((r / "config.json").read_text()) for r in (done, paused)}
    assert {k: v["status"] for k, v in on_disk.items()} == {done.name: "finished", paused.name: "paused"}

    at = run_page(monkeypatch, ws, page="runs")
    assert "2 runs" in texts(at.subheader)
    table = pl.from_pandas(at.dataframe[0].value)
    assert dict(zip(table["run_id"], table["status"], strict=True)) == {k: v["status"] for k, v in on_disk.items()}
    assert dict(zip(table["run_id"], table["method"], strict=True)) == {done.name: "hi", paused.name: "hi"}
    for rid, info in on_disk.items():
        assert any(rid in m and info["status"] in m and "split `all`" in m for m in texts(at.markdown)), rid
    shown = [json.loads(j.proto.body) for j in at.json]
    assert sorted(shown, key=lambda d: d["run_id"]) == sorted(on_disk.values(), key=lambda d: d["run_id"])
    assert [w for w in texts(at.warning) if "no readable metrics" in w] == [
        w for w in texts(at.warning) if paused.name in w]
    assert any(paused.name in w for w in texts(at.warning))
    metrics = pl.read_parquet(done / "metrics.parquet")
    ds = _charts(at)[0].proto.datasets[0]
    data = pl.from_arrow(pa.ipc.open_stream(ds.data.data).read_all())  # the chart's own data, as Arrow
    rows = data.filter(pl.col("run_id") == done.name).to_dicts()
    numeric = [c for c, t in metrics.schema.items() if c != "step" and t.is_numeric()]
    expected = {(c, int(s), float(v)) for c in numeric for s, v in zip(metrics["step"], metrics[c], strict=True)
                if v is not None}
    assert {(r["metric"], r["step"], r["value"]) for r in rows} == expected and "loss" in numeric
    diff = pl.from_pandas(next(d.value for d in at.dataframe if "key" in d.value.columns))
    assert "status" in diff["key"].to_list()  # finished vs paused, read from the two run folders
    assert dict(zip(diff["key"], diff[done.name], strict=True))["status"] == '"finished"'
    final = pl.from_pandas(next(d.value for d in at.dataframe if set(d.value.columns) == {"run_id", "metric", "step",
                                                                                          "value"}))
    last = metrics.sort("step").tail(1)
    assert final.filter(run_id=done.name, metric="loss")["step"].to_list() == [int(last["step"][0])]


def test_human_demo_shows_annotated_subgoals_and_confidence(monkeypatch, ws):
    at = run_page(monkeypatch, ws, episode=episode_id(ws, "human0"), step="0")
    assert any(t.startswith("embodiment human-hand · policy —") for t in texts(at.caption))  # under the title
    # write_synthetic_episode stores a human demo's sub-goals as annotations: grasp at its first transition
    assert "next sub-goal: grasp at step 5 (annotation)" in " ".join(texts(at.caption))
    charts = [e for e in at.main if type(e).__name__ == "UnknownElement" and e.type == "vega_lite_chart"] or \
        at.get("vega_lite_chart")
    assert any("keypoint confidence" in c.proto.spec for c in charts)


def test_rrd_export_offers_the_recording_and_writes_nothing_in_the_workspace(monkeypatch, ws):
    before = sorted(p.relative_to(ws) for p in ws.rglob("*"))
    at = run_page(monkeypatch, ws, episode=episode_id(ws, "rollout-ghost-mug-in-bin-100"))
    at.button(key="rrd").click().run()
    assert not at.exception and not at.error
    assert any("rerun rollout-ghost-mug-in-bin-100.rrd" in c for c in texts(at.caption))
    assert sorted(p.relative_to(ws) for p in ws.rglob("*")) == before


# ------------------------------------------------------------------------ doctor findings
def test_episode_view_lists_the_findings_and_draws_them_on_the_timeline(monkeypatch, findings_ws):
    at = run_page(monkeypatch, findings_ws, episode=episode_id(findings_ws, "chatter.mcap"))
    shown = pl.from_pandas(next(d.value for d in at.dataframe if "what to do" in d.value.columns))
    with Catalog(findings_ws) as cat:
        stored = cat.query("findings", "episode_id = $id", {"id": episode_id(findings_ws, "chatter.mcap")})
    assert sorted(shown["rule"]) == sorted(stored["rule"]) and "ROB001" in shown["rule"].to_list()
    rob = stored.filter(rule="ROB001").row(0, named=True)
    assert rob["first_step"] == 5  # the first flip the fixture wrote
    assert shown.filter(rule="ROB001")["steps"].to_list() == [f"5–{rob['last_step']}"]
    import pyarrow as pa

    chart = next(c for c in _charts(at) if "gripper opening" in c.proto.spec)
    data = [pl.from_arrow(pa.ipc.open_stream(d.data.data).read_all()) for d in chart.proto.datasets]
    bands = next(d for d in data if "rule" in d.columns)  # the chart's own data, as Arrow
    assert sorted(bands["rule"]) == sorted(stored["rule"]) and "finding (warn)" in chart.proto.spec
    band = bands.filter(rule="ROB001").row(0, named=True)
    assert (band["x0"], band["x1"]) == (4.5, rob["last_step"] + 0.5) and band["message"] == rob["message"]
    at = run_page(monkeypatch, findings_ws, episode=episode_id(findings_ws, "clean.mcap"))
    assert "doctor: no findings in this episode" in texts(at.caption)
    assert not any("what to do" in d.value.columns for d in at.dataframe)


def test_episodes_page_facet_by_findings(monkeypatch, findings_ws):
    at = run_page(monkeypatch, findings_ws)
    assert dict(frame_of(at, "worst severity").iter_rows()) == {"error": 1, "warn": 1, "clean": 1}

    def paths() -> list[str]:
        table = pl.from_pandas(next(d.value for d in at.dataframe if "quality_score" in d.value.columns))
        return sorted(Path(p).stem for p in table["path"])

    at.multiselect(key="find_sev").set_value(["error"]).run()
    assert "1 episodes" in texts(at.subheader) and paths() == ["fast"]
    at.radio(key="find_having").set_value("without such findings").run()
    assert paths() == ["chatter", "clean"]
    at.multiselect(key="find_sev").set_value([]).run()
    at.multiselect(key="find_rule").set_value(["ROB001"]).run()
    assert paths() == ["clean", "fast"]
    at.radio(key="find_having").set_value("with such findings").run()
    table = pl.from_pandas(next(d.value for d in at.dataframe if "quality_score" in d.value.columns))
    assert Path(table["path"][0]).stem == "chatter" and table.height == 1
    with Catalog(findings_ws) as cat:
        q = cat.query("episode_quality", "episode_id = $id", {"id": table["episode_id"][0]})
    assert (table["worst_severity"][0], table["quality_score"][0]) == ("warn", q["quality_score"][0])
    assert q["quality_score"][0] == pytest.approx(0.9 ** 2)  # two warning rules: ROB001, SUB004
    assert not at.exception
