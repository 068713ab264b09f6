"""Bad input (issue 11): every case exits 2 with one line on stderr that names the field (and
the file or flag), prints no traceback and leaves no file or folder behind.

The corpus covers CLI arguments, scenario files, ``--set`` overrides of run and experiment,
sweep files, plot inputs and output folders. The cases run in-process through
``pneuarm.cli.main`` (fast: everything fails in validation, nothing simulates);
``test_cli_process.py`` checks exit codes, Ctrl-C and closed pipes as real processes.
"""

from __future__ import annotations

import copy
import io
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from pneuarm.cli import main
from pneuarm.scenarios.overrides import toml_literal
from pneuarm.scenarios.schema import SCENARIO_DIR

DEL = object()  # remove a key


def dump(doc: dict, prefix: str = "") -> str:
    """A minimal TOML writer (scalars, tables, arrays of tables, inline tables)."""
    def lit(v):
        if isinstance(v, dict):
            return "{" + ", ".join(f"{k} = {lit(x)}" for k, x in v.items()) + "}"
        if isinstance(v, list):
            return "[" + ", ".join(lit(x) for x in v) + "]"
        return toml_literal(v)

    lines, tables = [], []
    for k, v in doc.items():
        if isinstance(v, dict):
            tables.append((k, v))
        elif isinstance(v, list) and v and all(isinstance(x, dict) for x in v):
            tables.append((k, v))
        else:
            lines.append(f"{k} = {lit(v)}")
    out = "\n".join(lines) + "\n"
    for k, v in tables:
        name = f"{prefix}{k}"
        if isinstance(v, list):
            for item in v:
                out += f"\n[[{name}]]\n" + dump(item, f"{name}.")
        else:
            out += f"\n[{name}]\n" + dump(v, f"{name}.")
    return out


def variant(base: str, **changes) -> str:
    """A scenario file: ``scenarios/<base>.toml`` with dotted keys (``__`` for ``.``) changed."""
    doc = copy.deepcopy(tomllib.loads((SCENARIO_DIR / f"{base}.toml").read_text()))
    for key, value in changes.items():
        path = key.split("__")
        node = doc
        for p in path[:-1]:
            node = node.setdefault(p, {})
        if value is DEL:
            node.pop(path[-1], None)
        else:
            node[path[-1]] = value
    return dump(doc)


def results_parquet(**drop) -> bytes:
    """A small valid sweep results table (or one without the ``drop`` columns)."""
    rows = [dict(run_id=f"r{i}", config_id=f"c{i}", controller="pid", status="ok", operating_point=0,
                 experiment="sine", rmse_mm=1.0 + i, nrmsve=1.0, stiffness_n_per_m=1000.0 * (i + 1),
                 dominant_value=float(i)) for i in range(4)]
    table = pa.Table.from_pylist([{k: v for k, v in r.items() if k not in drop} for r in rows])
    buf = io.BytesIO()
    pq.write_table(table, buf)
    return buf.getvalue()


def failed_parquet() -> bytes:
    table = pa.Table.from_pylist([dict(run_id="r", config_id="c", controller="pid", status="failed",
                                       operating_point=0, rmse_mm=None)])
    buf = io.BytesIO()
    pq.write_table(table, buf)
    return buf.getvalue()


SWEEP = """name = "t"
seed = 0
experiments = ["sine"]
operating_points = [0]
[experiment.sine]
duration_s = 2.0
[[controllers]]
name = "pid"
[controllers.grid]
kp_n_per_m = [3000.0, 6000.0]
"""


def sweep(old: str = "", new: str = "", append: str = "") -> str:
    assert old in SWEEP
    return SWEEP.replace(old, new, 1) + append


@dataclass
class Case:
    id: str
    argv: list[str]
    expect: list[str]
    files: dict[str, str | bytes] = field(default_factory=dict)


TB, ARM = "testbed-sine", "arm-track"
RUN_FILE = ["run", "--scenario", "{d}/s.toml", "--out", "{d}/out"]


def file_case(id_: str, content: str | bytes, *expect: str) -> Case:
    return Case(id_, RUN_FILE, ["s.toml", *expect], {"s.toml": content})


def set_case(id_: str, scenario: str, item: str, *expect: str) -> Case:
    return Case(id_, ["run", "--scenario", scenario, "--set", item, "--out", "{d}/out"],
                [f"--set {item}", *expect])


def exp_case(id_: str, item: str, *expect: str, name: str = "sine") -> Case:
    return Case(id_, ["experiment", name, "--controller", "pid", "--set", item, "--out", "{d}/out"],
                list(expect))


def sweep_case(id_: str, content: str | bytes, *expect: str) -> Case:
    return Case(id_, ["sweep", "{d}/sw.toml", "--out", "{d}/out", "--workers", "0"],
                ["sw.toml", *expect], {"sw.toml": content})


def plot_case(id_: str, argv: list[str], files: dict, *expect: str) -> Case:
    return Case(id_, ["plot", *argv], list(expect), files)


OK_PARQUET = {"r.parquet": results_parquet()}
STEPS = dict(controller={"name": "open-loop"}, x0_m=0.0254,
             reference={"kind": "steps", "levels_v": [5.25, 6.0], "period_s": 0.5})

CASES = [
    # ---- CLI arguments ----------------------------------------------------------------------
    Case("no-command", [], ["COMMAND"]),
    Case("unknown-command", ["runn"], ["invalid choice: 'runn'"]),
    Case("duration-not-a-number", ["run", "--duration", "abc"], ["--duration", "'abc'"]),
    Case("duration-negative", ["run", "--duration", "-1"], ["--duration -1.0"]),
    Case("duration-zero", ["run", "--duration", "0"], ["--duration 0.0"]),
    Case("duration-nan", ["run", "--duration", "nan"], ["--duration nan"]),
    Case("duration-inf", ["run", "--duration", "inf"], ["--duration inf"]),
    Case("duration-huge", ["run", "--duration", "1e9"], ["--duration 1000000000.0"]),
    Case("unknown-scenario", ["run", "--scenario", "nope"], ["unknown scenario 'nope'"]),
    Case("scenario-typo", ["run", "--scenario", "testbed-sin"], ["did you mean 'testbed-sine'"]),
    Case("scenario-file-missing", ["run", "--scenario", "{d}/missing.toml"], ["missing.toml", "no such file"]),
    Case("scenario-is-a-directory", ["run", "--scenario", "{d}/sub/"], ["sub", "is a directory"],
         {"sub/keep.txt": "x"}),
    Case("unknown-option", ["run", "--bogus"], ["--bogus"]),
    Case("set-without-value", ["run", "--set"], ["--set", "expected one argument"]),
    Case("set-not-key-value", ["run", "--set", "bogus"], ["--set 'bogus'", "key=value"]),
    Case("set-empty-key", ["run", "--set", "=3"], ["--set '=3'", "empty key"]),
    Case("set-empty-value", ["run", "--set", "duration_s="], ["--set 'duration_s='", "no value"]),
    Case("set-empty-key-part", ["run", "--set", "plant..x=1"], ["plant..x=1", "empty key"]),
    Case("experiment-unknown", ["experiment", "nope", "--controller", "pid"], ["unknown experiment 'nope'", "impedance"]),
    Case("experiment-no-controller", ["experiment", "sine"], ["--controller"]),
    Case("experiment-unknown-controller", ["experiment", "sine", "--controller", "nope"], ["controller = 'nope'"]),
    Case("experiment-controller-typo", ["experiment", "sine", "--controller", "pidd"], ["did you mean 'pid'"]),
    Case("experiment-operating-point-index", ["experiment", "sine", "--controller", "pid",
                                              "--operating-point", "99"], ["operating point 99"]),
    Case("experiment-operating-point-name", ["experiment", "sine", "--controller", "pid",
                                             "--operating-point", "middle"], ["operating point 'middle'"]),
    Case("experiment-seed-text", ["experiment", "sine", "--controller", "pid", "--seed", "x"], ["--seed", "'x'"]),
    Case("experiment-seed-negative", ["experiment", "sine", "--controller", "pid", "--seed", "-1"], ["seed = -1"]),
    Case("sweep-no-file", ["sweep"], ["file"]),
    Case("sweep-workers-text", ["sweep", "x.toml", "--workers", "x"], ["--workers", "'x'"]),
    Case("sweep-workers-negative", ["sweep", "{d}/sw.toml", "--workers", "-1", "--out", "{d}/out"],
         ["--workers -1"], {"sw.toml": SWEEP}),
    Case("bench-unknown", ["bench", "gpu"], ["invalid choice: 'gpu'"]),
    Case("params-unknown-plant", ["params", "--plant", "moon"], ["--plant", "'moon'"]),
    Case("controllers-unknown", ["controllers", "nope"], ["controller = 'nope'"]),
    Case("controllers-unknown-plant", ["controllers", "pid", "--plant", "moon"], ["--plant", "'moon'"]),
    Case("plot-no-args", ["plot"], ["results"]),
    Case("plot-no-y", ["plot", "{d}/r.parquet", "--x", "rmse_mm"], ["--y"], OK_PARQUET),
    # ---- scenario files: testbed ------------------------------------------------------------
    file_case("duration-text", variant(TB, duration_s="ten"), "duration_s = 'ten'"),
    file_case("duration-negative-file", variant(TB, duration_s=-1.0), "duration_s = -1.0"),
    file_case("duration-missing", variant(TB, duration_s=DEL), "duration_s: missing"),
    file_case("seed-fraction", variant(TB, seed=1.5), "seed = 1.5", "integer"),
    file_case("seed-negative", variant(TB, seed=-3), "seed = -3"),
    file_case("seed-bool", variant(TB, seed=True), "seed = True"),
    file_case("top-key-typo", variant(TB, duraton_s=3.0), "duraton_s", "did you mean 'duration_s'"),
    file_case("plant-as-string", variant(TB, plant="testbed"), "plant.name"),
    file_case("plant-unknown", variant(TB, plant__name="moon"), "plant.name = 'moon'"),
    file_case("mass-zero", variant(TB, plant__moving_mass_kg=0.0), "plant.moving_mass_kg = 0.0"),
    file_case("mass-text", variant(TB, plant__moving_mass_kg="3"), "plant.moving_mass_kg = '3'", "number"),
    file_case("valve-key-typo", variant(TB, plant__actuator={"valve": {"area_max": 1e-6}}),
              "plant.actuator.valve.area_max", "did you mean 'plant.actuator.valve.area_max_m2'"),
    file_case("rod-wider-than-bore", variant(TB, plant__actuator={"cylinder": {"rod_m": 0.05}}),
              "plant.actuator.cylinder.rod_m = 0.05"),
    file_case("actuator-not-a-table", variant(TB, plant__actuator=5), "plant.actuator"),
    file_case("preset-unknown", variant(TB, plant__preset="labbench"), "plant.preset = 'labbench'"),
    file_case("noise-negative", variant(TB, sensors__position_noise_m=-1.0), "sensors.position_noise_m = -1.0"),
    file_case("sensor-unknown", variant(TB, sensors__noise=1.0), "sensors.noise", "unknown key"),
    file_case("controller-missing", variant(TB, controller=DEL), "controller.name: missing"),
    file_case("controller-unknown", variant(TB, controller={"name": "nope"}), "controller.name = 'nope'"),
    file_case("gain-bool", variant(TB, controller__kp_n_per_m=True), "controller.kp_n_per_m = True"),
    file_case("gain-negative", variant(TB, controller__kp_n_per_m=-5.0), "controller.kp_n_per_m = -5.0"),
    file_case("gain-typo", variant(TB, controller__kp=5.0), "controller.kp", "did you mean"),
    file_case("rate-not-dividing", variant(TB, controller__rate_hz=300.0), "controller.rate_hz = 300.0",
              "must divide"),
    file_case("force-loop-choice", variant(TB, controller__force_loop="magic"),
              "controller.force_loop = 'magic'"),
    file_case("reference-missing", variant(TB, reference=DEL), "reference: missing"),
    file_case("reference-kind-unknown", variant(TB, reference__kind="square"), "reference.kind = 'square'"),
    file_case("reference-kind-typo", variant(TB, reference__kind="sin"), "did you mean 'sine'"),
    file_case("freq-zero", variant(TB, reference__freq_hz=0.0), "reference.freq_hz = 0.0"),
    file_case("freq-text", variant(TB, reference__freq_hz="abc"), "reference.freq_hz = 'abc'"),
    file_case("freq-above-nyquist", variant(TB, reference__freq_hz=1e4), "reference.freq_hz = 10000.0"),
    file_case("amplitude-negative", variant(TB, reference__amplitude_m=-0.01), "reference.amplitude_m = -0.01"),
    file_case("amplitude-leaves-stroke", variant(TB, reference__amplitude_m=0.03), "reference",
              "amplitude_m = 0.03", "outside the stroke range"),
    file_case("bias-missing", variant(TB, reference__bias_m=DEL), "reference.bias_m: missing"),
    file_case("start-after-run", variant(TB, reference__t0_s=20.0), "reference.t0_s = 20.0", "in the run"),
    file_case("degrees-on-testbed", variant(TB, reference__bias_deg=10.0), "reference.bias_deg",
              "did you mean 'reference.bias_m'"),
    file_case("x0-outside", variant(TB, x0_m=1.0), "x0_m = 1.0"),
    file_case("steps-for-pid", variant(TB, reference={"kind": "steps", "levels_v": [5.0], "period_s": 1.0}),
              "reference.kind = 'steps'"),
    file_case("open-loop-with-sine", variant(TB, controller={"name": "open-loop"}, x0_m=0.02),
              "reference.kind = 'sine'", "'steps'"),
    file_case("levels-empty", variant(TB, **{**STEPS, "reference": {**STEPS["reference"], "levels_v": []}}),
              "reference.levels_v = []"),
    file_case("levels-beyond-valve", variant(TB, **{**STEPS, "reference": {**STEPS["reference"],
                                                                           "levels_v": [5.0, 12.0]}}),
              "reference.levels_v", "12 V"),
    file_case("steps-period-zero", variant(TB, **{**STEPS, "reference": {**STEPS["reference"], "period_s": 0.0}}),
              "reference.period_s = 0.0"),
    file_case("open-loop-without-x0", variant(TB, **{**STEPS, "x0_m": DEL}), "x0_m: missing"),
    file_case("testbed-push-link", variant(TB, pushes=[{"link": "link3", "start_s": 1.0, "duration_s": 1.0,
                                                        "force_n": [5.0, 0.0, 0.0]}]),
              "pushes.0.link = 'link3'", "['cart']"),
    file_case("testbed-push-incomplete", variant(TB, pushes=[{"link": "cart"}]), "pushes.0.start_s: missing"),
    file_case("testbed-with-impacts", variant(TB, impacts=[{"link": "cart"}]), "impacts", "no such events"),
    file_case("testbed-two-shakers", variant(TB, shakers=[{"mode": "force", "engage_s": 1.0}] * 2),
              "shakers: 2 entries", "at most 1"),
    file_case("testbed-shaker-mode", variant(TB, shakers=[{"mode": "hold", "engage_s": 1.0}]),
              "shakers.0.mode = 'hold'"),
    file_case("testbed-shaker-field-of-other-mode", variant(TB, shakers=[
        {"mode": "force", "engage_s": 1.0, "position_m": 0.02}]), "shakers.0.position_m = 0.02", "mode = 'force'"),
    file_case("testbed-shaker-no-position", variant(TB, shakers=[{"mode": "position", "engage_s": 1.0}]),
              "shakers.0.position_m: missing"),
    file_case("testbed-shaker-position-outside", variant(TB, shakers=[
        {"mode": "position", "engage_s": 1.0, "position_m": 0.06}]), "shakers.0.position_m = 0.06", "range"),
    file_case("testbed-shaker-release-first", variant(TB, shakers=[
        {"mode": "force", "engage_s": 2.0, "release_s": 1.0, "force_n": 5.0}]), "shakers.0.release_s = 1.0"),
    file_case("testbed-bound-param", variant(TB, bound_changes=[{"t_s": 1.0, "joint": "x", "params": {"kp": 1.0}}]),
              "bound_changes.0.params.kp", "did you mean 'kp_n_per_m'"),
    file_case("testbed-bound-on-pid", variant(TB, bound_changes=[{"t_s": 1.0, "joint": "x",
                                                                  "params": {"kp_n_per_m": 1.0}}]),
              "bound_changes.0.params.kp_n_per_m", "controller 'pid' cannot change it during a run"),
    file_case("arm-bound-not-a-bound", variant("arm-stiffness-steps", bound_changes=[
        {"t_s": 10.0, "joint": "theta35", "params": {"horizon": 10}}]),
        "bound_changes.0.params.horizon", "cannot change it during a run", "k_max_nm_per_rad"),
    file_case("testbed-bound-axis", variant(TB, bound_changes=[
        {"t_s": 1.0, "joint": "theta13", "params": {"kp_n_per_m": 1.0}}]), "bound_changes.0.joint = 'theta13'", "['x']"),
    file_case("event-array-typo", variant(TB, pushs=[{"link": "cart"}]), "pushs", "did you mean 'pushes'"),
    file_case("description-number", variant(TB, description=5), "description = 5"),
    file_case("toml-syntax", "duration_s = = 3\n", "not valid TOML"),
    file_case("binary-file", bytes(range(256)) * 4, "not a text"),
    file_case("empty-file", "", "plant.name: missing"),
    # ---- scenario files: arm -----------------------------------------------------------------
    file_case("arm-unknown-joint", variant(ARM, joints__theta99={"feedforward": "none"}),
              "joints.theta99.feedforward", "unknown key"),
    file_case("arm-joint-missing", variant(ARM, joints__theta13=DEL), "joints.theta13: missing"),
    file_case("arm-open-loop-joint", variant(ARM, joints__theta13__controller={"name": "open-loop"}),
              "joints.theta13.controller.name = 'open-loop'", "force (torque) output"),
    file_case("arm-smc-joint", variant(ARM, joints__theta13__controller={"name": "smc"}),
              "joints.theta13.controller.name = 'smc'", "force (torque) output"),
    file_case("arm-piston-friction-option",
              variant(ARM, joints__theta35__controller__friction="cascaded"),
              "joints.theta35.controller.friction = 'cascaded'", "piston units"),
    file_case("arm-kmax-negative", variant(ARM, joints__theta13__controller__k_max_nm_per_rad=-1.0),
              "joints.theta13.controller.k_max_nm_per_rad = -1.0"),
    file_case("arm-horizon-fraction", variant(ARM, joints__theta13__controller__horizon=1.5),
              "joints.theta13.controller.horizon = 1.5", "integer"),
    file_case("arm-bool-as-int", variant(ARM, joints__theta13__controller__dual_mode=1),
              "joints.theta13.controller.dual_mode = 1", "true or false"),
    file_case("arm-feedforward-choice", variant(ARM, joints__theta13__feedforward="all"),
              "joints.theta13.feedforward = 'all'"),
    file_case("arm-model-update-negative", variant(ARM, joints__theta13__model_update_s=-1.0),
              "joints.theta13.model_update_s = -1.0"),
    file_case("arm-model-update-pid", variant(ARM, joints__theta13__controller={"name": "pid"},
                                              joints__theta13__model_update_s=0.1),
              "joints.theta13.model_update_s = 0.1", "no model"),
    file_case("arm-theta13-range", variant(ARM, joints__theta13__reference__amplitude_deg=40.0),
              "joints.theta13.reference", "amplitude_deg = 40.0", "theta13 range"),
    file_case("arm-theta35-range", variant(ARM, joints__theta35__reference__bias_deg=0.0),
              "joints.theta35.reference", "bias_deg = 0.0", "theta35 range"),
    file_case("arm-metres-on-joint", variant(ARM, joints__theta13__reference__bias_m=0.7),
              "joints.theta13.reference.bias_m", "did you mean 'joints.theta13.reference.bias_deg'"),
    file_case("arm-impact-speed-zero", variant("arm-impacts", impacts=[
        {"link": "link5", "start_s": 4.0, "speed_m_per_s": 0.0, "direction": [1.0, 0.0, 0.0]}]),
        "impacts.0.speed_m_per_s = 0.0"),
    file_case("arm-impact-direction-zero", variant("arm-impacts", impacts=[
        {"link": "link5", "start_s": 4.0, "speed_m_per_s": 0.5, "direction": [0.0, 0.0, 0.0]}]),
        "impacts.0.direction", "not be zero"),
    file_case("arm-impact-direction-2d", variant("arm-impacts", impacts=[
        {"link": "link5", "start_s": 4.0, "speed_m_per_s": 0.5, "direction": [1.0, 0.0]}]),
        "impacts.0.direction", "3 numbers"),
    file_case("arm-impact-link", variant("arm-impacts", impacts=[
        {"link": "link4", "start_s": 4.0, "speed_m_per_s": 0.5, "direction": [1.0, 0.0, 0.0]}]),
        "impacts.0.link = 'link4'"),
    file_case("arm-impact-after-run", variant("arm-impacts", impacts=[
        {"link": "link5", "start_s": 100.0, "speed_m_per_s": 0.5, "direction": [1.0, 0.0, 0.0]}]),
        "impacts.0.start_s = 100.0", "in the run"),
    file_case("arm-impact-no-speed", variant("arm-impacts", impacts=[
        {"link": "link5", "start_s": 4.0, "direction": [1.0, 0.0, 0.0]}]),
        "impacts.0.speed_m_per_s: missing"),
    file_case("arm-impact-field-typo", variant("arm-impacts", impacts=[
        {"link": "link5", "start_s": 4.0, "sped_m_per_s": 0.5, "direction": [1.0, 0.0, 0.0]}]),
        "impacts.0.sped_m_per_s", "did you mean 'speed_m_per_s'"),
    file_case("arm-push-huge", variant("arm-push-link3", pushes=[
        {"link": "link3", "start_s": 5.0, "duration_s": 2.0, "force_n": [1e6, 0.0, 0.0]}]),
        "pushes.0.force_n"),
    file_case("arm-push-duration-zero", variant("arm-push-link3", pushes=[
        {"link": "link3", "start_s": 5.0, "duration_s": 0.0, "force_n": [0.0, 0.0, -9.0]}]),
        "pushes.0.duration_s = 0.0"),
    file_case("arm-push-before-start", variant("arm-push-link3", pushes=[
        {"link": "link3", "start_s": -1.0, "duration_s": 2.0, "force_n": [0.0, 0.0, -9.0]}]),
        "pushes.0.start_s = -1.0"),
    file_case("arm-push-past-end", variant("arm-push-link3", pushes=[
        {"link": "link3", "start_s": 19.0, "duration_s": 2.0, "force_n": [0.0, 0.0, -9.0]}]),
        "pushes.0.duration_s = 2.0", "after the run"),
    file_case("arm-push-ramp", variant("arm-push-link3", pushes=[
        {"link": "link3", "start_s": 5.0, "duration_s": 0.2, "force_n": [0.0, 0.0, -9.0], "ramp_s": 0.2}]),
        "pushes.0.ramp_s = 0.2"),
    file_case("arm-pushes-not-array", variant("arm-push-link3", pushes=5), "pushes = 5"),
    file_case("arm-bound-joint", variant("arm-stiffness-steps", bound_changes=[
        {"t_s": 10.0, "joint": "theta99", "params": {"k_max_nm_per_rad": 10.0}}]),
        "bound_changes.0.joint = 'theta99'"),
    file_case("arm-bound-param", variant("arm-stiffness-steps", bound_changes=[
        {"t_s": 10.0, "joint": "theta35", "params": {"k_max": 10.0}}]),
        "bound_changes.0.params.k_max", "did you mean 'k_max_nm_per_rad'"),
    file_case("arm-bound-value", variant("arm-stiffness-steps", bound_changes=[
        {"t_s": 10.0, "joint": "theta35", "params": {"k_max_nm_per_rad": -1.0}}]),
        "bound_changes.0.params.k_max_nm_per_rad = -1.0"),
    file_case("arm-bound-time", variant("arm-stiffness-steps", bound_changes=[
        {"t_s": 50.0, "joint": "theta35", "params": {"k_max_nm_per_rad": 10.0}}]),
        "bound_changes.0.t_s = 50.0"),
    file_case("arm-bound-empty", variant("arm-stiffness-steps", bound_changes=[
        {"t_s": 10.0, "joint": "theta35", "params": {}}]), "bound_changes.0.params = {}"),
    file_case("arm-actuator-cylinder", variant(ARM, plant__actuator={"cylinder": {"bore_m": 0.02}}),
              "plant.actuator.cylinder.bore_m", "plant.arm.cylinder1"),
    file_case("arm-force-noise", variant(ARM, sensors={"force_noise_n": 1.0}), "sensors.force_noise_n",
              "no force sensor"),
    file_case("arm-top-level-controller", variant(ARM, controller={"name": "pid"}), "controller.name",
              "joints.theta13.controller.name"),
    file_case("arm-link-negative", variant(ARM, plant__arm={"l_ab_m": -1.0}), "plant.arm.l_ab_m = -1.0"),
    # ---- --set on run ------------------------------------------------------------------------
    set_case("arm-set-controller-param", ARM, "controller.k_max_n_per_m=10",
             "controller.k_max_nm_per_rad'"),
    set_case("arm-set-controller-name", ARM, "controller=pid", "joints.theta13.controller.name"),
    set_case("arm-set-reference", ARM, "reference.freq_hz=3", "joints.theta13.reference.freq_hz"),
    set_case("arm-set-nonexistent", ARM, "joints.theta13.controller.nonexistent=1",
             "'joints.theta13.controller.nonexistent' is not a key"),
    set_case("arm-set-piston-unit-name", ARM, "joints.theta13.controller.k_max_n_per_m=3",
             "'joints.theta13.controller.k_max_n_per_m' is not a key",
             "did you mean 'joints.theta13.controller.k_max_nm_per_rad'"),
    set_case("arm-set-old-grammar", ARM, "joints.theta13.params.k_max_n_per_m=3",
             "'joints.theta13.params.k_max_n_per_m' is not a key"),
    set_case("arm-set-no-plant-prefix", ARM, "arm.cylinder1.bore_m=0.02", "did you mean 'plant.arm.cylinder1.bore_m'"),
    set_case("testbed-set-old-prefix", TB, "testbed.actuator.valve.area_max_m2=1.8e-6",
             "did you mean 'plant.actuator.valve.area_max_m2'"),
    set_case("set-seed-fraction", ARM, "seed=1.5", "seed = 1.5"),
    set_case("set-seed-bool", ARM, "seed=true", "seed = True"),
    set_case("set-duration-word", ARM, 'duration_s="ten"', "duration_s = 'ten'"),
    set_case("set-duration-bare-word", TB, "duration_s=abc", "duration_s = 'abc'"),
    set_case("set-horizon-fraction", ARM, "joints.theta13.controller.horizon=1.5", "horizon = 1.5", "integer"),
    set_case("set-gain-bool-arm", ARM, "joints.theta13.controller.k_max_nm_per_rad=true", "k_max_nm_per_rad = True"),
    set_case("set-gain-bool-testbed", TB, "controller.kp_n_per_m=true", "controller.kp_n_per_m = True"),
    set_case("set-freq-text", TB, "reference.freq_hz=abc", "reference.freq_hz = 'abc'"),
    set_case("set-amplitude-range", TB, "reference.amplitude_m=0.05", "outside the stroke range"),
    set_case("set-joint-range", ARM, "joints.theta13.reference.amplitude_deg=40", "theta13 range"),
    set_case("set-controller-typo", ARM, "joints.theta13.controller=pidd", "did you mean 'pid'"),
    set_case("set-feedforward-choice", ARM, "joints.theta13.feedforward=all", "feedforward = 'all'"),
    set_case("set-arm-actuator-cylinder", ARM, "plant.actuator.cylinder.bore_m=0.02", "plant.arm.cylinder1"),
    set_case("set-arm-force-noise", ARM, "sensors.force_noise_n=1", "no force sensor"),
    set_case("set-open-loop-on-sine", TB, "controller=open-loop", "'steps'"),
    set_case("set-kind-without-fields", TB, "reference.kind=chirp", "reference.bias_m: missing"),
    set_case("set-description", TB, "description=x", "'description' is not a key"),
    set_case("set-plant-name", TB, "plant.name=arm", "'plant.name' is not a key"),
    set_case("set-joint-on-testbed", TB, "joints.theta13.controller.kp_nm_per_rad=1", "is not a key of this testbed"),
    set_case("set-kmax-negative", ARM, "joints.theta13.controller.k_max_nm_per_rad=-3", "k_max_nm_per_rad = -3"),
    set_case("set-preset-unknown", TB, "plant.preset=lab", "plant.preset = 'lab'"),
    set_case("set-arm-preset-unknown", ARM, "plant.preset=hw", "plant.preset = 'hw'"),
    set_case("set-delay-fraction", TB, "plant.timing.control_delay_periods=0.5", "control_delay_periods = 0.5"),
    set_case("set-heat-negative", TB, "plant.actuator.gas.heat_time_constant_s=-1", "heat_time_constant_s = -1"),
    set_case("set-overrun-range", ARM, "plant.timing.overrun_probability=0.9", "overrun_probability = 0.9"),
    set_case("set-timestep-testbed", TB, "plant.timestep_s=0.003", "plant.timestep_s = 0.003", "must divide"),
    set_case("set-timestep-arm", ARM, "plant.arm.timestep_s=1.5e-4", "plant.arm.timestep_s = 0.00015", "must divide"),
    Case("set-twice", ["run", "--scenario", TB, "--set", "seed=1", "--set", "seed=2", "--out", "{d}/out"],
         ["--set seed=2", "seed is set twice", "--set seed=1"]),
    Case("set-duration-and-duration-flag", ["run", "--scenario", TB, "--duration", "1", "--set", "duration_s=abc",
                                            "--out", "{d}/out"], ["--set duration_s=abc", "--duration 1.0"]),
    set_case("set-event-force", "arm-push-link3", "pushes.0.force_n=[1e6, 0, 0]", "pushes.0.force_n", "exceeds"),
    set_case("set-event-field-typo", "arm-push-link3", "pushes.0.forse_n=1", "'pushes.0.forse_n' is not a key",
             "did you mean 'pushes.0.force_n'"),
    set_case("set-event-index", "arm-push-link3", "pushes.5.start_s=1", "'pushes.5.start_s' is not a key"),
    set_case("set-event-not-on-plant", TB, "impacts.0.start_s=1", "'impacts.0.start_s' is not a key"),
    set_case("set-event-append-incomplete", TB, "pushes.0.link=cart", "pushes.0.start_s: missing"),
    set_case("set-event-vector-length", "arm-push-link3", "pushes.1.force_n=[1, 2]", "pushes.1.force_n", "3 numbers"),
    set_case("set-bound-param-typo", "arm-stiffness-steps", "bound_changes.0.params.k_max=3",
             "'bound_changes.0.params.k_max' is not a key", "did you mean 'bound_changes.0.params.k_max_nm_per_rad'"),
    set_case("set-bound-param-value", "arm-stiffness-steps", "bound_changes.0.params.k_max_nm_per_rad=-3",
             "bound_changes.0.params.k_max_nm_per_rad = -3"),
    # ---- --set on experiment -----------------------------------------------------------------
    exp_case("exp-valve-area-text", "plant.actuator.valve.area_max_m2=abc", "plant.actuator.valve.area_max_m2 = 'abc'"),
    exp_case("exp-bare-gain", "kp_n_per_m=1", "did you mean 'controller.kp_n_per_m'"),
    exp_case("exp-preset-unknown", "plant.preset=lab", "plant.preset = 'lab'"),
    exp_case("exp-old-testbed-prefix", "testbed.moving_mass_kg=3", "did you mean 'plant.moving_mass_kg'"),
    exp_case("exp-setting-typo", "experiment.duration=3", "did you mean 'experiment.duration_s'"),
    exp_case("exp-setting-negative", "experiment.duration_s=-1", "experiment.duration_s = -1"),
    exp_case("exp-gain-bool", "controller.kp_n_per_m=true", "controller.kp_n_per_m = True"),
    exp_case("exp-param-of-other-controller", "controller.k_max_n_per_m=1", "controller.k_max_n_per_m"),
    exp_case("exp-noise-negative", "sensors.position_noise_m=-1", "sensors.position_noise_m = -1"),
    exp_case("exp-not-key-value", "bogus", "key=value"),
    exp_case("exp-trials-fraction", "experiment.n_trials=1.5", "experiment.n_trials = 1.5", name="bandwidth"),
    Case("exp-voltage-controller", ["experiment", "sine", "--controller", "open-loop", "--out", "{d}/out"],
         ["--controller 'open-loop'", "valve voltages", "sine"]),
    # ---- sweep files ----------------------------------------------------------------------------
    sweep_case("sweep-unknown-controller", sweep('name = "pid"', 'name = "pidd"'), "controllers[0].name = 'pidd'"),
    sweep_case("sweep-unknown-experiment", sweep('["sine"]', '["sinee"]'), "experiments[0] = 'sinee'",
               "did you mean 'sine'"),
    sweep_case("sweep-unknown-param", sweep("kp_n_per_m =", "kp ="), "kp", "did you mean 'controller.kp_n_per_m'"),
    sweep_case("sweep-bad-value", sweep("[3000.0, 6000.0]", "[-1.0]"), "controller.kp_n_per_m = -1.0"),
    sweep_case("sweep-grid-scalar", sweep("[controllers.grid]\nkp_n_per_m = [3000.0, 6000.0]\n", "grid = 5\n"),
               "controllers[0].grid = 5"),
    sweep_case("sweep-grid-value-scalar", sweep("[3000.0, 6000.0]", "5.0"), "grid.kp_n_per_m = 5.0"),
    sweep_case("sweep-grid-empty", sweep("[3000.0, 6000.0]", "[]"), "grid.kp_n_per_m = []"),
    sweep_case("sweep-experiments-string", sweep('["sine"]', '"sine"'), "experiments = 'sine'"),
    sweep_case("sweep-no-experiments", sweep('experiments = ["sine"]\n', ""), "experiments = None"),
    sweep_case("sweep-no-controllers", SWEEP.split("[[controllers]]")[0], "controllers = None"),
    sweep_case("sweep-operating-point", sweep("[0]", "[12]"), "operating point 12"),
    sweep_case("sweep-operating-point-bool", sweep("[0]", "[true]"), "operating_points[0] = True"),
    sweep_case("sweep-seed-fraction", sweep("seed = 0", "seed = 1.5"), "seed = 1.5"),
    sweep_case("sweep-repeats-zero", sweep('name = "t"', 'name = "t"\nrepeats = 0'), "repeats = 0"),
    sweep_case("sweep-top-key-typo", sweep("experiments =", "experimnts ="), "experimnts",
               "did you mean 'experiments'"),
    sweep_case("sweep-setting-typo", sweep("duration_s = 2.0", "duration = 2.0"), "experiment.sine.duration",
               "did you mean 'experiment.sine.duration_s'"),
    sweep_case("sweep-settings-not-listed", sweep("[experiment.sine]", "[experiment.impedance]"),
               "[experiment.impedance]"),
    sweep_case("sweep-controller-key-typo", sweep("[controllers.grid]", "[controllers.grids]"),
               "controllers[0].grids", "did you mean 'grid'"),
    sweep_case("sweep-dominant-unknown", sweep('name = "pid"', 'name = "pid"\ndominant = "kd"'),
               "controllers[0].dominant = 'kd'"),
    sweep_case("sweep-function-missing", sweep('["sine"]', '["nope.module:fn"]').replace(
        "[experiment.sine]\nduration_s = 2.0\n", ""), "nope.module:fn"),
    sweep_case("sweep-binary", bytes(range(256)) * 4, "not a text"),
    sweep_case("sweep-toml-syntax", "name = = 1\n", "not valid TOML"),
    sweep_case("sweep-grid-fixed-overlap", sweep(append='[controllers.fixed]\nkp_n_per_m = 1000.0\n'),
               "both in grid and fixed"),
    sweep_case("sweep-integer-fraction", sweep('name = "pid"', 'name = "mpc-v1"').replace(
        "kp_n_per_m = [3000.0, 6000.0]", "horizon = [1.5]"), "controller.horizon = 1.5"),
    sweep_case("sweep-plant-value", sweep("kp_n_per_m = [3000.0, 6000.0]",
                                          '"plant.actuator.valve.area_max_m2" = [0.0]'),
        "plant.actuator.valve.area_max_m2 = 0.0"),
    sweep_case("sweep-name-number", sweep('name = "t"', "name = 5"), "name = 5"),
    # ---- plot inputs -----------------------------------------------------------------------------
    plot_case("plot-missing-file", ["{d}/none.parquet", "--x", "rmse_mm", "--y", "nrmsve"], {},
              "none.parquet", "no such file"),
    plot_case("plot-not-parquet", ["{d}/r.parquet", "--x", "rmse_mm", "--y", "nrmsve"],
              {"r.parquet": b"not parquet at all" * 10}, "r.parquet", "not a Parquet table"),
    plot_case("plot-no-config-id", ["{d}/r.parquet", "--x", "rmse_mm", "--y", "nrmsve"],
              {"r.parquet": results_parquet(config_id=True)}, "r.parquet", "'config_id'"),
    plot_case("plot-unknown-metric", ["{d}/r.parquet", "--x", "zz", "--y", "nrmsve"], OK_PARQUET,
              "metric 'zz'"),
    plot_case("plot-operating-points", ["{d}/r.parquet", "--x", "rmse_mm", "--y", "nrmsve",
                                        "--operating-points", "a"], OK_PARQUET, "--operating-points 'a'"),
    plot_case("plot-out-suffix", ["{d}/r.parquet", "--x", "rmse_mm", "--y", "nrmsve", "--out", "{d}/p.jpgx"],
              OK_PARQUET, "--out", "p.jpgx"),
    plot_case("plot-text-metric", ["{d}/r.parquet", "--x", "experiment", "--y", "rmse_mm"], OK_PARQUET,
              "metric 'experiment'", "not numeric"),
    plot_case("plot-directory", ["{d}/sub", "--x", "rmse_mm", "--y", "nrmsve"], {"sub/keep.txt": "x"},
              "sub", "no such file"),
    plot_case("plot-out-under-file", ["{d}/r.parquet", "--x", "rmse_mm", "--y", "nrmsve",
                                      "--out", "{d}/f.txt/p.png"], {**OK_PARQUET, "f.txt": "x"},
              "f.txt", "not a directory"),
    plot_case("plot-no-valid-rows", ["{d}/r.parquet", "--x", "rmse_mm", "--y", "rmse_mm"],
              {"r.parquet": failed_parquet()}, "metric 'rmse_mm'"),
    # ---- output folders ------------------------------------------------------------------------
    Case("out-is-a-file", ["run", "--scenario", TB, "--out", "{d}/f.txt"], ["--out", "f.txt", "not a directory"],
         {"f.txt": "x"}),
    Case("out-under-a-file", ["run", "--scenario", TB, "--out", "{d}/f.txt/sub"], ["--out", "f.txt", "is a file"],
         {"f.txt": "x"}),
    Case("out-in-proc", ["run", "--scenario", TB, "--out", "/proc/pneuarm-x"], ["--out", "/proc/pneuarm-x"]),
    Case("out-empty", ["run", "--scenario", TB, "--out", ""], ["--out", "empty path"]),
    Case("experiment-out-is-a-file", ["experiment", "sine", "--controller", "pid", "--out", "{d}/f.txt"],
         ["--out", "f.txt"], {"f.txt": "x"}),
    Case("sweep-out-is-a-file", ["sweep", "{d}/sw.toml", "--out", "{d}/f.txt"], ["--out", "f.txt"],
         {"sw.toml": SWEEP, "f.txt": "x"}),
    Case("bench-out-is-a-file", ["bench", "sim", "--out", "{d}/f.txt"], ["--out", "f.txt"], {"f.txt": "x"}),
    Case("bad-set-makes-no-default-folder", ["run", "--scenario", TB, "--set", "seed=-1"], ["seed = -1"]),
]


def _snapshot(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): (p.read_bytes() if p.is_file() else b"<dir>")
            for p in sorted(root.rglob("*"))}


def test_the_corpus_is_large_and_ids_unique():
    assert len(CASES) >= 120
    assert len({c.id for c in CASES}) == len(CASES)


@pytest.mark.parametrize("case", CASES, ids=[c.id for c in CASES])
def test_bad_input_exits_2_with_one_line_and_leaves_nothing(case, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)  # default output folders (runs/...) would appear here
    for name, content in case.files.items():
        path = tmp_path / name
        path.parent.mkdir(parents=True, exist_ok=True)
        (path.write_bytes if isinstance(content, bytes) else path.write_text)(content)
    before = _snapshot(tmp_path)
    argv = [a.replace("{d}", str(tmp_path)) for a in case.argv]
    code = main(argv)
    out, err = capsys.readouterr()
    lines = err.strip().splitlines()
    assert code == 2, (out, err)
    assert len(lines) == 1, err
    assert "Traceback" not in out + err
    assert lines[0].startswith("pneuarm")
    for text in case.expect:
        assert text in lines[0], lines[0]
    assert _snapshot(tmp_path) == before
