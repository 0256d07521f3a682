"""The report's kinematics section.

Joint angles over time per person (frames with a high IK error shaded) and the scaled model's segment lengths
against the reconstruction's.
"""

from __future__ import annotations

import html
from typing import Any

import numpy as np
import plotly.graph_objects as go
from plotly.subplots import make_subplots

# (panel title, coordinates drawn in it)
PANELS = (
    ("pelvis", ("pelvis_tilt", "pelvis_list", "pelvis_rotation")),
    ("hips (flexion)", ("hip_flexion_r", "hip_flexion_l")),
    ("knees", ("knee_angle_r", "knee_angle_l")),
    ("ankles", ("ankle_angle_r", "ankle_angle_l")),
    ("shoulders (flexion)", ("arm_flex_r", "arm_flex_l")),
    ("elbows", ("elbow_flex_r", "elbow_flex_l")),
)
SIDE_COLOUR = {"_r": "#d62728", "_l": "#1f77b4"}  # right red, left blue in every panel
PELVIS_COLOUR = {"pelvis_tilt": "#2ca02c", "pelvis_list": "#ff7f0e", "pelvis_rotation": "#9467bd"}
HIGH_ERROR_FACTOR = 1.5  # a frame's IK RMS above 1.5x the person's median is shaded
LEGEND_ONCE = {"hip_flexion_r", "hip_flexion_l"}  # one legend entry per side ("right side", "left side")


def high_error_frames(rms_m: np.ndarray) -> np.ndarray:
    """Mask of the frames whose IK marker RMS is high for this person (above 1.5x its median)."""
    return np.isfinite(rms_m) & (rms_m > HIGH_ERROR_FACTOR * np.nanmedian(rms_m))


def figure_angles(k: Any) -> go.Figure:
    """One person's joint angles (degrees) against time, the high-error frames shaded."""
    ik = k.ik
    fig = make_subplots(rows=2, cols=3, subplot_titles=[p for p, _ in PANELS], shared_xaxes=True)
    high = high_error_frames(ik.rms_m)
    dt = float(np.median(np.diff(ik.times))) if len(ik.times) > 1 else 0.0
    for n, (_title, coords) in enumerate(PANELS):
        row, col = n // 3 + 1, n % 3 + 1
        for c in coords:
            if c in ik.coordinates:
                colour = PELVIS_COLOUR.get(c) or SIDE_COLOUR[c[-2:]]
                y = ik.values[:, ik.coordinates.index(c)]
                name = c
                if c == "pelvis_rotation":  # the heading in the room: drawn about its median, beside tilt and list
                    y = y - np.nanmedian(y)
                    name = "pelvis_rotation − median"
                fig.add_trace(go.Scatter(x=ik.times, y=y, mode="lines", name=name, line=dict(color=colour),
                                         legendgroup=c[-2:] if c[-2:] in SIDE_COLOUR else c,
                                         showlegend=c[-2:] not in SIDE_COLOUR or c in LEGEND_ONCE), row=row, col=col)
        fig.update_yaxes(title_text="°", row=row, col=col)
        for t in ik.times[high]:
            fig.add_vrect(x0=t - dt / 2, x1=t + dt / 2, fillcolor="#e57373", opacity=0.4, line_width=0,
                          row=row, col=col)
    fig.update_xaxes(title_text="time (s)", row=2)
    fig.update_xaxes(showticklabels=True)
    fig.for_each_trace(lambda tr: tr.update(name={"hip_flexion_r": "right side", "hip_flexion_l": "left side"}.get(
        tr.name, tr.name)))
    fig.update_layout(height=620, width=1300, margin=dict(l=50, r=10, t=60, b=40),
                      title_text=f"person {k.person}: joint angles (°, OpenSim's signs: flexion positive) over time; "
                                 f"shaded red: frames whose IK marker RMS is above {HIGH_ERROR_FACTOR:g}x the "
                                 "person's median")
    return fig


def kinematics_section(people: list[Any]) -> str:
    """The HTML of the section (figures without plotly.js: the report's first figure carries it)."""
    if not people:
        return ""
    parts = ["<h2>Kinematics (OpenSim scaling and inverse kinematics)</h2>"]
    for k in people:
        s = k.summary()
        o = k.options
        parts.append(f"<h3>person {k.person}</h3><p>{s['frames']} frames; IK marker RMS "
                     f"{100 * s['marker_rms_m_median']:.1f} cm median, {100 * s['marker_rms_m_p95']:.1f} cm p95; "
                     f"scaling frames (where the person stands straightest, seen whole) "
                     f"{html.escape(str(s['static_frames']))}; model {html.escape(o.model)}, {o.mass_kg:g} kg, "
                     f"temporal term {o.smoothing:g}, torso width "
                     f"{'from the shoulders' if o.torso_width else 'as Pose2Sim'}; files {html.escape(str(k.mot))}, "
                     f"{html.escape(k.osim.name)}, {html.escape(k.errors_csv.name)}</p>")
        parts.append(figure_angles(k).to_html(full_html=False, include_plotlyjs=False))
        rows = "".join(f"<tr><td>{html.escape(a)}–{html.escape(b)}</td><td>{100 * m:.1f}</td><td>{100 * sc:.1f}</td>"
                       f"<td>{100 * (sc / m - 1):+.1f}%</td></tr>"
                       for a, b, m, sc in sorted(k.segments, key=_segment_order)
                       if np.isfinite(m) and np.isfinite(sc))
        parts.append("<table><tr><th>segment (markers)</th><th>reconstruction cm (scaling frames, median)</th>"
                     "<th>scaled model cm</th><th>model − reconstruction</th></tr>" + rows + "</table>"
                     "<p>One scale factor per segment for both sides (the model is symmetric): where the "
                     "reconstruction's left and right differ, neither side matches exactly. The pelvis width "
                     "(LHip–RHip) sets the pelvis scale and, unless --no-torso-width, the shoulder width "
                     "(LShoulder–RShoulder) the torso's width, so they match by construction.</p>")
    return "\n".join(parts)


def _segment_order(seg: tuple[str, str, float, float]) -> tuple[str, str]:
    """Left and right of a segment side by side: sorted by the names without their side letter."""
    a, b = seg[0], seg[1]
    return (a[1:] + b[1:] if a[0] in "LR" and b[0] in "LR" and a[0] == b[0] else a + b, a)
