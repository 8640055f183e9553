"""The recording's default layout: the world big on the left, plots, events and the chain."""

from __future__ import annotations

import rerun.blueprint as rrb
from rerun.blueprint.encodings import TextLogColumn

from artpark_protocol.config import SwarmConfig
from recorder.geometry import world_bounds

SIGNALS: tuple[tuple[str, str], ...] = (
    ("e", "e [m]"),
    ("theta1", "θ1 [rad]"),
    ("theta2", "θ2 [rad]"),
    ("phi", "φ [rad]"),
    ("v", "v [m/s]"),
    ("omega", "ω [rad/s]"),
    ("progress", "progress (V; path left [m])"),
    ("resection_quality", "log10 resection quality"),
    ("position_std", "log10 position std [m]"),
)
"""The per-module time series (entity ``plots/<m>/<name>``, plot title)."""


def default_blueprint(config: SwarmConfig) -> rrb.Blueprint:
    """World big on the left; a grid of per-signal plots (every module) on the right — and, with
    a scenario, its phases, one bar each —; the event log and the chain graph (a tab beside it:
    the config) below the plots."""
    ids = [m.id for m in config.modules]
    x_range, y_range = world_bounds(config)
    world = rrb.Spatial2DView(
        origin="/",
        contents="world/**",
        name="World (y up, metres)",
        visual_bounds=rrb.VisualBounds2D(x_range=x_range, y_range=y_range),
    )
    plots = [
        rrb.TimeSeriesView(
            origin="plots", contents=[f"plots/{m}/{sig}" for m in ids], name=title,
            plot_legend=rrb.PlotLegend(visible=False),
        )
        for sig, title in SIGNALS
    ]
    if any(p.kind == "drive" for p in config.scenario or []):  # the pins while driving
        plots.append(rrb.TimeSeriesView(
            origin="plots", contents=[f"plots/{m}/coupler_angle" for m in ids],
            name="β coupler angle [rad]", plot_legend=rrb.PlotLegend(visible=False)))
    if config.scenario is not None:  # one bar per phase, named by its kind
        plots.append(rrb.TimeSeriesView(origin="scenario/phase", name="Scenario phase",
                                        plot_legend=rrb.PlotLegend(visible=True)))
    below = rrb.Horizontal(
        rrb.TextLogView(
            origin="events", name="Events",
            columns=rrb.TextLogColumns(text_log_columns=[
                TextLogColumn("EntityPath", visible=False), TextLogColumn("LogLevel"),
                TextLogColumn("Body"),
            ]),
            rows=rrb.TextLogRows(filter_by_log_level=["INFO", "WARN", "ERROR", "CRITICAL"]),
        ),
        rrb.Tabs(
            rrb.GraphView(origin="chain", name="Chain (follower → leader)"),
            rrb.TextDocumentView(origin="config", name="Config"),
            active_tab=0,
        ),
        column_shares=[3, 2],
    )
    return rrb.Blueprint(
        rrb.Horizontal(
            world,
            rrb.Vertical(rrb.Grid(*plots, grid_columns=2), below, row_shares=[3, 2]),
            column_shares=[1, 1],
        ),
        rrb.TimePanel(timeline="sim_time", state="collapsed"),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
    )
