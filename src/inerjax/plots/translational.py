"""Section IV: the translational spring-damper-inerter (Figs 5 and 6)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from inerjax.plots import figure
from inerjax.robot import ConditionResult, TranslationalAnalysis


def _condition_label(r: ConditionResult, with_params: bool) -> str:
    """Fig. 5: the condition's name and parameters; Fig. 6: its inerter constant."""
    label = r.name if with_params else f"$B_1$ = {float(r.params.B1):g} kg"
    if with_params:
        p = r.params
        shown = [
            f"$M_1$={float(p.M1):g} kg",
            f"$K_1$={float(p.K1):g} N/m",
            f"$B_1$={float(p.B1):g} kg",
        ]
        if float(p.D1) != 0.0:
            shown.append(f"$D_1$={float(p.D1):g} N s/m")
        label += f" ({', '.join(shown)})"
    return label + f", $T_n$ = {r.characteristics.period:.3f} s"


def _plot_translational(
    t,
    results: Sequence[ConditionResult],
    title: str,
    with_params: bool,
    legend_columns: int,
    path: str | Path,
) -> Path:
    fig = figure.new_figure()
    ax = fig.add_subplot()
    for i, r in enumerate(results):
        label = _condition_label(r, with_params)
        ax.plot(
            t,
            r.z,
            linestyle=figure.LINESTYLES[i % len(figure.LINESTYLES)],
            linewidth=1.6,
            label=label,
        )
    ax.axhline(0.0, color="0.6", linewidth=0.6)
    ax.set_xlim(float(t[0]), float(t[-1]))
    ax.set_xlabel("time $t$ [s]")
    ax.set_ylabel("leg displacement $z$ [m]")
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    # Below the axes: inside, the legend would hide the troughs of the slow motions.
    fig.legend(loc="outside lower center", ncols=legend_columns, fontsize="small", frameon=False)
    return figure.save(fig, path)


def plot_translational_conditions(result: TranslationalAnalysis, path: str | Path) -> Path:
    """The paper's Fig. 5: z(t) of eq (27) for the Normal, Mass, Spring and Inerter
    conditions (and any others in ``result.conditions``). Writes a PNG at ``path``."""
    return _plot_translational(
        result.t,
        result.conditions,
        "Fig. 5: telescopic motion under four conditions, eq. (27)",
        True,
        1,
        path,
    )


def plot_translational_sweep(result: TranslationalAnalysis, path: str | Path) -> Path:
    """The paper's Fig. 6: z(t) for the inerter sweep in ``result.sweep`` (M1 = 5 kg,
    K1 = 1500 N/m): the period grows with B1, the amplitude does not. Writes a PNG."""
    return _plot_translational(
        result.t,
        result.sweep,
        "Fig. 6: effect of the inerter constant $B_1$ [kg = N/(m/s$^2$)], eq. (27)",
        False,
        2,
        path,
    )
