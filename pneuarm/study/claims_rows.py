"""The claims of docs/fidelity.md's table (``pneuarm.study.claims``): each quantitative claim of
§2.2.4 and Chapters 4-6, the runs that measure it and the rule that judges it.

Testbed runs are the experiments of docs/experiments.md at the centre-large operating point
(1), seed 0, shortened as the ablation's (``pneuarm.study.fidelity``: one 15 s chirp, 6 s
sines); arm runs are the figures of ``pneuarm.study.arm_figures`` (means over perturbed starts)
and the variants of ``pneuarm.study.arm_variants``. One run serves every claim that needs it
(``Cells``).
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from pneuarm.study.arm_figures import STARTS
from pneuarm.study.fidelity import CHIRP, EXTRA, SINE_S, effect_values, experiment_metrics

IDEAL, HARDWARE, THESIS = "ideal", "hardware preset", "thesis"
MAIN_COLUMNS = (IDEAL, HARDWARE, THESIS)


@dataclass(frozen=True)
class Claim:
    """One quantitative claim of the thesis and how a column's numbers are judged.

    ``measure(cells, column)`` returns the column's numbers (floats), ``holds(numbers)``
    whether the claim's ``rule`` holds in them, ``show(numbers)`` the cell's text. ``plant``:
    "testbed", "arm" or "generic" (a model without a plant: the ideal column only). The
    columns are the three main ones (the thesis column only on the arm; the testbed's
    controllers are App. B.2's in every column) and ``interventions``."""

    key: str
    section: str
    statement: str
    thesis: str
    rule: str
    plant: str
    measure: Callable[[Any, str], dict[str, float]]
    holds: Callable[[dict[str, float]], bool]
    show: Callable[[dict[str, float]], str]
    interventions: tuple[str, ...] = ()
    note: str = ""  # where the claim can be read two ways, or what the measurement cannot say
    hardware: bool = True  # whether the hardware preset applies (not to a timing of this machine)

    def columns(self) -> tuple[str, ...]:
        """The columns this claim is measured in, in verdict order."""
        if self.plant == "generic":
            return (IDEAL, *self.interventions)
        main = MAIN_COLUMNS if self.plant == "arm" else (IDEAL, HARDWARE)
        return (*(c for c in main if self.hardware or c != HARDWARE), *self.interventions)


DATASHEET = "datasheet valve area"
TESTBED_COLUMNS = {
    IDEAL: {},
    HARDWARE: effect_values("testbed", "hardware preset"),
    DATASHEET: effect_values("testbed", DATASHEET),
    "output delay 1 period": effect_values("testbed", "output delay 1 period"),
    "position sensor + differentiated velocity": EXTRA["position sensor + differentiated velocity"]["testbed"],
}
ARM_COLUMNS = {IDEAL: "pneuarm", HARDWARE: "hardware preset", THESIS: "thesis",
               "no feedforward": "no feedforward"}
DELAY, SENSED_V = "output delay 1 period", "position sensor + differentiated velocity"
SENSED_V40 = SENSED_V + ", 40-sample average"
TESTBED_COLUMNS[SENSED_V40] = {**TESTBED_COLUMNS[SENSED_V], "sensors.velocity_average_ticks": 40}
NO_INTEGRAL, SIMPLE_IMPEDANCE = "PID without integral", "impedance in the simple form (no eq. 50 compensation)"
B_MAX_50, THIN_LAYER = "B_max 50 N s/m", "SMC boundary layer 1 m/s² (thesis Φ = 10)"
CONTROLLER_COLUMNS: dict[str, tuple[str, dict[str, Any]]] = {
    # a column that changes one controller's parameters on the ideal plant (the other
    # controllers of the claim run as in the ideal column)
    NO_INTEGRAL: ("pid", {"ki_n_per_m_s": 0.0}),
    SIMPLE_IMPEDANCE: ("impedance", {"form": "simple"}),
    B_MAX_50: ("mpc-v1", {"b_max_ns_per_m": 50.0}),
    THIN_LAYER: ("smc", {"boundary_layer": 1.0}),
}
FIGURE_CONFIGURATIONS = ("pneuarm", "thesis")  # every arm figure over ``STARTS`` starts under these
INTERVENTION_STARTS = 2  # the no-feedforward and hardware-preset columns: interventions, fewer starts
VARIANT = "variant: "  # an arm column measured by pneuarm.study.arm_variants (its variant's name follows)
AMPLITUDE_MM = 15.4  # centre-large's sine amplitude (tests/test_tracking_targets.py)


class Cells:
    """The runs behind the claims, each made once: testbed experiments by (experiment,
    controller, parameters, column), arm figures by (figure, configuration), arm variants by
    name. ``store`` is what ``docs/claims.json`` keeps as its ``cells``."""

    def __init__(self, store: dict[str, Any], starts: int = STARTS) -> None:
        self.store, self.starts = store, starts

    def arm_starts(self, configuration: str) -> int:
        """The starts of one configuration's figures: ``starts`` for the two configurations
        the figures are read under, ``INTERVENTION_STARTS`` for the others."""
        return self.starts if configuration in FIGURE_CONFIGURATIONS else min(self.starts, INTERVENTION_STARTS)

    def testbed(self, experiment: str, controller: str, column: str, **params: Any) -> dict[str, Any]:
        if column in CONTROLLER_COLUMNS:  # the ideal plant, this controller's parameters changed
            target, extra = CONTROLLER_COLUMNS[column]
            return self.testbed(experiment, controller, IDEAL, **(params | extra if controller == target else params))
        key = json.dumps(["testbed", experiment, controller, column, params], sort_keys=True)
        if key not in self.store:
            overrides = {**TESTBED_COLUMNS[column], **{f"controller.{k}": v for k, v in params.items()
                                                        if not k.startswith("experiment.")},
                         **{k: v for k, v in params.items() if k.startswith("experiment.")}}
            if experiment in ("impedance", "bandwidth"):
                overrides = {**CHIRP, **overrides}
            elif experiment == "sine":
                overrides.setdefault("experiment.duration_s", SINE_S)
            m = experiment_metrics(experiment, controller, overrides)
            self.store[key] = {k: v for k, v in m.items() if isinstance(v, (int, float, bool))}
        return self.store[key]

    def arm(self, figure: str, column: str) -> dict[str, float]:
        """A figure's numbers (means over the starts) under a column's configuration."""
        from pneuarm.study.arm_figures import measure_figure

        cfg = ARM_COLUMNS[column]
        key = json.dumps(["arm", figure, cfg, self.arm_starts(cfg)])
        if key not in self.store:
            self.store[key] = measure_figure(figure, cfg, self.arm_starts(cfg))
        return {k: v["mean"] for k, v in self.store[key].items()}

    def all_figures(self) -> None:
        """Every figure of ``pneuarm.study.arm_figures`` under every configuration (those not
        measured yet)."""
        from pneuarm.study.arm_figures import CONFIGURATIONS, FIGURES

        inverse = {cfg: col for col, cfg in ARM_COLUMNS.items()}
        for fig in FIGURES:
            for cfg in CONFIGURATIONS:
                self.arm(fig, inverse[cfg])

    def variant(self, name: str) -> dict[str, float]:
        from pneuarm.study.arm_variants import VARIANTS, measure_variant

        key = json.dumps(["variant", name])
        if key not in self.store:
            self.store[key] = measure_variant(VARIANTS[name])
        return self.store[key]


def _f(x: float | None, fmt: str = ".2f") -> str:
    return "–" if x is None else format(x, fmt)


def _bw(m: dict[str, Any]) -> float:
    """A bandwidth, or its chirp's end where the response never left the band (shown ≥)."""
    return float(m["bandwidth_hz"])


def _bw_text(hz: float | None, crossed: float | None) -> str:
    return "–" if hz is None else (f"{hz:.1f}" if crossed else f"≥ {hz:.0f}")


# -- the testbed's claims ------------------------------------------------------------------
def _sine(freq_hz: float, controller: str, **params):
    def measure(c: Cells, col: str) -> dict[str, float]:
        m = c.testbed("sine", controller, col, **{"experiment.freq_hz": freq_hz, **params})
        return {"rmse_mm": m["rmse_mm"], "percent": 100.0 * m["rmse_mm"] / AMPLITUDE_MM}
    return measure


MPC5000 = {"k_max_n_per_m": 5000.0, "friction": "additive"}


def _five_hz(c: Cells, col: str) -> dict[str, float]:
    imp = c.testbed("sine", "impedance", col, **{"experiment.freq_hz": 5.0, "experiment.duration_s": 4.0,
                                                  "stiffness_n_per_m": 10000.0})
    mpc = c.testbed("sine", "mpc-v1", col, **{"experiment.freq_hz": 5.0, "experiment.duration_s": 4.0,
                                               "k_max_n_per_m": 30000.0, "friction": "additive"})
    return {"impedance_percent": 100 * imp["rmse_mm"] / AMPLITUDE_MM, "mpc_percent": 100 * mpc["rmse_mm"] / AMPLITUDE_MM}


def _interaction(c: Cells, col: str) -> dict[str, float]:
    out = {}
    for k_max in (5000.0, 30000.0):
        small = c.testbed("release", "mpc-v1", col, k_max_n_per_m=k_max, friction="additive")
        large = c.testbed("release", "mpc-v1", col, k_max_n_per_m=k_max, friction="additive",
                          **{"experiment.push_m": 0.015})
        out[f"{k_max:.0f}"] = small["max_interaction_force_n"]
        out[f"{k_max:.0f}_15mm"] = large["max_interaction_force_n"]
    return out


def _compliance(c: Cells, col: str) -> dict[str, float]:
    m = c.testbed("impedance", "mpc-v1", col, k_max_n_per_m=3000.0, friction="additive")
    return {"k": m["stiffness_n_per_m"], "b": m["damping_ns_per_m"]}


def _sweep(experiment: str, controller: str, param: str, values: tuple[float, ...], metric: str, **fixed):
    def measure(c: Cells, col: str) -> dict[str, float]:
        return {f"{v:g}": c.testbed(experiment, controller, col, **{param: v}, **fixed)[metric] for v in values}
    return measure


def _bandwidths(cases: tuple[tuple[str, dict[str, Any]], ...]):
    def measure(c: Cells, col: str) -> dict[str, float]:
        out = {}
        for name, (ctrl, params) in cases:
            m = c.testbed("bandwidth", ctrl, col, **params)
            out[name], out[name + "_crossed"] = _bw(m), float(m.get("bandwidth_crossed", True))
        return out
    return measure


def _hold_forces(c: Cells, col: str) -> dict[str, float]:
    push = {"experiment.push_m": 0.015}
    pid = c.testbed("release", "pid", col, kp_n_per_m=15000.0, **push)
    imp = c.testbed("release", "impedance", col, stiffness_n_per_m=10000.0, **push)
    return {"pid": pid["interaction_force_n"], "impedance": imp["interaction_force_n"]}


RELEASE_CASES = {"impedance": ("impedance", {}), "pid": ("pid", {}), "lqt": ("lqt", {}), "smc": ("smc", {})}


def _release_targets(c: Cells, col: str) -> dict[str, float]:
    out = {}
    for name, (ctrl, params) in RELEASE_CASES.items():
        m = c.testbed("release", ctrl, col, **params, **{"experiment.push_m": 0.015})
        out[name] = abs(m["overshoot_mm"]) + abs(m["steady_state_error_mm"])
    return out


def _gap(c: Cells, col: str) -> dict[str, float]:
    out = {}
    for name, ctrl, params in (("impedance", "impedance", {"stiffness_n_per_m": 3000.0}),
                               ("pid", "pid", {"kp_n_per_m": 3000.0})):
        out[name + "_rmse"] = c.testbed("sine", ctrl, col, **params)["rmse_mm"]
        out[name + "_k"] = c.testbed("impedance", ctrl, col, **params)["stiffness_n_per_m"]
    return out


def _mpc_low_bound(c: Cells, col: str) -> dict[str, float]:
    p = {"k_max_n_per_m": 2000.0, "friction": "additive"}
    return {"rmse_mm": c.testbed("sine", "mpc-v1", col, **p)["rmse_mm"],
            "k": c.testbed("impedance", "mpc-v1", col, **p)["stiffness_n_per_m"]}


def _generic(c: Cells, col: str) -> dict[str, float]:
    key = json.dumps(["generic"])
    if key not in c.store:
        from pneuarm.study.generic_plant import compare_compensations

        c.store[key] = {f"{b:g}.{comp}": r.rmse_mm for b, runs in compare_compensations().items()
                        for comp, r in runs.items()}
    return c.store[key]


def _generic_holds(n: dict[str, float]) -> bool:
    ratios = [n[f"{b}.additive"] / n[f"{b}.cascaded"] for b in ("200", "30", "5")]
    return all(r > 1.0 for r in ratios) and ratios[0] < ratios[1] < ratios[2]


def _compensations(controller: str, **params):
    def measure(c: Cells, col: str) -> dict[str, float]:
        return {f: c.testbed("sine", controller, col, friction=f, **params)["rmse_mm"]
                for f in ("none", "additive", "cascaded")}
    return measure


UNCONSTRAINED = {"k_max_n_per_m": 1e6, "b_max_ns_per_m": 1e4}


def _friction_velocity(c: Cells, col: str) -> dict[str, float]:
    out = {"none": c.testbed("sine", "mpc-v1", col, k_max_n_per_m=5000.0, friction="none")["rmse_mm"]}
    for fv in ("estimate", "reference"):
        out[fv] = c.testbed("sine", "mpc-v1", col, friction_velocity=fv, **MPC5000)["rmse_mm"]
    return out


def _v1_v2(c: Cells, col: str) -> dict[str, float]:
    return {v: c.testbed("sine", f"mpc-{v}", col, **MPC5000)["rmse_mm"] for v in ("v1", "v2")}


def _level_off(c: Cells, col: str) -> dict[str, float]:
    return {f"{k:.0f}": c.testbed("impedance", "mpc-v1", col, k_max_n_per_m=k, friction="additive")["stiffness_n_per_m"]
            for k in (8000.0, 30000.0)}


def _admittance_release(c: Cells, col: str) -> dict[str, float]:
    out = {f"v2_{k:.0f}": c.testbed("release", "mpc-v2", col, k_max_n_per_m=k)["perturbation_stiffness_n_per_m"] / k
           for k in (3000.0, 8000.0)}
    out["impedance_3000"] = c.testbed("release", "impedance", col, stiffness_n_per_m=3000.0)["perturbation_stiffness_n_per_m"] / 3000.0
    return out


def _matched(c: Cells, col: str) -> dict[str, float]:
    p = {"k_max_n_per_m": 3000.0, "friction": "additive"}
    return {"mpc": c.testbed("sine", "mpc-v1", col, **p)["rmse_mm"],
            "mpc_k": c.testbed("impedance", "mpc-v1", col, **p)["stiffness_n_per_m"],
            "impedance": c.testbed("sine", "impedance", col, stiffness_n_per_m=3000.0)["rmse_mm"],
            "impedance_k": c.testbed("impedance", "impedance", col, stiffness_n_per_m=3000.0)["stiffness_n_per_m"]}


def _best_mpc(c: Cells, col: str) -> dict[str, float]:
    return {f"{k:.0f}": c.testbed("sine", "mpc-v1", col, k_max_n_per_m=k, friction="additive")["rmse_mm"]
            for k in (5000.0, 30000.0)}


def _dual(c: Cells, col: str) -> dict[str, float]:
    p = {"k_max_n_per_m": 3000.0, "friction": "additive"}
    return {"plain": c.testbed("sine", "mpc-v1", col, **p)["rmse_mm"],
            "dual": c.testbed("sine", "mpc-v1", col, dual_mode=True, **p)["rmse_mm"]}


B2_SCRIPT = "App. B.2's script model"


def _b2_script_horizons() -> tuple[int, int]:
    """k_u, k_x by the LPs of eqs. 71-72 on the App. B.2 script's own model: the continuous
    augmented force-loop model [x v F F' x_I u] with input u', discretised exactly at 100 Hz,
    its box and limits (docs/mpc.md, "Dual-mode horizons"), counted as the script counts."""
    import scipy.linalg as sla

    from pneuarm.control.dual_mode import lqr_terminal, terminal_horizon
    from pneuarm.control.mpc import B2_LP_BOX

    wf, zf = 2 * math.pi * 45, 0.5
    ac = np.zeros((7, 7))
    ac[0, 1], ac[1, 2], ac[2, 3], ac[4, 0], ac[5, 6] = 1.0, 1.0 / 3.0, 1.0, 1.0, 1.0
    ac[3, 2], ac[3, 3], ac[3, 5] = -wf ** 2, -2 * zf * wf, wf ** 2
    gh = sla.expm(0.01 * ac)
    g, h = gh[:6, :6], gh[:6, 6:7]
    k, _ = lqr_terminal(g, h, np.diag([100.0, 0, 0, 0, 1, 0]), np.zeros((1, 1)))
    phi = g + h @ k
    k_u, _ = terminal_horizon(phi, k, np.array([-10.0]), np.array([10.0]), B2_LP_BOX)
    sel = np.zeros((3, 6))  # |F1| <= 100 N, |u| <= 10, 0 <= x1 <= 0.044 m
    sel[0, 2], sel[1, 5], sel[2, 0] = 1.0, 1.0, 1.0
    k_x, _ = terminal_horizon(phi, sel, np.array([-100.0, -10.0, 0.0]), np.array([100.0, 10.0, 0.044]), B2_LP_BOX)
    return k_u - 1, k_x - 1


def _horizons(c: Cells, col: str) -> dict[str, float]:
    if col == B2_SCRIPT:
        k_u, k_x = _b2_script_horizons()
        return {"k_u_1000": k_u, "k_x_1000": k_x, "k_u_5000": k_u, "k_x_5000": k_x}
    from pneuarm.control import make_controller
    from pneuarm.plants.testbed.plant import Testbed

    out = {}
    for k_max in (1000.0, 5000.0):
        ctrl = make_controller("mpc-v1", {"dual_mode": True, "k_max_n_per_m": k_max})
        ctrl.reset(Testbed().info(0, 0.01))
        out[f"k_u_{k_max:.0f}"], out[f"k_x_{k_max:.0f}"] = float(ctrl.k_u), float(ctrl.k_x)
    return out


def _sim_vs_hardware(c: Cells, col: str) -> dict[str, float]:
    here = c.testbed("sine", "mpc-v1", col, **MPC5000)["rmse_mm"]
    ideal = c.testbed("sine", "mpc-v1", IDEAL, **MPC5000)["rmse_mm"]
    return {"rmse_mm": here, "ideal_rmse_mm": ideal}


# -- the arm's claims ------------------------------------------------------------------------
def _arm(figure: str):
    def measure(c: Cells, col: str) -> dict[str, float]:
        if col.startswith(VARIANT):
            return {}
        return c.arm(figure, col)
    return measure


def _arm_tracking(c: Cells, col: str) -> dict[str, float]:
    if col.startswith(VARIANT):
        v = c.variant(col[len(VARIANT):])
        return {k: v[k] for k in ("theta13.rmse_piston_mm", "theta35.rmse_piston_mm", "theta13.rmse_deg", "theta35.rmse_deg")}
    return c.arm("fig55", col)


AT_B = ", 9 N at B normal to link 3"  # a variant column with arm_variants' push at link 3's end


def _arm_push(figure: str, variant_push: str):
    def measure(c: Cells, col: str) -> dict[str, float]:
        if not col.startswith(VARIANT):
            return c.arm(figure, col)
        name, push = col[len(VARIANT):], variant_push
        if name.endswith(AT_B):
            name, push = name[:-len(AT_B)], END_PUSH
        v = c.variant(name)
        return {k: v[f"{push}.{k}"] for j in ("theta13", "theta35")
                for k in (f"{j}.peak_deg", f"{j}.induced_deg", f"{j}.twin_peak_deg")}
    return measure


def _push_text(n: dict[str, float]) -> str:
    return (f"θ13 {_f(n.get('theta13.peak_deg'), '.1f')} ({_f(n.get('theta13.induced_deg'), '.1f')}) / "
            f"θ35 {_f(n.get('theta35.peak_deg'), '.1f')} ({_f(n.get('theta35.induced_deg'), '.1f')})")


def _impacts(c: Cells, col: str) -> dict[str, float]:
    if col.startswith(VARIANT):
        return {}
    out = {**c.arm("fig58", col)}
    track = c.arm("fig55", col)
    out.update({f"fig55.{k}": v for k, v in track.items()})
    return out


def _fig62(c: Cells, col: str) -> dict[str, float]:
    out = {}
    for fig, name in (("fig62", "40"), ("fig62_text50", "50"), ("fig62_unbounded", "unbounded"), ("fig62_held", "held")):
        out.update({f"{name}.{k}": v for k, v in c.arm(fig, col).items()})
    return out


def _fig62_bound_holds(n: dict[str, float]) -> bool:
    base = n["unbounded.theta13.rmse_before_deg"]
    return n["40.theta13.rmse_before_deg"] > 1.2 * base and n["50.theta13.rmse_before_deg"] > 1.2 * base


def _tet(c: Cells, col: str) -> dict[str, float]:
    key = json.dumps(["tet", col])
    if key not in c.store:
        from pneuarm.study.fidelity import tet_means

        c.store[key] = tet_means(ARM_COLUMNS[col])
    return c.store[key]


LINK5_LIMIT = {"pneuarm, 9 N on link 5 (Fig. 57)": "pneuarm", "thesis, 9 N on link 5 (Fig. 57)": "thesis"}
"""Torque-limit columns on Fig. 57's push (θ35 takes it), where arm-track's commands stay far
below the limit: tracking outside the push at the half and the full limit."""


def _torque_limit(c: Cells, col: str) -> dict[str, float]:
    figure, cfg = ("fig57", LINK5_LIMIT[col]) if col in LINK5_LIMIT else ("fig55", ARM_COLUMNS[col])
    half = c.arm(figure, {v: k for k, v in ARM_COLUMNS.items()}[cfg])
    starts = c.arm_starts(cfg)
    key = json.dumps(["arm-full-limit", cfg, starts] + ([figure] if figure != "fig55" else []))
    if key not in c.store:
        from pneuarm.study.arm_figures import measure_figure

        c.store[key] = measure_figure(figure, cfg, starts, sets=("joints.theta35.controller.f_max_nm=6.0",))
    full = {k: v["mean"] for k, v in c.store[key].items()}
    return {"half": half["theta35.rmse_deg"], "full": full["theta35.rmse_deg"],
            "half_torque": half.get("theta35.max_torque_nm"), "full_torque": full.get("theta35.max_torque_nm")}


ARM_PUSH_VARIANTS = tuple(VARIANT + v for v in ("no feedforward", "thesis, exact arms", "thesis, secant K",
                                                 "thesis, integral 1e4"))
END_PUSH = "link 3, end, normal"


def _tracking_holds(n: dict[str, float]) -> bool:
    return n["theta13.rmse_piston_mm"] < 2.0 and n["theta35.rmse_piston_mm"] < 2.0


CLAIMS: list[Claim] = [
    # §2.2.4: the targets
    Claim("track_2hz", "§2.2.4", "2 Hz sine over most of the stroke: 2-5 mm RMSE good, < 1 mm excellent (MPC v1 additive, K_max 5 kN/m)",
          "2-5 mm (< 1 mm ideally)", "RMSE ≤ 5 mm", "testbed", _sine(2.0, "mpc-v1", **MPC5000),
          lambda n: n["rmse_mm"] <= 5.0, lambda n: f"{_f(n['rmse_mm'])} mm", (DATASHEET,)),
    Claim("track_5hz", "§2.2.4", "5 Hz sine within 10 % (impedance k = 10 kN/m / MPC v1 additive K_max 30 kN/m)",
          "≤ 10 % of the amplitude", "either ≤ 10 %", "testbed", _five_hz,
          lambda n: min(n["impedance_percent"], n["mpc_percent"]) <= 10.0,
          lambda n: f"{_f(n['impedance_percent'], '.0f')} % / {_f(n['mpc_percent'], '.0f')} %", (DATASHEET,)),
    Claim("interaction", "§2.2.4, §5.5, Fig. 49", "interaction force of the MPC under 50 N (release test, v1 additive, K_max 5 / 30 kN/m)",
          "< 50 N", "both < 50 N with App. A.4.3's 0.254 mm push", "testbed", _interaction,
          lambda n: max(n["5000"], n["30000"]) < 50.0,
          lambda n: f"{_f(n['5000'], '.1f')} / {_f(n['30000'], '.1f')} N (15 mm push: {_f(n['5000_15mm'], '.0f')} / {_f(n['30000_15mm'], '.0f')} N)",
          (DATASHEET,), note="the push size decides the force: read two ways, App. A.4.3's 0.01 in or a hand's push"),
    Claim("compliance", "§2.2.4", "stiffness under 4 N/mm at the actuator with damping under 100 N s/m (MPC v1 additive, K_max 3 kN/m, fitted K and B)",
          "K < 4000 N/m, B < 100 N s/m", "both", "testbed", _compliance,
          lambda n: n["k"] < 4000.0 and n["b"] < 100.0, lambda n: f"K {_f(n['k'], '.0f')} N/m, B {_f(n['b'], '.0f')} N s/m",
          (DATASHEET, DELAY, B_MAX_50)),
    # Chapter 4: the benchmarks (§4.3)
    Claim("smc_stiff", "§4.3.3, Figs. 34, 38", "SMC always stiff (λ = 20, 50, 75 1/s: fitted K)", "never below 5000 N/m",
          "every K ≥ 5000 N/m", "testbed", _sweep("impedance", "smc", "lambda_per_s", (20.0, 50.0, 75.0), "stiffness_n_per_m"),
          lambda n: min(n.values()) >= 5000.0, lambda n: " / ".join(f"{_f(v, '.0f')}" for v in n.values()) + " N/m",
          (DATASHEET, DELAY, THIN_LAYER)),
    Claim("smc_accurate", "§4.3.3", "SMC mostly accurate (λ = 20, 50, 75 1/s: 1 Hz RMSE)", "majority < 4 mm",
          "2 of 3 < 4 mm", "testbed", _sweep("sine", "smc", "lambda_per_s", (20.0, 50.0, 75.0), "rmse_mm"),
          lambda n: sum(v < 4.0 for v in n.values()) >= 2, lambda n: " / ".join(_f(v) for v in n.values()) + " mm",
          (DATASHEET,)),
    Claim("smc_chatter", "§4.3.2", "SMC's simulated error turns up again from λ ≈ 50 (chatter; 1 Hz RMSE at λ = 30, 50, 75, 100)",
          "minimum at λ ≈ 50", "smallest RMSE at λ = 50", "testbed",
          _sweep("sine", "smc", "lambda_per_s", (30.0, 50.0, 75.0, 100.0), "rmse_mm"),
          lambda n: min(n, key=n.get) == "50", lambda n: " / ".join(_f(v) for v in n.values()) + " mm", (DATASHEET, DELAY, THIN_LAYER)),
    Claim("lqr_stiff", "§4.3.3, Figs. 34, 38", "LQR never below ~3 kN/m (Q = 1e6 ... 1e9: fitted K)", "≥ ~3000 N/m",
          "every K ≥ 2700 N/m (~3 kN/m, 10 %)", "testbed",
          _sweep("impedance", "lqt", "q_position", (1e6, 1e7, 1e8, 1e9), "stiffness_n_per_m"),
          lambda n: min(n.values()) >= 2700.0, lambda n: " / ".join(_f(v, '.0f') for v in n.values()) + " N/m", (DATASHEET, DELAY)),
    Claim("lqr_bandwidth", "§4.3.3, Fig. 38", "LQR's bandwidth (Q = 1e7, 1e8)", "3-5 Hz", "both in 3-5 Hz", "testbed",
          _bandwidths((("1e7", ("lqt", {"q_position": 1e7})), ("1e8", ("lqt", {"q_position": 1e8})))),
          lambda n: all(3.0 <= n[q] <= 5.0 and n[q + "_crossed"] for q in ("1e7", "1e8")),
          lambda n: " / ".join(_bw_text(n[q], n[q + "_crossed"]) for q in ("1e7", "1e8")) + " Hz", (DATASHEET, DELAY)),
    Claim("stiff_bandwidth", "§4.3.3, Fig. 38", "PID (K_p 15 kN/m) and impedance (k = 10 kN/m) bandwidth at the stiff end",
          "4-10 Hz", "both in 4-10 Hz", "testbed",
          _bandwidths((("pid", ("pid", {"kp_n_per_m": 15000.0})), ("impedance", ("impedance", {"stiffness_n_per_m": 10000.0})))),
          lambda n: all(4.0 <= n[k] <= 10.0 and n[k + "_crossed"] for k in ("pid", "impedance")),
          lambda n: " / ".join(_bw_text(n[k], n[k + "_crossed"]) for k in ("pid", "impedance")) + " Hz", (DATASHEET, DELAY)),
    Claim("imp_bandwidth", "§4.3.3, §5.5", "impedance control's bandwidth below 3000 N/m (k = 2000 N/m)", "< 1 Hz",
          "< 1 Hz", "testbed", _bandwidths((("k2000", ("impedance", {"stiffness_n_per_m": 2000.0})),)),
          lambda n: n["k2000"] < 1.0 and bool(n["k2000_crossed"]),
          lambda n: _bw_text(n["k2000"], n["k2000_crossed"]) + " Hz", (DATASHEET,)),
    Claim("hold_force", "§4.3.3, Fig. 36", "the most accurate benchmarks' interaction force (release test, 15 mm push: PID K_p 15 kN/m, impedance k = 10 kN/m)",
          "150-200 N", "the larger within 150-200 N ± 25 %", "testbed", _hold_forces,
          lambda n: 112.5 <= max(n.values()) <= 250.0, lambda n: f"{_f(n['pid'], '.0f')} / {_f(n['impedance'], '.0f')} N",
          (DATASHEET, NO_INTEGRAL), note="PID's integral winds up against the push to its 250 N limit (docs/benchmarks.md)"),
    Claim("release_target", "§4.3.3, Fig. 37", "only impedance control approaches zero overshoot and steady-state error after release (|overshoot| + SS error, default gains, 15 mm push)",
          "impedance nearest zero", "impedance's is the smallest and < 1 mm", "testbed", _release_targets,
          lambda n: min(n, key=n.get) == "impedance" and n["impedance"] < 1.0,
          lambda n: " / ".join(f"{k} {_f(v)}" for k, v in n.items()) + " mm", (DATASHEET,)),
    Claim("lqr_plateau", "§4.3.3, Fig. 32", "LQR's 1 Hz RMSE plateaus with Q (Q = 1e6 ... 1e9)", "plateau after a certain Q",
          "RMSE(1e9) / RMSE(1e8) ≥ 0.8", "testbed", _sweep("sine", "lqt", "q_position", (1e6, 1e7, 1e8, 1e9), "rmse_mm"),
          lambda n: n["1e+09"] / n["1e+08"] >= 0.8, lambda n: " / ".join(_f(v) for v in n.values()) + " mm",
          (DATASHEET,)),
    Claim("gap", "§4.3.4", "benchmarks below 5000 N/m cannot track within 4 mm (impedance k = 3 kN/m, PID K_p 3 kN/m: RMSE at fitted K)",
          "'difficult to impossible'", "every one with K < 5000 N/m has RMSE ≥ 4 mm", "testbed", _gap,
          lambda n: all(n[f"{c}_rmse"] >= 4.0 for c in ("impedance", "pid") if n[f"{c}_k"] < 5000.0),
          lambda n: f"{_f(n['impedance_rmse'])} mm at {_f(n['impedance_k'], '.0f')} / {_f(n['pid_rmse'])} mm at {_f(n['pid_k'], '.0f')} N/m",
          (DATASHEET,)),
    Claim("mpc_target", "§4.3.4", "MPC usable down to 2000 N/m (v1 additive, K_max 2 kN/m)", "2-4 mm at ≤ 2000 N/m",
          "RMSE ≤ 4 mm, fitted K ≤ 2500 N/m", "testbed", _mpc_low_bound,
          lambda n: n["rmse_mm"] <= 4.0 and n["k"] <= 2500.0, lambda n: f"{_f(n['rmse_mm'])} mm at {_f(n['k'], '.0f')} N/m",
          (DATASHEET,)),
    # Chapter 5: the MPC
    Claim("generic_cascade", "§5.4.1.2, Fig. 43", "cascaded beats additive compensation on the generic plant (eq. 93), more so as β0 falls (β0 = 200, 30, 5 1/s)",
          "cascaded best, margin grows", "additive/cascaded > 1 at every β0 and growing", "generic", _generic, _generic_holds,
          lambda n: " / ".join(f"{_f(n[f'{b}.additive'] / n[f'{b}.cascaded'], '.1f')}x" for b in ("200", "30", "5"))),
    Claim("pneumatic_cascade", "§5.4.1.3, Fig. 44", "on the pneumatic model, unconstrained MPC v1: none / additive / cascaded (1 Hz RMSE)",
          "cascaded best; additive '1-mm order'", "cascaded < additive ≤ 2 mm", "testbed", _compensations("mpc-v1", **UNCONSTRAINED),
          lambda n: n["cascaded"] < n["additive"] <= 2.0, lambda n: " / ".join(_f(v) for v in n.values()) + " mm", (DATASHEET,)),
    Claim("band_cascade", "§5.4.1.3, Fig. 45", "with the impedance band (v2, K_max 3 kN/m) the cascade does no better than none",
          "cascaded = none", "|cascaded/none - 1| ≤ 10 %", "testbed", _compensations("mpc-v2", k_max_n_per_m=3000.0),
          lambda n: abs(n["cascaded"] / n["none"] - 1.0) <= 0.10, lambda n: " / ".join(_f(v) for v in n.values()) + " mm",
          (DATASHEET,)),
    Claim("friction_sim", "§5.4.2", "friction compensation on the measured velocity works in simulation (MPC v1 K_max 5 kN/m: measured / reference / none)",
          "effective in simulation", "measured ≤ 1.1 × reference", "testbed", _friction_velocity,
          lambda n: n["estimate"] <= 1.1 * n["reference"],
          lambda n: f"{_f(n['estimate'])} / {_f(n['reference'])} / {_f(n['none'])} mm", ("position sensor + differentiated velocity", DATASHEET)),
    Claim("friction_hw", "§5.4.2", "... and fails on the hardware (the rig's velocity was differentiated)", "fails; the reference velocity was used",
          "measured ≥ none (no better than no compensation)", "testbed", _friction_velocity,
          lambda n: n["estimate"] >= n["none"],
          lambda n: f"{_f(n['estimate'])} / {_f(n['reference'])} / {_f(n['none'])} mm", (SENSED_V, SENSED_V40, DELAY, DATASHEET)),
    Claim("friction_needed", "§5.5, Fig. 47", "friction compensation is necessary for the best MPC (v1 K_max 5 kN/m: none / additive / cascaded)",
          "necessary", "additive ≤ 0.7 × none", "testbed", _compensations("mpc-v1", k_max_n_per_m=5000.0),
          lambda n: n["additive"] <= 0.7 * n["none"], lambda n: " / ".join(_f(v) for v in n.values()) + " mm", (DATASHEET,)),
    Claim("v2_best", "§5.5", "the admittance constraint (v2) gives the best results (additive, K_max 5 kN/m: v1 / v2)",
          "v2 best", "v2 < v1", "testbed", _v1_v2, lambda n: n["v2"] < n["v1"],
          lambda n: f"{_f(n['v1'])} / {_f(n['v2'])} mm", (DATASHEET, "position sensor + differentiated velocity")),
    Claim("v2_bandwidth", "§5.5, Fig. 48", "v2's bandwidth at 2000-4000 N/m bounds (additive, K_max 2, 3 kN/m)", "3-4 Hz",
          "both round to 3-4 Hz (2.5-4.5)", "testbed",
          _bandwidths((("2000", ("mpc-v2", {"k_max_n_per_m": 2000.0, "friction": "additive"})),
                       ("3000", ("mpc-v2", {"k_max_n_per_m": 3000.0, "friction": "additive"})))),
          lambda n: all(2.5 <= n[k] < 4.5 and n[k + "_crossed"] for k in ("2000", "3000")),
          lambda n: " / ".join(_bw_text(n[k], n[k + "_crossed"]) for k in ("2000", "3000")) + " Hz", (DATASHEET, DELAY)),
    Claim("level_off", "§5.5, Fig. 50", "MPC's fitted stiffness levels off with a high bound (v1 additive, K_max 8 / 30 kN/m)",
          "levels at 3000-5000 N/m", "both in 3000-5000 N/m, within 10 % of each other", "testbed", _level_off,
          lambda n: all(3000.0 <= v <= 5000.0 for v in n.values()) and abs(n["30000"] / n["8000"] - 1.0) <= 0.1,
          lambda n: f"{_f(n['8000'], '.0f')} / {_f(n['30000'], '.0f')} N/m", (DATASHEET, DELAY)),
    Claim("admittance_bound", "§5.5, Fig. 51", "admittance-constrained MPC respects the bound in the perturbation stiffness; impedance control meets its target (release stiffness / bound: v2 at 3, 8 kN/m; impedance k = 3 kN/m)",
          "v2 ≤ bound, impedance ≈ target", "v2 ≤ 1.05 bound, impedance within 5 %", "testbed", _admittance_release,
          lambda n: n["v2_3000"] <= 1.05 and n["v2_8000"] <= 1.05 and abs(n["impedance_3000"] - 1.0) <= 0.05,
          lambda n: f"{_f(n['v2_3000'])} / {_f(n['v2_8000'])} / {_f(n['impedance_3000'])}", (DATASHEET,)),
    Claim("matches_benchmarks", "§5.5, Fig. 46", "MPC's tracking at least matches a benchmark's at the same stiffness (v1 additive K_max 3 kN/m vs impedance k = 3 kN/m: RMSE at fitted K)",
          "matches or improves", "MPC RMSE ≤ impedance's", "testbed", _matched, lambda n: n["mpc"] <= n["impedance"],
          lambda n: f"{_f(n['mpc'])} mm at {_f(n['mpc_k'], '.0f')} vs {_f(n['impedance'])} mm at {_f(n['impedance_k'], '.0f')} N/m",
          (DATASHEET, SIMPLE_IMPEDANCE)),
    Claim("best_mpc", "§5.5, §6.4.1", "the best MPC tracking (v1 additive, K_max 5 / 30 kN/m: 1 Hz RMSE)", "1-2 mm (hardware)",
          "the best in 0.75-2.5 mm (1-2 mm ± 25 %)", "testbed", _best_mpc,
          lambda n: 0.75 <= min(n.values()) <= 2.5, lambda n: f"{_f(n['5000'])} / {_f(n['30000'])} mm", (DATASHEET,)),
    Claim("sim_vs_hw", "§5.5", "the simulated accuracy was 'lower than what was measured in hardware' (MPC v1 additive K_max 5 kN/m)",
          "simulation and hardware differ", "this column's RMSE > the ideal plant's (simulation more accurate)", "testbed",
          _sim_vs_hardware, lambda n: n["rmse_mm"] > 1.05 * n["ideal_rmse_mm"], lambda n: f"{_f(n['rmse_mm'])} mm",
          (DATASHEET,), note="read two ways: lower accuracy, or lower error, in simulation; the next sentence (impedance control 'did better in practice') reads it as simulation more accurate"),
    Claim("dual_mode", "§5.3.5.3", "dual mode (terminal cost and constraints) changes performance little (v1 additive K_max 3 kN/m: without / with)",
          "no significant change", "within 10 %", "testbed", _dual, lambda n: abs(n["dual"] / n["plain"] - 1.0) <= 0.1,
          lambda n: f"{_f(n['plain'])} / {_f(n['dual'])} mm", (DATASHEET,)),
    Claim("horizons", "§5.3.5.2", "terminal-constraint horizons at 100 Hz (K_max 1 / 5 kN/m: k_u, k_x)", "k_u = 4, k_x = 3",
          "both bounds give (4, 3)", "generic", _horizons,
          lambda n: all((n[f"k_u_{k}"], n[f"k_x_{k}"]) == (4.0, 3.0) for k in ("1000", "5000")),
          lambda n: " / ".join(f"({_f(n[f'k_u_{k}'], '.0f')}, {_f(n[f'k_x_{k}'], '.0f')})" for k in ("1000", "5000")),
          (B2_SCRIPT,), note="the controller's velocity-form model (with the last input as a state) against the script's continuous augmentation"),
    # Chapter 6: the arm
    Claim("arm_tracking", "§6.4.1, Fig. 55", "simultaneous tracking: RMSE at the pistons (θ13 / θ35)", "under 2 mm",
          "both < 2 mm", "arm", _arm_tracking, _tracking_holds,
          lambda n: f"{_f(n['theta13.rmse_piston_mm'])} / {_f(n['theta35.rmse_piston_mm'])} mm",
          ("no feedforward", *ARM_PUSH_VARIANTS)),
    Claim("push_link3", "§6.4.2, Fig. 56", "9 N on link 3: peak θ13 deflection (push-induced) / θ35", "20-30° (30-50 % of 61°)",
          "θ13's peak in 20-30°", "arm", _arm_push("fig56", "link 3, centre of mass, down"),
          lambda n: 20.0 <= n["theta13.peak_deg"] <= 30.0, _push_text,
          ("no feedforward", *ARM_PUSH_VARIANTS, *(VARIANT + v + AT_B for v in (
              "pneuarm", "thesis", "no feedforward", "thesis, secant K", "thesis, integral 1e4"))),
          note="'peak disturbances' read from tracking plots: the peak includes the tracking error, the induced (against a twin without the push) does not; the thesis gives no place or direction"),
    Claim("push_link5", "§6.4.2, Fig. 57", "9 N on link 5: most of the compliance in θ13 (peak θ13 / θ35)", "θ13 > θ35",
          "θ13's peak > θ35's", "arm", _arm_push("fig57", "link 5, centre of mass, +x"),
          lambda n: n["theta13.peak_deg"] > n["theta35.peak_deg"], _push_text, ("no feedforward", *ARM_PUSH_VARIANTS)),
    Claim("impact_return", "§6.4.2, Fig. 58", "after large impacts the arm quickly returns to good tracking (RMSE over the last second vs Fig. 55's)",
          "returns to tracking", "each joint ≤ 2 × its Fig. 55 RMSE + 0.2°", "arm", _impacts,
          lambda n: all(n[f"{j}.last_second_rmse_deg"] <= 2 * n[f"fig55.{j}.rmse_deg"] + 0.2 for j in ("theta13", "theta35")),
          lambda n: f"{_f(n['theta13.last_second_rmse_deg'])}° / {_f(n['theta35.last_second_rmse_deg'])}°", ("no feedforward",)),
    Claim("impact_overshoot", "§6.4.2, Fig. 58", "θ13 occasionally overshoots on the return from a strike", "overshoots",
          "θ13's overshoot > its Fig. 55 largest error", "arm", _impacts,
          lambda n: n["theta13.overshoot_deg"] > n["fig55.theta13.max_error_deg"],
          lambda n: f"{_f(n['theta13.overshoot_deg'], '.1f')}° (free {_f(n['fig55.theta13.max_error_deg'], '.1f')}°)", ("no feedforward",)),
    Claim("range_pushes", "§6.4.2, Fig. 59", "θ13 tracked over most of its 61° range through pushes, not entering the singular position",
          "11-72° without singularity", "θ13 spans ≥ 49° (80 %) and stays above 11.5°", "arm", _arm("fig59"),
          lambda n: n["theta13.max_deg"] - n["theta13.min_deg"] >= 49.0 and n["theta13.min_deg"] > 11.5,
          lambda n: f"{_f(n['theta13.min_deg'], '.1f')}-{_f(n['theta13.max_deg'], '.1f')}°, arm ≥ {_f(n['min_moment_arm_mm'], '.1f')} mm",
          ("no feedforward",)),
    Claim("mpc_pid", "§6.4.2, Fig. 60", "MPC on θ13 beside a stiff PID on θ35: almost all compliance in the MPC joint (push-induced θ13 / θ35)",
          "almost all in θ13", "θ13 ≥ 4 × θ35", "arm", _arm("fig60"),
          lambda n: n["theta13.induced_deg"] >= 4.0 * n["theta35.induced_deg"],
          lambda n: f"{_f(n['theta13.induced_deg'], '.1f')}° / {_f(n['theta35.induced_deg'], '.1f')}°", ("no feedforward",)),
    Claim("bound_tracking", "§6.4.3, Fig. 61", "lowering θ35's bound (15, 10, 5 N m/rad) gradually impacts its tracking (θ35 RMSE per period)",
          "gradually worse", "RMSE rises from period to period", "arm", _arm("fig61"),
          lambda n: n["period1.theta35.rmse_deg"] < n["period2.theta35.rmse_deg"] < n["period3.theta35.rmse_deg"],
          lambda n: " / ".join(f"{_f(n[f'period{k}.theta35.rmse_deg'])}" for k in (1, 2, 3)) + "°", ("no feedforward",),
          note="the caption speaks of tracking; the push in each period measures the compliance instead (docs/arm_control.md)"),
    Claim("bound_theta13", "§6.4.3, Fig. 61", "... with a negligible effect on θ13 (θ13 RMSE per period)", "θ13 unaffected",
          "θ13's RMSE within ± 20 % over the periods", "arm", _arm("fig61"),
          lambda n: max(n[f"period{k}.theta13.rmse_deg"] for k in (1, 2, 3)) <= 1.2 * min(n[f"period{k}.theta13.rmse_deg"] for k in (1, 2, 3)),
          lambda n: " / ".join(f"{_f(n[f'period{k}.theta13.rmse_deg'])}" for k in (1, 2, 3)) + "°", ("no feedforward",)),
    Claim("theta13_bound", "§6.4.3, Fig. 62", "θ13's lowered bound raises its RMSE (40 N m/rad in the caption, 50 in the text, vs unbounded; θ35 held)",
          "raises the error", "both > 1.2 × unbounded", "arm", _fig62, _fig62_bound_holds,
          lambda n: f"{_f(n['40.theta13.rmse_before_deg'])} / {_f(n['50.theta13.rmse_before_deg'])} vs {_f(n['unbounded.theta13.rmse_before_deg'])}°",
          ("no feedforward",), note="caption 40 N m/rad, text 50: both run"),
    Claim("theta35_moves", "§6.4.3, Fig. 62", "θ35 starting to move has a negligible effect on θ13 (θ13 RMSE after 10.5 s: θ35 moving / held)",
          "negligible", "within ± 25 %", "arm", _fig62,
          lambda n: abs(n["40.theta13.rmse_after_deg"] / n["held.theta13.rmse_after_deg"] - 1.0) <= 0.25,
          lambda n: f"{_f(n['40.theta13.rmse_after_deg'])} / {_f(n['held.theta13.rmse_after_deg'])}°", ("no feedforward",)),
    Claim("torque_limit", "§6.3.2", "too high a torque limit is detrimental on θ35 (θ35 RMSE at half / full limit, 3 / 6 N m)",
          "half the limit better", "half < full", "arm", _torque_limit, lambda n: n["half"] < n["full"],
          lambda n: f"{_f(n['half'])} / {_f(n['full'])}° (largest θ35 command {_f(n.get('half_torque'))} / {_f(n.get('full_torque'))} N m)",
          ("no feedforward", *LINK5_LIMIT), note="the RMSE outside the pushes; the largest command over the same ticks"),
    Claim("tet", "§6.4.4", "two MPCs cost more than one (controller time per tick, mean: arm-mpc-pid / arm-track)",
          "1.5 / 4.3 ms (2.9x)", "ratio in 2-3.5", "arm", _tet,
          lambda n: 2.0 <= n["two"] / n["one"] <= 3.5,
          lambda n: f"{_f(n['one'])} / {_f(n['two'])} ms ({_f(n['two'] / n['one'], '.1f')}x)", (),
          note="a timing of this shared 2-core machine, not of the thesis's 1.4 GHz xPC target", hardware=False),
]
"""Every claim, in the thesis's order (the table's)."""


def claim(key: str) -> Claim:
    """The claim ``key`` (a ``KeyError`` names the known ones)."""
    for c in CLAIMS:
        if c.key == key:
            return c
    raise KeyError(f"claim {key!r}: not one of {[c.key for c in CLAIMS]}")

