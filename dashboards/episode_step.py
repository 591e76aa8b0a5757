"""The episode view's step fragment: slider and playback, the URL's step, every camera at the step
(and a second episode beside it), the timeline and signals with the step cursor, annotations.

Moving the slider reruns only this fragment. The slider is bound to the URL's ``step``
(``?episode=<id>&step=<k>``; Streamlit drops it at step 0), so the URL follows it, and a step typed
or linked into the URL moves it, as does a click on a timeline.
"""

from __future__ import annotations

import time

import polars as pl
import streamlit as st

from dashboards import charts, frames, player
from ghost_logs.analysis.episode_view import EpisodeView, Overlays
from ghost_logs.errors import GhostError
from ghost_logs.storage import name_of

LEGEND = ("dots = keypoints (base red, left tip green, right tip blue, centre yellow), magenta = next sub-goal, "
          "orange = sampled goal, cyan = true goal, white rings = GMM components (size = weight)")


def _clicked_step() -> None:
    """A point clicked on a timeline (its selection, kept under the chart's key) moves the slider."""
    for key in ("timeline", "goal_timeline"):
        picked = ((st.session_state.get(key) or {}).get("selection") or {}).get("t") or []
        jump = int(picked[0]["step"]) if picked and picked[0].get("step") is not None else None
        if jump is not None and st.session_state.get(f"_jump_{key}") != jump:
            st.session_state[f"_jump_{key}"] = jump
            st.session_state["step"] = jump


def step_controls(view: EpisodeView) -> int:
    n = view.num_steps
    _clicked_step()
    if st.session_state.get("step", 0) >= n:
        st.session_state["step"] = 0
    c1, c2 = st.columns([6, 1])
    with c2:
        playing = st.toggle("play", key="playing", help="space: play/pause · ←/→: one step")
    # paused after playing: stay at the step the player had reached
    resumed = player.resume_step(st.session_state, view.episode_id, playing, n, time.monotonic())
    if resumed is not None:
        st.session_state["step"] = resumed
    with c1:
        # bound to the URL's ``step``: the browser updates the URL as the slider moves (one history
        # entry per move), and a linked, reloaded or Back-navigated URL sets the slider
        return st.slider("step", 0, max(n - 1, 1), key="step", disabled=n < 2, bind="query-params")


def overlay_toggles(view: EpisodeView) -> Overlays:
    """The overlay switches; one with nothing to draw in this episode is disabled and says why."""
    has_sg = view.subgoals.height > 0
    has_goals = view.goals.height > 0
    why_sg = None if has_sg else "this episode has no sub-goals"
    why_gmm = None if has_goals else ("this method logs no goal predictions" if view.is_rollout
                                      else "only rollouts of a goal-predicting method have predictions")
    c = st.columns(4)
    return Overlays(
        keypoints=c[0].toggle("keypoints", True, key="ov_kp"),
        subgoal=c[1].toggle("next sub-goal", has_sg, key="ov_sg", disabled=not has_sg, help=why_sg) and has_sg,
        heatmap=c[2].toggle("goal heatmaps", False, key="ov_hm", disabled=not has_sg, help=why_sg) and has_sg,
        gmm=c[3].toggle("GMM prediction", has_goals, key="ov_gmm", disabled=not has_goals, help=why_gmm) and has_goals)


def show_step(view: EpisodeView, step: int, ov: Overlays, title: str | None = None) -> None:
    try:
        frames = view.frames(step, ov)
    except GhostError as exc:
        st.error(str(exc))
        return
    nxt = view.next_subgoal(step)
    tl = view.timeline()
    t_s = float(tl["time_s"][step]) if step < tl.height else 0.0
    target = "none" if nxt is None else f"{nxt['label']} at step {nxt['step']} ({nxt['source']})"
    st.caption(f"{title + ' · ' if title else ''}step {step} · t = {t_s:.2f} s · next sub-goal: {target}")
    if frames:
        for col, f in zip(st.columns(len(frames)), frames, strict=True):
            with col:
                st.image(f.rgb, caption=f"{f.camera} (colour)", width="stretch", output_format="JPEG")
                if f.depth_rgb is not None:
                    st.image(f.depth_rgb, caption=f"{f.camera} depth {f.depth_range_mm[0]}–{f.depth_range_mm[1]} mm",
                             width="stretch", output_format="JPEG")
                for note in f.notes:
                    st.caption(note)
    g = view.goal_at(step) if view.is_rollout and view.goals.height else None
    if g is not None:
        st.caption(f"goal prediction in force: made at step {g['step']} for sub-goal {g['subgoal_index']}: error "
                   f"{_m(g['mean_error_m'])} m (best component {_m(g['best_component_error_m'])} m), "
                   f"{g['num_components']} components, weights {[round(w, 3) for w in g['weights']]}")


def _m(x: float | None) -> str:
    return "n/a" if x is None else f"{x:.3f}"


def _spec(view: EpisodeView, name: str, build) -> dict:  # noqa: ANN001 - build: () -> alt chart
    """The chart's Vega-Lite dict, built once per episode view (Altair's build and validation cost
    tens of ms a chart); a slider move only moves its cursor (:func:`charts.at_step`)."""
    specs = view.__dict__.setdefault("_chart_specs", {})
    if name not in specs:
        specs[name] = build().to_dict()
    return specs[name]


def plots(view: EpisodeView, step: int) -> None:
    """Timeline, goal error and signals, each with the step cursor; a click picks the step."""
    tl = _spec(view, "timeline", lambda: charts.timeline(view.timeline(), view.subgoals, view.outcomes,
                                                        confidence=view.row["kind"] == "human", step=0,
                                                        findings=view.findings))
    st.vega_lite_chart(charts.at_step(tl, step), width="stretch", on_select="rerun", key="timeline")
    st.caption("click a point of the timeline to show that step")
    if view.is_rollout and view.goals.height:
        ge = _spec(view, "goal_error", lambda: charts.goal_error_over_time(view.goal_error_timeline(),
                                                                           view.num_steps, 0))
        st.vega_lite_chart(charts.at_step(ge, step), width="stretch")
    if st.toggle("signals: joints, commanded action, end-effector pose, grasp centre", key="show_signals"):
        sig = view.signals()
        if sig.height:
            spec = _spec(view, "signals", lambda: charts.signals(sig, view.num_steps, 0))
            st.vega_lite_chart(charts.at_step(spec, step), width="stretch")
        else:
            st.caption("no action or keypoints logged")


def compare(view: EpisodeView, other: EpisodeView, step: int, ov: Overlays) -> None:
    """The second episode beside the first, at the same step or at the same point of the same sub-goal."""
    mode = st.radio("align the second episode", ["same step", "same sub-goal"], key="cmp_mode", horizontal=True)
    at = other.same_subgoal_step(view, step) if mode == "same sub-goal" else min(step, other.num_steps - 1)
    show_step(other, at, ov, title=f"{other.row['policy'] or other.row['kind']} · {name_of(other.path)}")


def annotation_tools(ws, view: EpisodeView, step: int, refresh) -> None:  # noqa: ANN001
    from ghost_logs.catalog.annotations import annotate
    from ghost_logs.catalog.indexer import index_workspace

    # behind a switch: its seven widgets would otherwise be re-sent with every slider step
    if not st.toggle("annotate sub-goals", key="show_annotate", help="add, move or remove a sub-goal annotation "
                     "at the current step (written to the episode's sidecar, the catalog refreshed)"):
        return
    with st.container(border=True):
        ann = view.subgoals.filter(pl.col("source") == "annotation").select("index", "step", "label", "origin")
        st.dataframe(ann, hide_index=True) if ann.height else st.caption("no annotations yet")
        label = st.text_input("label", key="ann_label", placeholder="e.g. grasp")
        if st.session_state.get("_ann_step") != step:  # the box follows the current step
            st.session_state["_ann_step"] = step
            st.session_state["ann_move"] = step
        move_to = st.number_input("move to step", 0, max(view.num_steps - 1, 0), key="ann_move")
        b1, b2, b3 = st.columns(3)
        action = None
        if b1.button(f"add at step {step}", key="ann_add"):
            action = {"label": label}
        if b2.button(f"move step {step} → {int(move_to)}", key="ann_mv"):
            action = {"move_to": int(move_to), "label": label or None}
        if b3.button(f"remove at step {step}", key="ann_rm"):
            action = {"remove": True}
        if action is not None:
            try:
                side = annotate(view.path, step, annotator="dashboard", workspace=ws, **action)
                index_workspace(ws)  # the catalog re-reads this episode's sub-goals
                refresh()
                st.session_state["ann_done"] = f"saved {name_of(side)}; catalog refreshed"
                st.rerun()
            except GhostError as exc:
                st.error(str(exc))
        if msg := st.session_state.pop("ann_done", None):
            st.success(msg)


@st.fragment
def step_view(ws, view: EpisodeView, other: EpisodeView | None, refresh) -> None:  # noqa: ANN001
    """Everything that depends on the step: moving the slider reruns only this part of the page."""
    step = step_controls(view)
    ov = overlay_toggles(view)
    st.caption(f"legend: {LEGEND}")
    if st.session_state.get("playing"):
        play(ws, view, other, step, ov)
        return
    if other is not None:
        left, right = st.columns(2)
        with left:
            show_step(view, step, ov, title=f"{view.row['policy'] or view.row['kind']} · {name_of(view.path)}")
        with right:
            compare(view, other, step, ov)
    else:
        show_step(view, step, ov)
    plots(view, step)
    annotation_tools(ws, view, step, refresh)


def play(ws, view: EpisodeView, other: EpisodeView | None, step: int, ov: Overlays) -> None:  # noqa: ANN001
    """Play at the recording's rate: one player goes to the page, which fetches the composed frames
    from the frame route ahead of the step it shows (:mod:`dashboards.player`, :mod:`dashboards.frames`);
    nothing reruns while it plays. A rerun meanwhile (an overlay switched) continues where its clock is."""
    from dashboards.context import catalog_version

    fps = float(view.row["fps"] or 15.0)
    at = player.clock_step(st.session_state, view.episode_id, view.num_steps, time.monotonic())
    start = step if at is None else at
    try:  # the first strip now: its layout for the page, and a read error shown here, not as a broken image
        _, tiles, height = frames.compose(ws.name, catalog_version(ws), view, other, start, ov)
    except GhostError as exc:
        st.error(str(exc))
        return
    tl = view.timeline()
    times = [float(t) for t in tl["time_s"]][:view.num_steps]
    times += [k / fps for k in range(len(times), view.num_steps)]
    url = frames.frame_url(st.get_option("server.baseUrlPath") or "", view.episode_id,
                           other.episode_id if other is not None else None, ov)
    title = f"{view.row['policy'] or view.row['kind']} · " if other is not None else ""
    st.html(player.html(url, [player.Tile(*t) for t in tiles], height, start, times, fps, title=title),
            unsafe_allow_javascript=True)
    player.started(st.session_state, view.episode_id, start, time.monotonic(), fps)
    st.caption("charts and annotations pause while playing; pause to see them at the step shown")
