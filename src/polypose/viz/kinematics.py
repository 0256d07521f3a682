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
                fig.add_trace(go.Scatter(x=ik.times, y=ik.values[:, ik.coordinates.index(c)], mode="lines", name=c,
                                         line=dict(color=colour)), row=row, col=col)
        for t in ik.times[high]:
            fig.add_vrect(x0=t - dt / 2, x1=t + dt / 2, fillcolor="#e57373", opacity=0.25, line_width=0,
                          row=row, col=col)
    fig.update_layout(height=560, width=1300, margin=dict(l=40, r=10, t=40, b=30),
                      title_text=f"person {k.person}: joint angles (°) over time (s); shaded: IK marker RMS above "
                                 f"{HIGH_ERROR_FACTOR:g}x its median")
    return fig


def kinematics_section(people: list[Any]) -> str:
    """The HTML of the section (figures without plotly.js: the report's first figure carries it)."""
    if not people:
        return ""
    parts = ["<h2>Kinematics (OpenSim scaling and inverse kinematics)</h2>"]
    for k in people:
        s = k.summary()
        parts.append(f"<h3>person {k.person}</h3><p>{s['frames']} frames; IK marker RMS "
                     f"{100 * s['marker_rms_m_median']:.1f} cm median, {100 * s['marker_rms_m_p95']:.1f} cm p95; "
                     f"static frames (scaling) {html.escape(str(s['static_frames']))}; "
                     f"{html.escape(k.mot.name)}, {html.escape(k.osim.name)}</p>")
        parts.append(figure_angles(k).to_html(full_html=False, include_plotlyjs=False))
        rows = "".join(f"<tr><td>{html.escape(a)}–{html.escape(b)}</td><td>{100 * m:.1f}</td><td>{100 * sc:.1f}</td>"
                       f"<td>{100 * (sc / m - 1):+.1f}%</td></tr>"
                       for a, b, m, sc in k.segments if np.isfinite(m) and np.isfinite(sc))
        parts.append("<table><tr><th>segment (markers)</th><th>reconstruction cm (static frames, median)</th>"
                     f"<th>scaled model cm</th><th>difference</th></tr>{rows}</table>")
    return "\n".join(parts)
