"""The ``pneuarm`` command line.

    pneuarm run [--scenario NAME] [--duration S] [--out DIR] [--no-record] [--trace] [--set k=v ...]
    pneuarm scenarios | controllers | params
    pneuarm bench {sim,mpc,arm,sweep} [--out DIR]
    pneuarm experiment {bandwidth,sine,impedance,release} --controller NAME [...]
    pneuarm sweep FILE [--workers N] [--scheduler ADDRESS] [--out DIR] [--retry-failed]
    pneuarm plot RESULTS.parquet [RESULTS2 ...] --x METRIC --y METRIC [--group-by P1,P2] [--controllers C1,C2]
                 [--operating-points 1,3] [--log-x] [--log-y] [--out PNG]

Bad input (unknown scenario or key, bad value, unwritable directory) exits with code 2 and
one line on stderr.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path


def _out_dir(path: str | None, default: str) -> Path:
    out = Path(path or default)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ValueError(f"--out {str(out)!r}: cannot create directory ({exc.strerror})") from None
    if not os.access(out, os.W_OK):
        raise ValueError(f"--out {str(out)!r}: directory is not writable")
    return out


def _table(rows: list[tuple], header: tuple) -> str:
    rows = [tuple(str(c) for c in r) for r in rows]
    widths = [max(len(str(h)), *(len(r[i]) for r in rows)) if rows else len(str(h))
              for i, h in enumerate(header)]
    lines = ["  ".join(str(h).ljust(w) for h, w in zip(header, widths))]
    lines += ["  ".join(c.ljust(w) for c, w in zip(r, widths)) for r in rows]
    return "\n".join(lines)


def cmd_run(args) -> int:
    from pneuarm.scenarios.run import DEFAULT_SCENARIO, apply_sets, load_scenario, run_scenario

    scn = load_scenario(args.scenario or DEFAULT_SCENARIO)
    sets = list(args.set or [])
    if args.duration is not None:
        sets.append(f"duration_s={args.duration}")
    scn = apply_sets(scn, sets)
    out = _out_dir(args.out, f"runs/{scn.name}")
    metrics = run_scenario(scn, out, record=not args.no_record, trace=args.trace)
    fmt = lambda v: f"{v:.4g}" if isinstance(v, float) else str(v)  # noqa: E731
    rows = [(k, fmt(v)) for k, v in metrics.items() if not isinstance(v, dict)]
    print(_table(rows, ("metric", "value")))
    if "joints" in metrics:  # arm: one row per joint
        cols = list(next(iter(metrics["joints"].values())))
        print()
        print(_table([(j, *(fmt(m[c]) for c in cols)) for j, m in metrics["joints"].items()],
                     ("joint", *cols)))
    for k, v in metrics.items():
        if isinstance(v, dict) and k != "joints":
            print(f"{k}: " + ", ".join(f"{kk} {fmt(vv)}" for kk, vv in v.items()))
    print(f"wrote {out / 'metrics.json'}" + ("" if args.no_record else f" and {out / 'recording.rrd'}"
                                            f" (open with: rerun {out / 'recording.rrd'})"))
    return 0


def cmd_scenarios(args) -> int:
    from pneuarm.scenarios.run import list_scenarios

    print(_table(sorted(list_scenarios().items()), ("scenario", "description")))
    return 0


def cmd_controllers(args) -> int:
    from pneuarm.control.base import describe_params, registry

    for name, cls in sorted(registry().items()):
        dom = f" (dominant: {cls.dominant})" if cls.dominant else ""
        print(f"{name}: {(cls.__doc__ or '').strip().splitlines()[0]}{dom}  [output: {cls.output}]")
        for pname, default, unit, doc in describe_params(cls.Params()):
            print(f"    controller.{pname} = {default!r} [{unit}]  {doc}")
    return 0


def cmd_params(args) -> int:
    from pneuarm.plants.catalog import all_param_sets, parameters_markdown

    if args.markdown:
        print(parameters_markdown())
        return 0

    rows = []
    for set_name, ps in all_param_sets().items():
        for name, value, unit, source in ps.rows(set_name + "."):
            if args.assumed and "assumed" not in source:
                continue
            rows.append((name, value, unit, source))
    print(_table(rows, ("parameter", "value", "unit", "source")))
    return 0


def cmd_bench(args) -> int:
    out = _out_dir(args.out, f"runs/bench-{args.what}")
    if args.what == "sim":
        from pneuarm.bench.sim import bench_sim

        r = bench_sim(out)
        print(f"co-simulation (pneumatics + PID loops + trace): {r['real_time_factor']:.1f}x real time "
              f"({r['substep_us']:.2f} us per 5 kHz substep)")
        print(f"bare mj_step loop, same model:                  {r['bare_real_time_factor']:.1f}x real time "
              f"({r['bare_substep_us']:.2f} us per substep)")
        print(f"cost ratio co-simulation / bare: {r['cost_ratio']:.2f}")
    elif args.what == "mpc":
        from pneuarm.bench.mpc import bench_mpc

        r = bench_mpc(out)
        print(json.dumps(r, indent=2))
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
        print(json.dumps(r, indent=2))
    print(f"wrote {out / 'bench.json'}")
    return 0


def cmd_experiment(args) -> int:
    from pneuarm.experiments import run_experiment
    from pneuarm.scenarios.run import _parse_value

    overrides = {}
    for item in args.set or []:
        if "=" not in item:
            raise ValueError(f"--set {item!r}: expected key=value")
        key, text = item.split("=", 1)
        overrides[key.strip()] = _parse_value(text.strip())
    from pneuarm.control.base import registry
    from pneuarm.experiments.operating_points import DEFAULT_OPERATING_POINT

    if args.controller not in registry():  # before any directory is made
        raise ValueError(f"unknown controller {args.controller!r}; known: {sorted(registry())}")
    op = args.operating_point
    op = DEFAULT_OPERATING_POINT if op is None else int(op) if op.isdigit() else op
    out = _out_dir(args.out, f"runs/experiment-{args.name}-{args.controller}")
    result = run_experiment(args.name, args.controller, overrides, op, out)
    print(_table([(k, f"{v:.4g}" if isinstance(v, float) else v)
                  for k, v in result.metrics.items()], ("metric", "value")))
    print(f"wrote {out / 'metrics.json'}")
    return 0


def cmd_sweep(args) -> int:
    from pneuarm.study.sweep import run_sweep

    out = _out_dir(args.out, f"runs/sweep-{Path(args.file).stem}")
    path = run_sweep(args.file, workers=args.workers, scheduler=args.scheduler, out_dir=out,
                     retry_failed=args.retry_failed)
    print(f"wrote {path}")
    return 0


def cmd_plot(args) -> int:
    from pneuarm.experiments.metrics import NRMSVE_BOUND
    from pneuarm.study.plots import plot

    out = args.out or str(Path(args.results[0]).with_suffix("")) + f"_{args.y}_vs_{args.x}.png"
    group_by = tuple(g for g in (args.group_by or "").split(",") if g)
    path = plot(list(args.results), args.x, args.y, out, log_y=args.log_y, log_x=args.log_x,
                group_by=group_by, title=args.title,
                controllers=tuple(g for g in (args.controllers or "").split(",") if g),
                operating_points=tuple(int(g) for g in (args.operating_points or "").split(",") if g),
                nrmsve_bound=None if args.all else NRMSVE_BOUND)
    print(f"wrote {path}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="pneuarm", description="Compliant control of pneumatic robots in MuJoCo")
    sub = ap.add_subparsers(dest="cmd", required=True)
    p = sub.add_parser("run", help="run a scenario (default: the main job)")
    p.add_argument("--scenario")
    p.add_argument("--duration", type=float)
    p.add_argument("--out")
    p.add_argument("--no-record", action="store_true", help="no Rerun recording")
    p.add_argument("--trace", action="store_true", help="also write every signal at 1 kHz to trace.parquet")
    p.add_argument("--set", action="append", metavar="KEY=VALUE")
    p.set_defaults(fn=cmd_run)
    sub.add_parser("scenarios", help="list scenarios").set_defaults(fn=cmd_scenarios)
    sub.add_parser("controllers", help="list controllers and parameters").set_defaults(fn=cmd_controllers)
    p = sub.add_parser("params", help="list physical parameters and their sources")
    p.add_argument("--assumed", action="store_true", help="only values the thesis does not give")
    p.add_argument("--markdown", action="store_true", help="the full table as markdown (docs/parameters.md)")
    p.set_defaults(fn=cmd_params)
    p = sub.add_parser("bench", help="benchmarks (ratios against an in-process baseline)")
    p.add_argument("what", choices=("sim", "mpc", "arm", "sweep"))
    p.add_argument("--out")
    p.set_defaults(fn=cmd_bench)
    p = sub.add_parser("experiment", help="one benchmark test (§4.1)")
    p.add_argument("name", choices=("bandwidth", "sine", "impedance", "release"))
    p.add_argument("--controller", required=True)
    p.add_argument("--set", action="append", metavar="KEY=VALUE")
    p.add_argument("--operating-point", default=None)
    p.add_argument("--out")
    p.set_defaults(fn=cmd_experiment)
    p = sub.add_parser("sweep", help="run a parameter sweep file")
    p.add_argument("file")
    p.add_argument("--workers", type=int, default=None)
    p.add_argument("--scheduler", default=None)
    p.add_argument("--out")
    p.add_argument("--retry-failed", action="store_true",
                   help="run again the runs recorded as failed (default: keep them)")
    p.set_defaults(fn=cmd_sweep)
    p = sub.add_parser("plot", help="metric-vs-metric plot of sweep results")
    p.add_argument("results", nargs="+", help="one or more results.parquet (rows pooled)")
    p.add_argument("--x", required=True)
    p.add_argument("--y", required=True)
    p.add_argument("--out")
    p.add_argument("--group-by", help="comma-separated controller parameters splitting the groups")
    p.add_argument("--controllers", help="comma-separated controllers to keep (default: all)")
    p.add_argument("--operating-points", help="comma-separated operating-point indices to keep")
    p.add_argument("--log-x", action="store_true")
    p.add_argument("--log-y", action="store_true")
    p.add_argument("--title")
    p.add_argument("--all", action="store_true", help="keep configurations with nRMSvE > 15.5")
    p.set_defaults(fn=cmd_plot)
    return ap


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.fn(args)
    except (ValueError, OSError) as exc:
        print(f"pneuarm: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
