"""Digests of every bundled scenario's trace, for bit-for-bit comparisons across commits.

    python scripts/trace_digests.py OUT.json [--compiled|--python] [NAME ...]

Runs each scenario of ``scenarios/`` at its own duration and seed and writes, per scenario, a
SHA-1 of every trace column's bytes, of the MPC diagnostics and of the run metrics without
their timing fields. Run it at two commits on the same machine and compare the files
(``python scripts/trace_digests.py --compare A.json B.json``).
"""

from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path

import numpy as np

TIMING = ("wall_s", "real_time_factor", "_us", "solve_time", "kernel")


def _timing(key: str) -> bool:
    return any(s in key for s in TIMING)


def _digest_value(h, v) -> None:
    if isinstance(v, dict):
        for k in sorted(v):
            if not _timing(k):
                h.update(k.encode())
                _digest_value(h, v[k])
    elif isinstance(v, (list, tuple)):
        for x in v:
            _digest_value(h, x)
    elif isinstance(v, np.ndarray):
        h.update(np.ascontiguousarray(v).tobytes())
    elif isinstance(v, float):
        h.update(np.float64(v).tobytes())
    else:
        h.update(repr(v).encode())


def digests(name: str, compiled: bool) -> dict:
    from pneuarm.scenarios.run import build_run
    from pneuarm.scenarios.schema import load_scenario
    from pneuarm.sim.loop import run_loop

    scn = load_scenario(name)
    plant, axes, events, x0 = build_run(scn)
    trace = run_loop(plant, axes, scn.duration_s, events=events, seed=scn.seed, x0=x0,
                     compiled=compiled)
    out = {}
    for col in sorted(trace.data):
        out[col] = hashlib.sha1(np.ascontiguousarray(trace.data[col]).tobytes()).hexdigest()[:16]
    for label, value in (("diagnostics", trace.diagnostics), ("run_metrics", trace.run_metrics),
                         ("frames", trace.frames)):
        h = hashlib.sha1()
        _digest_value(h, value)
        out["@" + label] = h.hexdigest()[:16]
    out["@compiled_ticks"] = int(trace.compiled_ticks)
    return out


def compare(a: Path, b: Path) -> int:
    da, db = json.loads(a.read_text()), json.loads(b.read_text())
    bad = 0
    for name in sorted(set(da) | set(db)):
        if name not in da or name not in db:
            print(f"{name}: only in {'A' if name in da else 'B'}")
            bad += 1
            continue
        diff = [k for k in sorted(set(da[name]) | set(db[name]))
                if k != "@compiled_ticks" and da[name].get(k) != db[name].get(k)]
        print(f"{name}: {'same' if not diff else 'DIFFERENT: ' + ', '.join(diff[:8])}"
              f" (compiled ticks {da[name].get('@compiled_ticks')} / {db[name].get('@compiled_ticks')})")
        bad += bool(diff)
    return 1 if bad else 0


def main(argv: list[str]) -> int:
    if argv[:1] == ["--compare"]:
        return compare(Path(argv[1]), Path(argv[2]))
    out = Path(argv[0])
    compiled = "--python" not in argv
    names = [a for a in argv[1:] if not a.startswith("--")]
    if not names:
        names = sorted(p.stem for p in (Path(__file__).resolve().parents[1] / "scenarios").glob("*.toml"))
    result = {}
    for name in names:
        result[name] = digests(name, compiled)
        print(name, result[name]["@compiled_ticks"], flush=True)
    out.write_text(json.dumps(result, indent=1, sort_keys=True) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
