"""The ``pneuarm`` command line.

    pneuarm run [--scenario NAME|FILE.toml] [--duration S] [--out DIR] [--no-record] [--trace]
                [--video FILE.mp4 [--fps F]] [--set k=v ...]
    pneuarm view [--scenario NAME|FILE.toml] [--duration S] [--realtime F] [--set k=v ...]
    pneuarm scenarios
    pneuarm controllers [NAME] [--plant testbed|arm]
    pneuarm params [--plant testbed|arm] [--assumed] [--markdown]
    pneuarm bench {sim,mpc,arm,env,sweep,properties,robots} [--out DIR] [--runs N] [--workers W]
    pneuarm experiment {bandwidth,sine,impedance,release} --controller NAME [--set k=v ...] [...]
    pneuarm experiment identification [--set k=v ...] [--out DIR]
    pneuarm identify LOG --out DIR [--params GROUPS] [--holdout-from S] [--set plant.k=v ...]
    pneuarm sweep FILE [--workers N] [--scheduler ADDRESS] [--out DIR] [--retry-failed]
    pneuarm plot RESULTS.parquet [RESULTS2 ...] --x METRIC --y METRIC [...]

Every input is checked before anything runs or any file or folder is written. Bad input exits
with code 2 and one line on stderr naming the file, the field and the value; Ctrl-C exits with
130 (a sweep resumes where it stopped); a closed pipe (``pneuarm scenarios | head -1``) ends
quietly.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
from pathlib import Path

from pneuarm.invariants import SimulationDiverged

DEBUG_ENV = "PNEUARM_DEBUG"  # set to 1 for the Python traceback of an unexpected error
_CREATED: list[Path] = []  # output folders this command made (removed again if left empty)


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (exit 2) instead of the usage block."""

    def error(self, message: str):  # noqa: D102
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


class _Help(argparse.RawDescriptionHelpFormatter):
    """Keep the descriptions' line breaks; show each default that is a value (the help text
    of an option without one says what happens instead)."""

    def _get_help_string(self, action):  # noqa: D102
        text = action.help or ""
        if action.default not in (None, False, argparse.SUPPRESS) and "default" not in text \
                and action.option_strings:
            text += " (default: %(default)s)"
        return text


# --------------------------------------------------------------------------------------------
# output folders: checked first, created last
# --------------------------------------------------------------------------------------------
def _check_out(path: str | Path, flag: str = "--out") -> Path:
    """The output folder, checked to be creatable and writable (nothing is created)."""
    out = Path(path)
    if str(path).strip() == "":
        raise ValueError(f"{flag} {str(path)!r}: empty path")
    if out.exists() and not out.is_dir():
        raise ValueError(f"{flag} {str(out)!r}: exists and is not a directory")
    anc = out
    while not anc.exists():
        anc = anc.parent
    if not anc.is_dir():
        raise ValueError(f"{flag} {str(out)!r}: {str(anc)!r} is a file, not a directory")
    if not os.access(anc, os.W_OK | os.X_OK):
        raise ValueError(f"{flag} {str(out)!r}: cannot create directory ({str(anc)!r} is not writable)")
    return out


def _make_out(out: Path, flag: str = "--out") -> Path:
    """Create a checked output folder (remembering what was made, to undo it on failure)."""
    missing = []
    p = out
    while not p.exists():
        missing.append(p)
        p = p.parent
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ValueError(f"{flag} {str(out)!r}: cannot create directory ({exc.strerror})") from None
    _CREATED.extend(missing)
    return out


def _remove_empty_created() -> None:
    """Remove the output folders this command made if they are still empty."""
    for p in _CREATED:  # deepest first: _make_out appended from the leaf up
        try:
            p.rmdir()
        except OSError:
            break
    _CREATED.clear()


def _table(rows: list[tuple], header: tuple) -> str:
    rows = [tuple(str(c) for c in r) for r in rows]
    widths = [max(len(str(h)), *(len(r[i]) for r in rows)) if rows else len(str(h))
              for i, h in enumerate(header)]
    lines = ["  ".join(str(h).ljust(w) for h, w in zip(header, widths)).rstrip()]
    lines += ["  ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip() for r in rows]
    return "\n".join(lines)


# --------------------------------------------------------------------------------------------
# commands
# --------------------------------------------------------------------------------------------
def rerun_command() -> str:
    """How to start the Rerun viewer that this Python's rerun-sdk installed: ``rerun`` when
    that is the one on the PATH, else its path (``.venv/bin/rerun``, relative when below the
    working directory)."""
    import shutil

    beside = Path(sys.executable).parent / "rerun"
    if not beside.exists():
        return "rerun"
    found = shutil.which("rerun")
    if found is not None and Path(found).resolve() == beside.resolve():
        return "rerun"
    try:
        return str(beside.relative_to(Path.cwd()))
    except ValueError:
        return str(beside)


def _progress(line: str) -> None:
    """A progress line on stderr (the results go to stdout)."""
    print(f"pneuarm: {line}", file=sys.stderr, flush=True)


def cmd_run(args) -> int:
    from pneuarm.scenarios.run import run_scenario
    from pneuarm.scenarios.schema import DEFAULT_SCENARIO, load_scenario

    sets = list(args.set or [])
    if args.duration is not None:
        from pneuarm.scenarios.overrides import parse_assignment
        from pneuarm.scenarios.schema import MAX_DURATION_S

        if not 0.0 < args.duration <= MAX_DURATION_S:
            raise ValueError(f"--duration {args.duration!r}: must be > 0 and <= {MAX_DURATION_S:g} s")
        for item in sets:
            if parse_assignment(item)[0] == "duration_s":
                raise ValueError(f"--set {item}: duration_s is also given by --duration {args.duration!r} "
                                 "(give one)")
        sets.append(f"duration_s={args.duration!r}")
    spec = load_scenario(args.scenario or DEFAULT_SCENARIO, sets)
    video = None
    if args.video is not None or args.fps is not None:
        from pneuarm.sim.render import check_fps, check_video_path

        if args.video is None:
            raise ValueError(f"--fps {args.fps!r}: only with --video FILE.mp4")
        video = check_video_path(args.video)
        if args.fps is not None:
            check_fps(args.fps)
    out = _make_out(_check_out(f"runs/{spec.name}" if args.out is None else args.out))
    metrics = run_scenario(spec, out, record=not args.no_record, trace=args.trace,
                           video=video, fps=args.fps, progress=_progress)
    fmt = lambda v: f"{v:.4g}" if isinstance(v, float) else str(v)  # noqa: E731
    rows = [(k, fmt(v)) for k, v in metrics.items() if not isinstance(v, dict | list)]
    print(_table(rows, ("metric", "value")))
    if "joints" in metrics:  # arm: one row per joint
        cols = list(next(iter(metrics["joints"].values())))
        print()
        print(_table([(j, *(fmt(m[c]) for c in cols)) for j, m in metrics["joints"].items()],
                     ("joint", *cols)))
    if metrics.get("pushes"):  # a custom robot: each push's load against the stiffness bound
        print()
        print(_table([(f"{p['start_s']:g}", p["link"], a, fmt(r["load"]), fmt(r["k_max"]), fmt(r["deflection"]),
                       fmt(r["stiffness"]) if r["applicable"] else "not applicable")
                      for p in metrics["pushes"] for a, r in p["axes"].items()],
                     ("push at s", "link", "joint", "load", "k_max", "deflection", "load/deflection")))
        for p in metrics["pushes"]:
            if "flag" in p:
                print(f"push at {p['start_s']:g} s: {p['flag']}")
    for k, v in metrics.items():
        if isinstance(v, dict) and k not in ("joints", "video"):
            print(f"{k}: " + ", ".join(f"{kk} {fmt(vv)}" for kk, vv in v.items()))
    print(f"wrote {out / 'metrics.json'}, {out / 'timings.json'}"
          + ("" if args.no_record else f" and {out / 'recording.rrd'}"
                                       f" (open with: {rerun_command()} {out / 'recording.rrd'})"))
    if video is not None:
        v = metrics["video"]
        print(f"wrote {v['file']}: {v['frames']} frames at {v['fps']:g} fps "
              f"({metrics['timings']['video.render_s']:.1f} s of rendering and encoding)")
    return 0


def cmd_robot(args) -> int:
    from pneuarm.plants.custom.report import CONTROL_COLUMNS, GEOMETRY_COLUMNS, advice, describe
    from pneuarm.plants.custom.robot import load_robot

    robot = load_robot(args.model, args.actuators)
    fmt = lambda v: f"{v:.4g}" if isinstance(v, float) else str(v)  # noqa: E731
    rows = describe(robot)
    print(f"{robot.name}: {len(rows)} cylinder(s), geometry checked (docs/your_robot.md)")
    for keys in (GEOMETRY_COLUMNS, CONTROL_COLUMNS):
        print(_table([[fmt(r[k]) for k in keys] for r in rows], keys))
    for line in advice(robot, rows):
        print(f"warning: {line}")
    return 0


def cmd_view(args) -> int:
    from pneuarm.scenarios.run import build_run
    from pneuarm.scenarios.schema import DEFAULT_SCENARIO, MAX_DURATION_S, load_scenario

    if args.duration is not None and not 0.0 < args.duration <= MAX_DURATION_S:
        raise ValueError(f"--duration {args.duration!r}: must be > 0 and <= {MAX_DURATION_S:g} s")
    if not 0.0 < args.realtime <= 10.0:
        raise ValueError(f"--realtime {args.realtime!r}: must be > 0 and <= 10")
    spec = load_scenario(args.scenario or DEFAULT_SCENARIO, list(args.set or []))
    if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        raise ValueError("pneuarm view opens a window, but there is no display (DISPLAY is not set); "
                         "pneuarm run --video FILE.mp4 films a run offscreen")
    from pneuarm.scenarios.run import warm_up
    from pneuarm.sim.viewer import view_loop

    plant, axes, events, x0 = build_run(spec)
    # numba loads (or compiles) the compiled ticks before the window opens: the first frames
    # would otherwise hold it, and the viewer does not catch up more than MAX_LAG_S
    warm_up(spec, plant, axes, events, x0, _progress)
    robot = getattr(plant, "robot", None)
    what = f"the custom robot {robot.name!r}" if robot is not None else f"the {plant.name}"
    print(f"pneuarm view: scenario {spec.name!r} running live on {what}; Ctrl + right-drag a body "
          "to pull it, Up/Down: stiffness bound, Space: pause; close the window to end", flush=True)
    stats = view_loop(plant, axes, events=events, seed=spec.seed, x0=x0,
                      duration_s=args.duration, realtime=args.realtime, show_ui=args.ui)
    print(f"viewed {stats.sim_s:.2f} s of {spec.name} in {stats.wall_s:.1f} s ({stats.summary()}); "
          f"largest mouse force {stats.max_perturb_n:.1f} N")
    return 0


def cmd_scenarios(args) -> int:
    from pneuarm.scenarios.schema import list_scenarios

    print(_table(sorted(list_scenarios().items()), ("scenario", "description")))
    return 0


def cmd_controllers(args) -> int:
    from pneuarm.scenarios import overrides as ov

    ov.listed_plant(args.plant)
    reg = ov.controller_registry()
    names = sorted(reg)
    if args.name is not None:
        ov.controller_class(args.name, "controller")
        names = [args.name]
    for name in names:
        print(ov.describe_controller(name, args.plant, full=args.name is not None))
        if len(names) > 1:
            print()
    return 0


def cmd_params(args) -> int:
    from pneuarm.scenarios import overrides as ov

    if args.markdown:
        print(ov.parameters_markdown())
        return 0
    import shutil
    import textwrap

    from pneuarm.labels import number

    width = min(100, shutil.get_terminal_size((100, 24)).columns)
    plants = ov.listed_plants() if args.plant is None else {args.plant: ov.listed_plant(args.plant)}
    for i, (plant, part) in enumerate(plants.items()):
        if i:
            print()
        print(f"# {plant}: pneuarm run --scenario {part.example} --set KEY=VALUE")
        for k, key in ov.part_keys(part).items():
            if args.assumed and "assumed" not in key.doc:
                continue
            value = key.default
            text = number(value) if isinstance(value, float) else ov.toml_literal(value)
            unit = "" if key.unit in ("", "-") else f" {key.unit}"
            print(f"{k} = {text}{unit}")
            print(textwrap.fill(key.doc, width, initial_indent="    ", subsequent_indent="    "))
    return 0


def cmd_bench(args) -> int:
    if args.runs < 1 or args.workers < 1:
        raise ValueError(f"--runs = {args.runs}, --workers = {args.workers}: must be >= 1")
    out = _make_out(_check_out(f"runs/bench-{args.what}" if args.out is None else args.out))
    if args.what == "properties":
        from pneuarm.bench.sim import write_bench_json
        from pneuarm.study.option_space import bench_properties

        r = bench_properties(out, args.runs, args.workers)
        write_bench_json(out, r)
        print(", ".join(f"{k} {v}" for k, v in r.items()))
        print(f"wrote {out / 'summary.md'} (counts by option) and {out / 'results.jsonl'}")
        return 1 if r["crash"] or r["false-alarm"] or r["nan"] else 0
    if args.what == "sim":
        from pneuarm.bench.sim import bench_sim

        r = bench_sim(out)
        print(f"co-simulation (pneumatics + PID loops + trace): {r['real_time_factor']:.1f}x real time "
              f"({r['substep_us']:.2f} us per 5 kHz substep)")
        print(f"bare mj_step loop, same model:                  {r['bare_real_time_factor']:.1f}x real time "
              f"({r['bare_substep_us']:.2f} us per substep)")
        print(f"cost ratio co-simulation / bare: {r['cost_ratio']:.2f} (median of the runs, each "
              f"against bare stepping just before and after it: "
              f"{', '.join(f'{x:.2f}' for x in r['cost_ratio_per_repeat'])}; best of each "
              f"{r['cost_ratio_best_of_each']:.2f})")
        print(f"mj_step with a PD per tick along this run's motion (within "
              f"{r['tracked_max_stroke_dev_mm']:.2f} mm) / held still: {r['tracked_real_time_factor']:.1f}x"
              f" / {r['still_real_time_factor']:.1f}x real time (motion costs MuJoCo "
              f"{r['bare_moving_over_still']:.2f}x)")
        print(f"the same loop with every 1 kHz tick in Python: {r['python_loop_real_time_factor']:.1f}x "
              f"real time; compiled ticks ({100 * r['compiled_tick_fraction']:.0f} % of them) "
              f"{r['compiled_speedup']:.2f}x faster")
        print(f"plant.preset=hardware: {r['hardware_preset_real_time_factor']:.1f}x real time, "
              f"cost ratio hardware / ideal: {r['hardware_preset_cost_ratio']:.2f}")
        print(f"the PID at 1 kHz stepping in Python (a controller without a compiled step): "
              f"{r['python_pid_1khz_real_time_factor']:.1f}x real time against "
              f"{r['pid_1khz_real_time_factor']:.1f}x compiled: {r['python_controller_us_per_tick']:.0f} us "
              f"of Python per controller tick")
        print("benchmark controllers at 100 Hz, compiled step / stepping in Python: " + ", ".join(
            f"{name} {b['real_time_factor']:.1f}x / {b['python_real_time_factor']:.1f}x real time "
            f"({b['compiled_speedup']:.2f}x)" for name, b in r["benchmark_controllers"].items()))
    elif args.what == "env":
        from pneuarm.bench.env import bench_env, format_table

        r = bench_env(out)
        print(f"random actions, {r['n_steps']} steps per run, best of {r['repeats']}; bare mj_step of "
              f"the same model from the environment's reset state, bracketing each run:")
        print(format_table(r))
    elif args.what == "robots":
        from pneuarm.bench.robots import bench_hand, bench_ratios, bench_view, format_tables
        from pneuarm.bench.sim import write_bench_json

        r = {"ratios": bench_ratios(), "view": bench_view(), "hand": bench_hand()}  # best of 5 each
        write_bench_json(out, r)
        print(format_tables(r["ratios"], r["view"]))
        h = r["hand"]
        print(f"bare mj_step of pendulum-hold's model: {h['substep_us_without']:.2f} us a substep, "
              f"{h['substep_us_with_hand']:.2f} with the parked hand ({h['ratio']:.2f}x)")
    elif args.what == "mpc":
        from pneuarm.bench.mpc import bench_mpc

        bench_mpc(out)  # prints its phases and a summary table as it goes
    elif args.what == "sweep":
        from pneuarm.bench.sim import write_bench_json
        from pneuarm.bench.sweep import bench_sweep

        r = {"synthetic": bench_sweep(), "testbed_sine": bench_sweep(experiment="sine", n_runs=40)}
        r["speedup"] = min(v["speedup"] for v in r.values())
        write_bench_json(out, r)
        for k in ("synthetic", "testbed_sine"):
            v = r[k]
            print(f"{k}: {v['runs_per_s_1']:.2f} runs/s on 1 worker, {v['runs_per_s_2']:.2f} on 2: "
                  f"speed-up {v['speedup']:.2f}")
    elif args.what == "arm":
        from pneuarm.bench.arm import bench_arm

        r = bench_arm(out)
        print(f"arm main job ({r['scenario']}, {r['sim_seconds']:g} s):")
        print(f"  with recording:    {r['real_time_factor']:.2f}x real time")
        print(f"  without recording: {r['real_time_factor_no_record']:.2f}x real time "
              f"(recording costs {100 * r['recording_cost']:.0f} %)")
        print(f"  bare mj_step of the arm model, same run: {r['bare_real_time_factor']:.1f}x real time; "
              f"cost ratio main job / bare: {r['cost_ratio']:.2f} (median of the runs, each against "
              f"bare stepping just before and after it: "
              f"{', '.join(f'{x:.2f}' for x in r['cost_ratio_per_repeat'])}; best of each "
              f"{r['cost_ratio_best_of_each']:.2f}; without recording {r['cost_ratio_no_record']:.2f})")
        print(f"  mj_step with a PD per tick along the run's motion (within "
              f"{r['tracked_max_stroke_dev_mm']:.2f} mm) / held still: {r['tracked_real_time_factor']:.1f}x"
              f" / {r['still_real_time_factor']:.1f}x real time (motion costs MuJoCo "
              f"{r['bare_moving_over_still']:.2f}x)")
        print(f"  every 1 kHz tick in Python: {r['python_loop_real_time_factor']:.2f}x real time; "
              f"compiled ticks ({100 * r['compiled_tick_fraction']:.0f} % of them) "
              f"{r['compiled_speedup']:.2f}x faster")
        print(f"  MPC step in the compiled ticks (the whole step, both joints) median "
              f"{r['mpc_step_in_loop_us_median']:.0f} us, p99 {r['mpc_step_in_loop_us_p99']:.0f} us; "
              f"of it DAQP's update + solve median {r['mpc_solve_us_median']:.0f} us, p99 "
              f"{r['mpc_solve_us_p99']:.0f} us")
    print(f"wrote {out / 'bench.json'}")
    return 0


def cmd_experiment(args) -> int:
    from pneuarm.experiments.registry import prepare_experiment
    from pneuarm.scenarios.overrides import parse_assignment

    overrides = {}
    for item in args.set or []:
        key, value = parse_assignment(item)
        overrides[key] = value
    op = args.operating_point
    if op is not None and op.lstrip("-").isdigit():
        op = int(op)
    controller = args.controller
    if args.name == "identification":  # the program drives the valve: no controller, no operating point
        controller = controller or "open-loop"
        if op is not None:
            raise ValueError(f"--operating-point {op!r}: the identification program has none")
    elif controller is None:
        raise ValueError(f"--controller: required for the {args.name} test (pneuarm controllers lists them)")
    run = prepare_experiment(args.name, controller, overrides, op, seed=args.seed)
    out = _make_out(_check_out(f"runs/experiment-{args.name}-{controller}" if args.out is None else args.out))
    result = run(out)
    print(_table([(k, f"{v:.4g}" if isinstance(v, float) else v)
                  for k, v in result.metrics.items()], ("metric", "value")))
    print(f"wrote {out / 'metrics.json'} and {out / 'timings.json'}"
          + (f", {out / 'log.parquet'} and {out / 'schedule.csv'}" if args.name == "identification" else ""))
    return 0


def cmd_identify(args) -> int:
    from pneuarm.identify.command import identify_log, plant_table_of, summary_rows
    from pneuarm.identify.report import write_report

    out = _make_out(_check_out(args.out))  # before any work (removed again if it fails)
    est, log = identify_log(args.log, plant_table_of(args.set or []), groups=args.params,
                            holdout_from_s=args.holdout_from, pressure_cutoff_hz=args.pressure_cutoff_hz,
                            scenario=args.scenario, axis=args.axis)
    paths = write_report(est, log, out)
    print(_table(summary_rows(est), ("parameter", "value", "sd", "written as")))
    print(f"wrote {', '.join(str(p) for p in paths)}")
    return 0


def cmd_sweep(args) -> int:
    from pneuarm.study.executors import make_executor
    from pneuarm.study.sweep import run_sweep
    from pneuarm.study.sweep_spec import load_sweep

    sweep = load_sweep(args.file)
    executor = make_executor(args.workers, args.scheduler, cli=True)  # checked, not yet connected
    out = _check_out(f"runs/sweep-{Path(args.file).stem}" if args.out is None else args.out)
    args.resume_hint = out
    s = run_sweep(sweep, out_dir=_make_out(out), retry_failed=args.retry_failed, executor=executor)
    retried = f", {s.retried} run again after a worker died" if s.retried else ""
    print(f"{sweep.name}: ran {s.ran} of {s.total} runs in {s.wall_s:.1f} s "
          f"({s.skipped} already recorded, {s.failed} failed{retried}); wrote {s.results_path}")
    return 0


def _int_list(text: str | None, flag: str) -> tuple[int, ...]:
    out = []
    for g in (text or "").split(","):
        if g.strip():
            try:
                out.append(int(g))
            except ValueError:
                raise ValueError(f"{flag} {text!r}: {g!r} is not an integer index") from None
    return tuple(out)


def cmd_plot(args) -> int:
    from pneuarm.experiments.metrics import NRMSVE_BOUND
    from pneuarm.study.plots import plot

    out = Path(args.out or str(Path(args.results[0]).with_suffix("")) + f"_{args.y}_vs_{args.x}.png")
    if out.suffix.lower() not in (".png", ".pdf", ".svg"):
        raise ValueError(f"--out {str(out)!r}: must end in .png, .pdf or .svg")
    _check_out(out.parent if str(out.parent) else ".")
    group_by = tuple(g for g in (args.group_by or "").split(",") if g)
    path = plot(list(args.results), args.x, args.y, out, log_y=args.log_y, log_x=args.log_x,
                group_by=group_by, title=args.title,
                controllers=tuple(g for g in (args.controllers or "").split(",") if g),
                operating_points=_int_list(args.operating_points, "--operating-points"),
                nrmsve_bound=None if args.all else NRMSVE_BOUND)
    print(f"wrote {path}")
    return 0


# --------------------------------------------------------------------------------------------
# the parser
# --------------------------------------------------------------------------------------------
def _sub(sub, name: str, summary: str, description: str, examples: str):
    return sub.add_parser(name, help=summary, description=f"{summary}.\n\n{description}".rstrip(),
                          epilog="examples:\n" + "\n".join(f"  {e}" for e in examples.strip().splitlines()),
                          formatter_class=_Help)


SET_HELP = ("override one key (repeatable): plant.<path>, sensors.<p>, controller=NAME, "
            "controller.<p>, reference.<p>; on the arm joints.<j>.controller=NAME, "
            "joints.<j>.controller.<p>, joints.<j>.reference.<p>, joints.<j>.feedforward; "
            "events <key>.<i>.<field> (pushes.0.force_n=[0,0,-12]; i = their number adds one); "
            "duration_s, seed (pneuarm params / pneuarm controllers list them)")


def build_parser() -> argparse.ArgumentParser:
    ap = _Parser(prog="pneuarm", formatter_class=_Help,
                 description="Compliant control of pneumatic robots in MuJoCo: scenarios, "
                             "benchmark experiments, sweeps and plots.",
                 epilog="examples:\n  pneuarm run --duration 2\n  pneuarm run --scenario testbed-sine "
                        "--set controller.kp_n_per_m=9000\n  pneuarm COMMAND --help")
    sub = ap.add_subparsers(dest="cmd", required=True, metavar="COMMAND")
    _add_run_commands(sub)
    _add_reference_commands(sub)
    _add_study_commands(sub)
    return ap


def _add_run_commands(sub) -> None:
    """run, view, scenarios, robot: running and checking a plant."""
    p = _sub(sub, "run", "run a scenario (default: the main job, arm-track)",
             "Runs scenarios/NAME.toml (or a TOML file) and writes metrics.json (its wall-clock\n"
             "timings apart, in timings.json), a Rerun recording and, with --trace, every signal at\n"
             "1 kHz to trace.parquet.",
             """pneuarm run --duration 2
pneuarm run --scenario testbed-sine --set controller.kp_n_per_m=9000 --set reference.freq_hz=2
pneuarm run --set joints.theta13.controller.k_max_nm_per_rad=40 --set joints.theta35.controller=pid
pneuarm run --scenario my-scenario.toml --out runs/mine
pneuarm run --duration 5 --video runs/arm-track.mp4""")
    p.add_argument("--scenario", default=None, metavar="NAME|FILE",
                   help="a scenario name (pneuarm scenarios) or a .toml file (default: arm-track)")
    p.add_argument("--duration", type=float, metavar="S", default=None,
                   help="simulated seconds, as --set duration_s=S (default: the scenario's)")
    p.add_argument("--out", metavar="DIR", default=None, help="output folder (default: runs/<scenario>)")
    p.add_argument("--no-record", action="store_true", help="no Rerun recording")
    p.add_argument("--trace", action="store_true", help="also write every signal at 1 kHz to trace.parquet")
    p.add_argument("--video", metavar="FILE.mp4", default=None,
                   help="film the run offscreen from the model's front camera (640x480, H.264)")
    p.add_argument("--fps", type=float, metavar="F", default=None,
                   help="frames per simulated second of --video, 30-60 (default: 50)")
    p.add_argument("--set", action="append", metavar="KEY=VALUE", default=None, help=SET_HELP)
    p.set_defaults(fn=cmd_run)
    p = _sub(sub, "view", "watch and push a scenario live in MuJoCo's viewer",
             "Runs the closed loop (pneumatics, controllers, events) in real time in MuJoCo's passive\n"
             "viewer. Double-click a body, then Ctrl + right-drag to pull it: the force acts on the\n"
             "plant like a push. Keys: Up/Down multiply/divide the stiffness bound by 1.5 (1-9 pick an\n"
             "axis, 0 all), Space pauses. Needs a display.",
             """pneuarm view
pneuarm view --scenario arm-push-link3 --set joints.theta35.controller.k_max_nm_per_rad=5
pneuarm view --scenario testbed-sine --duration 10""")
    p.add_argument("--scenario", default=None, metavar="NAME|FILE",
                   help="a scenario name (pneuarm scenarios) or a .toml file (default: arm-track)")
    p.add_argument("--duration", type=float, metavar="S", default=None,
                   help="stop after S simulated seconds (default: when the window is closed)")
    p.add_argument("--realtime", type=float, metavar="F", default=1.0,
                   help="simulated seconds per wall-clock second")
    p.add_argument("--ui", action="store_true", help="show the viewer's side panels (hidden by default)")
    p.add_argument("--set", action="append", metavar="KEY=VALUE", default=None, help=SET_HELP)
    p.set_defaults(fn=cmd_view)
    _sub(sub, "scenarios", "list the scenarios", "One line per scenarios/*.toml file.",
         "pneuarm scenarios").set_defaults(fn=cmd_scenarios)
    p = _sub(sub, "robot", "check your robot: an MJCF plus its actuator table (docs/your_robot.md)",
             "Composes and checks the robot as a custom scenario would, then prints per cylinder\n"
             "its stroke's joint range, moment arms, gravity loads and the forces that holding them takes;\n"
             "the joint's inertia, the seal friction it applies and the MPC rate it needs; and warnings.",
             "pneuarm robot models/pendulum.xml models/pendulum_actuators.toml")
    p.add_argument("model", help="the MJCF file")
    p.add_argument("actuators", help="its actuator table (TOML)")
    p.set_defaults(fn=cmd_robot)


def _add_reference_commands(sub) -> None:
    """controllers, params, bench: what there is and how fast it runs."""
    p = _sub(sub, "controllers", "list controllers and the keys of their parameters",
             "Every key printed is accepted by --set (run, experiment) and in sweep grids.",
             "pneuarm controllers\npneuarm controllers mpc-v1 --plant arm")
    p.add_argument("name", nargs="?", default=None, help="one controller (default: all)")
    p.add_argument("--plant", default="testbed", metavar="PLANT",
                   help="the key form: controller.<p> (testbed) or joints.<j>.controller.<p> (arm)")
    p.set_defaults(fn=cmd_controllers)
    p = _sub(sub, "params", "list the physical parameter keys of a plant with values and sources",
             "Every key printed is accepted by --set; 'assumed' marks values the thesis does not give.",
             "pneuarm params --plant arm\npneuarm params --assumed\npneuarm params --markdown > docs/parameters.md")
    p.add_argument("--plant", default=None, metavar="PLANT", help="one plant, e.g. testbed or arm (default: every plant)")
    p.add_argument("--assumed", action="store_true", help="only values the thesis does not give")
    p.add_argument("--markdown", action="store_true", help="the full table as markdown (docs/parameters.md)")
    p.set_defaults(fn=cmd_params)
    p = _sub(sub, "bench", "benchmarks (ratios against an in-process baseline)",
             "Writes bench.json; timings are noisy on a loaded machine.", "pneuarm bench sim")
    p.add_argument("what", choices=("sim", "mpc", "arm", "env", "sweep", "properties", "robots"),
                   help="which benchmark (env: the Gymnasium environments' steps/s; properties: "
                        "randomised runs over the option space)")
    p.add_argument("--runs", type=int, default=5000, metavar="N", help="bench properties: number of runs")
    p.add_argument("--workers", type=int, default=2, metavar="W", help="bench properties: processes")
    p.add_argument("--out", metavar="DIR", default=None, help="output folder (default: runs/bench-<what>)")
    p.set_defaults(fn=cmd_bench)


def _add_study_commands(sub) -> None:
    """experiment, identify, sweep, plot: measuring controllers and plants."""
    p = _sub(sub, "experiment", "one benchmark test of one controller on the testbed (§4.1)",
             "Keys: controller.<p>, experiment.<p>, plant.<path>, sensors.<p>.",
             """pneuarm experiment sine --controller pid --set experiment.duration_s=4
pneuarm experiment identification --set plant.preset=hardware --out runs/ident
pneuarm experiment sine --controller pid --set plant.actuator.valve.area_max_m2=1.8e-6
pneuarm experiment impedance --controller mpc-v1 --set controller.k_max_n_per_m=3000 --operating-point 3""")
    p.add_argument("name", help="the test: bandwidth, sine, impedance, release, identification or any "
                                "registered experiment (an unknown name exits 2 listing them)")
    p.add_argument("--controller", default=None,
                   help="a controller (pneuarm controllers); required except for identification")
    p.add_argument("--set", action="append", metavar="KEY=VALUE", default=None,
                   help="override one key (repeatable): controller.<p>, experiment.<p>, plant.<path>, sensors.<p>")
    p.add_argument("--operating-point", default=None, metavar="I|NAME",
                   help="index 0-9 or name of an operating point, §4.3.2 (default: the reference point)")
    p.add_argument("--seed", type=int, default=0, help="seeds the sensor noise")
    p.add_argument("--out", metavar="DIR", default=None, help="output folder (default: runs/experiment-<name>-<controller>)")
    p.set_defaults(fn=cmd_experiment)
    p = _sub(sub, "identify", "fit a cylinder's parameters to a rig's log (docs/identification.md)",
             "Reads LOG (.parquet or .csv; the columns of docs/identification.md), replays its phases\n"
             "with pneuarm's pneumatics and fits the valve, dead volumes, seal friction and moving mass\n"
             "(scipy least_squares). Writes DIR/params.toml (plant.* keys), DIR/report.json, plots.",
             """pneuarm identify runs/experiment-identification-open-loop/log.parquet --out runs/identified
pneuarm identify my_rig.csv --out runs/mine --set plant.preset=hardware --pressure-cutoff-hz 160
pneuarm identify arm_log.parquet --out runs/arm1 --scenario arm-track --axis theta13""")
    p.add_argument("log", help="the log (.parquet or .csv)")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.add_argument("--params", default=None, metavar="GROUPS",
                   help="comma-separated groups to fit: valve, volumes, friction, mass (default: all the cylinder has)")
    p.add_argument("--holdout-from", type=float, default=None, metavar="S",
                   help="segments from S seconds on are held out for validation (default: the log's "
                        "holdout_from_s metadata, else 80 %% of the log)")
    p.add_argument("--pressure-cutoff-hz", type=float, default=None, metavar="F",
                   help="the pressure sensors' first-order bandwidth (default: the log's metadata, else ideal)")
    p.add_argument("--scenario", default=None, metavar="NAME|FILE", help="a robot's scenario (its cylinder's known values)")
    p.add_argument("--axis", default=None, help="the robot's axis the log is of")
    p.add_argument("--set", action="append", metavar="plant.KEY=VALUE", default=None,
                   help="a known testbed value the fit starts from and keeps where the log cannot tell "
                        "(repeatable; pneuarm params --plant testbed lists the keys)")
    p.set_defaults(fn=cmd_identify)
    p = _sub(sub, "sweep", "run a parameter sweep file (every combination, to Parquet)",
             "The file is checked in full before the first run; an interrupted sweep resumes.\n"
             "A folder holds one sweep: another sweep's folder is refused (its sweep.json names it).",
             "pneuarm sweep sweeps/pid_kp.toml --workers 2\npneuarm sweep sweeps/pid_kp.toml --scheduler tcp://host:8786")
    p.add_argument("file", help="a sweep TOML file (sweeps/*.toml)")
    p.add_argument("--workers", type=int, default=None, help="local worker processes (default: the CPU count; 0 = in this process)")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="a Dask scheduler address (tcp://HOST:8786) instead of local workers")
    p.add_argument("--out", metavar="DIR", default=None, help="output folder (default: runs/sweep-<file name>)")
    p.add_argument("--retry-failed", action="store_true",
                   help="run again the runs recorded as failed (default: keep them)")
    p.set_defaults(fn=cmd_sweep)
    p = _sub(sub, "plot", "metric-vs-metric plot of sweep results (App. A.4.5)",
             "Joins each configuration's metrics across experiments; drops nRMSvE > 15.5 unless --all.",
             "pneuarm sweep sweeps/benchmarks.toml   # writes runs/sweep-benchmarks/results.parquet\n"
             "pneuarm plot runs/sweep-benchmarks/results.parquet --x rmse_mm --y stiffness_n_per_m --log-y")
    p.add_argument("results", nargs="+", help="one or more results.parquet (rows pooled)")
    p.add_argument("--x", required=True, help="metric on the x axis")
    p.add_argument("--y", required=True, help="metric on the y axis")
    p.add_argument("--out", default=None, help="image file .png/.pdf/.svg (default: next to the first results file)")
    p.add_argument("--group-by", default=None, help="comma-separated controller parameters splitting the groups")
    p.add_argument("--controllers", default=None, help="comma-separated controllers to keep (default: all)")
    p.add_argument("--operating-points", default=None, help="comma-separated operating-point indices to keep")
    p.add_argument("--log-x", action="store_true", help="logarithmic x axis")
    p.add_argument("--log-y", action="store_true", help="logarithmic y axis")
    p.add_argument("--title", default=None, help="plot title")
    p.add_argument("--all", action="store_true", help="keep configurations with nRMSvE > 15.5")
    p.set_defaults(fn=cmd_plot)

def _quiet_stdout() -> None:
    """After a closed pipe: send further output (and the exit flush) to /dev/null."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError, AttributeError):
        pass


_INTERRUPTED: list[bool] = []


def _on_sigint(signum, frame) -> None:
    """Ctrl-C: remember it, then interrupt. A library may swallow the KeyboardInterrupt (numba
    inside a JIT compile, in a ctypes callback) and fail later with another error: that
    failure is then reported as the interruption it is."""
    _INTERRUPTED.append(True)
    raise KeyboardInterrupt


def _interrupted(args) -> int:
    hint = getattr(args, "resume_hint", None)
    msg = "interrupted" + (f"; results so far are in {hint}, the same command resumes" if hint else "")
    print(f"pneuarm: {msg}", file=sys.stderr)
    return 130


def main(argv: list[str] | None = None) -> int:
    """Run one command; returns the exit code (0 ok, 2 bad input, 130 interrupted)."""
    args = None
    _INTERRUPTED.clear()
    previous = signal.getsignal(signal.SIGINT)
    if previous is signal.default_int_handler:  # not when SIGINT is ignored (background jobs)
        signal.signal(signal.SIGINT, _on_sigint)
    try:
        args = build_parser().parse_args(argv)
        code = args.fn(args)
        sys.stdout.flush()  # a closed pipe shows here, not at interpreter exit
        return code
    except SystemExit as exc:  # argparse: --help (0) or a usage error (2, already printed)
        return int(exc.code or 0) if not isinstance(exc.code, str) else 2
    except BrokenPipeError:
        _quiet_stdout()
        return 141  # 128 + SIGPIPE, as a shell reports a closed pipe
    except KeyboardInterrupt:
        return _interrupted(args)
    except (ValueError, OSError) as exc:
        if _INTERRUPTED:
            return _interrupted(args)
        print(f"pneuarm: error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2
    except SimulationDiverged as exc:  # InvariantViolation: invariant, time, value, where
        if _INTERRUPTED:
            return _interrupted(args)
        print(f"pneuarm: simulation stopped: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2
    except Exception as exc:  # noqa: BLE001  (a bug or a diverged run: one line, no traceback)
        if _INTERRUPTED:
            return _interrupted(args)
        if os.environ.get(DEBUG_ENV):
            raise
        print(f"pneuarm: failed: {type(exc).__name__}: {' '.join(str(exc).split())} "
              f"(set {DEBUG_ENV}=1 for the traceback)", file=sys.stderr)
        return 1
    finally:
        _remove_empty_created()  # a folder made for a run that failed, left empty
        if signal.getsignal(signal.SIGINT) is _on_sigint:
            signal.signal(signal.SIGINT, previous)


if __name__ == "__main__":
    sys.exit(main())
