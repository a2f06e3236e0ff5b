"""The viewer layout (blueprint) of a run log, from its :class:`~cosim.log.spec.Layout`.

Left: one panel per component of each tracked pair (actual a thin line, desired a translucent
magenta band), then the tracking errors, the efforts and the declared panels. Right: the 3D arm, one
panel per estimate (with its true value as red diamonds), and a small tab strip with the
events, the scenario and every block's outputs (so that a port in no panel is still one click
away). A log that declares nothing shows every block's outputs.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from .arm import nice_spacing
from .spec import SIM_TIME, Layout, Plan, Signal, escape


def _unit(units: Sequence[str]) -> str:
    """' [rad]' for one unit, ' [V, A]' for several, '' for none."""
    us = list(dict.fromkeys(u for u in units if u))
    return f" [{', '.join(us)}]" if us else ""


def _names(a: Signal, d: Signal) -> tuple[str, str]:
    """How a pair's panels name its two sides: the ports, or the whole names if the ports are the
    same (motor.tau against controller.tau)."""
    return (a.port, d.port) if a.port != d.port else (a.name, d.name)


def blueprint(plan: Plan, signals: Sequence[Signal], layout: Layout, *,
              camera: Mapping[str, Any] | None = None, reach: float = 1.0) -> Any:
    import rerun.blueprint as rrb

    sig = plan.by_name

    def ts(name: str, contents: Any, legend: bool = True) -> Any:
        return rrb.TimeSeriesView(name=name, contents=contents,
                                  plot_legend=rrb.PlotLegend(corner="RightBottom", visible=legend))

    def grid(views: list[Any], columns: int | None = None) -> Any:
        if len(views) == 1:
            return views[0]
        return rrb.Grid(*views, grid_columns=columns or (2 if len(views) <= 4 else 3))

    pairs: list[Any] = []
    for t, pt in zip(layout.tracks, plan.tracks):
        a, d = sig[t.actual], sig[t.desired]
        na, nd = _names(a, d)
        for i in range(1, a.size + 1):
            pairs.append(ts(f"{na}[{i}] vs {nd}[{i}]{_unit([a.unit])}",
                            [a.path(i), d.path(i)]))
    lower: list[Any] = []
    for t, pt in zip(layout.tracks, plan.tracks):
        a, d = sig[t.actual], sig[t.desired]
        # a track named otherwise than its port says what its difference is (spring deflection)
        what = t.name if t.name and t.name != a.port else "Tracking error"
        diff = f"{a.port} - {d.port}" if a.port != d.port else f"({a.block} - {d.block})"
        lower.append(ts(f"{what} {diff}{_unit([a.unit])}", f"/tracking/{escape(pt.name)}/**"))
    for e in layout.effort:
        lower.append(ts(f"{sig[e].name}{_unit([sig[e].unit])}", sig[e].path("**")))
    for p in layout.panels:
        lower.append(ts(f"{p.name}{_unit([sig[n].unit for n in p.signals])}",
                        [sig[n].path("**") for n in p.signals]))

    params: list[Any] = []
    for pe in plan.estimates:
        k = pe.cols.stop - pe.cols.start
        true = bool(pe.true_paths)
        if k <= 9:   # one small plot per parameter: readable without a legend
            for i in range(k):
                path = pe.signal.path(i + 1)
                contents = [path] + ([pe.true_paths[i], pe.pad_paths[i]] if true else [])
                params.append(ts(f"{pe.names[i]}: estimate" + (" vs true (red)" if true else "")
                                 + _unit([pe.signal.unit]), contents, legend=False))
        else:
            contents = [pe.signal.path("**")]
            params.append(ts(f"{pe.signal.name}" + (" vs true values (red)" if true else ""), contents))

    arm = None
    if plan.arm_q is not None and camera is not None:
        arm = rrb.Spatial3DView(
            name="Arm (ghost: desired; press play to animate)" if plan.arm_d is not None
            else "Arm (press play to animate)", origin="/world",
            line_grid=rrb.LineGrid3D(visible=True, spacing=nice_spacing(reach)),
            background=rrb.BackgroundKind.GradientDark,
            eye_controls=rrb.EyeControls3D(**camera))

    blocks = list(dict.fromkeys(s.block for s in signals))
    tabs = rrb.Tabs(rrb.TextLogView(name="Events", origin="/events"),
                    rrb.TextDocumentView(name="Scenario", origin="/scenario"),
                    *[rrb.TimeSeriesView(name=f"{b}: all outputs", origin=f"/{escape(b)}") for b in blocks],
                    active_tab=0)

    left: list[Any] = []
    shares: list[float] = []
    if pairs:
        left.append(grid(pairs))
        shares.append(3)
    if lower:   # in a row while their titles fit (about 280 px each at 1400 px), else two columns
        left.append(rrb.Horizontal(*lower) if pairs and len(lower) <= 3 else grid(lower))
        shares.append(2 if len(lower) <= 3 else 3)
    right: list[Any] = []
    rshares: list[float] = []
    if arm is not None:
        right.append(arm)
        rshares.append(4)
    if params:
        right.append(grid(params, 2 if len(params) > 1 else 1))
        rshares.append(4)
    if not left and not right:      # nothing declared: every block's outputs
        left = [grid([rrb.TimeSeriesView(name=f"{b}: outputs", origin=f"/{escape(b)}") for b in blocks])] \
            if blocks else []
        shares = [1]
    right.append(tabs)
    rshares.append(1.2 if len(right) > 1 else 1)
    right_c = rrb.Vertical(*right, row_shares=rshares) if len(right) > 1 else right[0]
    if left:
        left_c = rrb.Vertical(*left, row_shares=shares) if len(left) > 1 else left[0]
        root = rrb.Horizontal(left_c, right_c, column_shares=[3, 2])
    else:
        root = right_c
    return rrb.Blueprint(root, rrb.BlueprintPanel(state="collapsed"),
                         rrb.SelectionPanel(state="collapsed"),
                         rrb.TimePanel(timeline=SIM_TIME, state="collapsed"),
                         auto_views=False)

