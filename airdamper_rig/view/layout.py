"""The Foxglove layout of the rig (config/foxglove_layout.json), built with foxglove-sdk's typed layout API.

Regenerate: ``python -m airdamper_rig.view.layout > config/foxglove_layout.json`` (a test checks the file
is what this module builds). Panels: the two LVDT traces and the tank pressure with its setpoint, timed by
header stamps; Mt1 and phase against lambda from /transmissibility/curve with 95 % intervals (a user script
turns the row-major Float64MultiArray into per-column arrays); diagnostics; the parameters of every node.
"""

from __future__ import annotations

import sys

import foxglove.layouts as fl

from airdamper_rig import contract as c
from airdamper_rig.estimation.sinefit import Z95

CURVE_SCRIPT_OUTPUT = "/airdamper/curve"
# what the layout subscribes to through the bridge (the bench measures the bridge with these)
LAYOUT_TOPICS = tuple(
    t.name
    for t in (
        c.LVDT_BASE,
        c.LVDT_SPRUNG,
        c.DAMPER_PRESSURE,
        c.DAMPER_PRESSURE_SETPOINT,
        c.TRANSMISSIBILITY_CURVE,
        c.TRANSMISSIBILITY_POINT,
        c.DIAGNOSTICS,
    )
)
CURVE = c.TRANSMISSIBILITY_CURVE.name
TRACE_WINDOW_S = 10.0

CURVE_SCRIPT = f"""\
// {CURVE} (rows x columns, row-major; dim[1].label = the column names) as one array per
// column, sorted by lambda, with 95 % intervals, for the Plot panels (x axis: {CURVE_SCRIPT_OUTPUT}.lambda).
import {{ Input }} from "./types";

type Curve = {{
  lambda: number[];
  mt1: number[];
  mt1_ci95_low: number[];
  mt1_ci95_high: number[];
  phase_deg: number[];
  phase_ci95_low: number[];
  phase_ci95_high: number[];
}};

export const inputs = ["{CURVE}"];
export const output = "{CURVE_SCRIPT_OUTPUT}";

const Z95 = {Z95!r};

export default function script(event: Input<"{CURVE}">): Curve {{
  const dims = event.message.layout.dim;
  const columns = dims.length === 2 ? dims[1].label.split(",") : [];
  const rows = dims.length === 2 ? dims[0].size : 0;
  const width = columns.length;
  const data = event.message.data;
  const column = (name: string): number[] => {{
    const j = columns.indexOf(name);
    const values: number[] = [];
    for (let i = 0; j >= 0 && i < rows; i++) {{
      values.push(Number(data[i * width + j]));
    }}
    return values;
  }};
  const lam = column("lambda");
  const order = lam.map((_, i) => i).sort((a, b) => lam[a] - lam[b]);
  const pick = (values: number[]): number[] => order.map((i) => values[i]);
  const phase = column("phase_deg");
  const phaseStd = column("phase_std_deg");
  return {{
    lambda: pick(lam),
    mt1: pick(column("mt1")),
    mt1_ci95_low: pick(column("mt1_ci95_low")),
    mt1_ci95_high: pick(column("mt1_ci95_high")),
    phase_deg: pick(phase),
    phase_ci95_low: pick(phase.map((p, i) => p - Z95 * phaseStd[i])),
    phase_ci95_high: pick(phase.map((p, i) => p + Z95 * phaseStd[i])),
  }};
}}
"""


def _trace_plot(title: str, y_label: str, series: list[tuple[str, str, str]]) -> fl.PlotPanel:
    """A sliding-window plot of (path, label, color) series timed by header.stamp."""
    return fl.PlotPanel(
        title=title,
        config=fl.PlotConfig(
            paths=[
                fl.PlotSeries(value=path, label=label, color=color, timestamp_method="headerStamp")
                for path, label, color in series
            ],
            x_axis_val="timestamp",
            time_window_mode="sliding",
            following_view_width=TRACE_WINDOW_S,
            y_axis_label=y_label,
            show_legend=True,
            legend_display="top",
        ),
    )


def _curve_plot(title: str, y_label: str, value: str, low: str, high: str) -> fl.PlotPanel:
    """Measured value and its 95 % interval against lambda, from the latest curve message."""
    out = CURVE_SCRIPT_OUTPUT
    return fl.PlotPanel(
        title=title,
        config=fl.PlotConfig(
            paths=[
                fl.PlotSeries(value=f"{out}.{value}[:]", label="measured", color="#000000", line_size=1.5),
                fl.PlotSeries(
                    value=f"{out}.{low}[:]",
                    label="95 % low",
                    color="#7f7f7f",
                    line_style="dashed",
                    line_size=1,
                ),
                fl.PlotSeries(
                    value=f"{out}.{high}[:]",
                    label="95 % high",
                    color="#7f7f7f",
                    line_style="dashed",
                    line_size=1,
                ),
            ],
            x_axis_val="currentCustom",
            x_axis_path=fl.PlotXAxisPath(value=f"{out}.lambda[:]"),
            x_axis_label="lambda = w / w1",
            y_axis_label=y_label,
            show_legend=True,
            legend_display="top",
        ),
    )


def build_layout() -> fl.Layout:
    """The rig's layout: traces | curve on top, diagnostics | parameters | latest point below."""
    traces = fl.SplitContainer(
        direction="column",
        items=[
            fl.SplitItem(
                content=_trace_plot(
                    "LVDT traces",
                    "displacement [m]",
                    [
                        (f"{c.LVDT_BASE.name}.position[0]", "base u", "#1f77b4"),
                        (f"{c.LVDT_SPRUNG.name}.position[0]", "sprung mass x1", "#d62728"),
                    ],
                )
            ),
            fl.SplitItem(
                content=_trace_plot(
                    "Tank pressure",
                    "pressure [Pa abs]",
                    [
                        (f"{c.DAMPER_PRESSURE.name}.fluid_pressure", "measured", "#2ca02c"),
                        (f"{c.DAMPER_PRESSURE_SETPOINT.name}.fluid_pressure", "setpoint", "#000000"),
                    ],
                )
            ),
        ],
    )
    curve = fl.SplitContainer(
        direction="column",
        items=[
            fl.SplitItem(
                content=_curve_plot("Mt1 vs lambda", "Mt1 [-]", "mt1", "mt1_ci95_low", "mt1_ci95_high")
            ),
            fl.SplitItem(
                content=_curve_plot(
                    "Phase vs lambda", "phase [deg]", "phase_deg", "phase_ci95_low", "phase_ci95_high"
                )
            ),
        ],
    )
    bottom = fl.SplitContainer(
        direction="row",
        items=[
            fl.SplitItem(
                content=fl.DiagnosticsSummaryPanel(
                    title="Diagnostics",
                    config=fl.DiagnosticsSummaryConfig(
                        topic_to_render=c.DIAGNOSTICS.name, sort_by_level=True
                    ),
                )
            ),
            fl.SplitItem(content=fl.ParametersPanel(title="Parameters (target_zeta_a, excitation_hz, ...)")),
            fl.SplitItem(
                content=fl.RawMessagesPanel(
                    title="Latest point",
                    config=fl.RawMessagesConfig(topic_path=c.TRANSMISSIBILITY_POINT.name, expansion="all"),
                )
            ),
        ],
    )
    top = fl.SplitContainer(
        direction="row", items=[fl.SplitItem(content=traces), fl.SplitItem(content=curve)]
    )
    return fl.Layout(
        content=fl.SplitContainer(
            direction="column",
            items=[fl.SplitItem(proportion=2, content=top), fl.SplitItem(proportion=1, content=bottom)],
        ),
        user_scripts={
            "curve": fl.UserScript(name="transmissibility curve columns", source_code=CURVE_SCRIPT)
        },
    )


def layout_json() -> str:
    """The layout as the JSON text of config/foxglove_layout.json (indented, newline-terminated)."""
    import json

    return json.dumps(json.loads(build_layout().to_json()), indent=2) + "\n"


if __name__ == "__main__":
    sys.stdout.write(layout_json())
