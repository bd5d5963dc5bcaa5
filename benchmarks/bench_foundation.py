"""Speed of the foundation on this machine (issue #2), reported, not asserted.

    python benchmarks/bench_foundation.py [--out DIR] [--repeat N] [--skip-reference]

Times (median of --repeat runs, after one warm-up that also compiles the kernels):
inverse dynamics of 10 s of 1 kHz data on the fast path (target <= 20 ms); forward
dynamics of the 3 s paper scenario under the PD drive at 1 kHz on the fast path (target
<= 0.3 s) and on the redundant-coordinate reference; the kinematically driven paper
scenario on both.
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import numpy as np

from deltabench.engines.model import scenario as S
from deltabench.engines.model.description import RobotDescription
from deltabench.engines.registry import create, exact_engine, virtual_data_engine
from deltabench.files import OUT_ROOT, atomic_write_json, atomic_write_text
from deltabench.reports.report import provenance

TARGETS = {"fastpath_inverse_dynamics_10s_1kHz": 0.020, "fastpath_pd_forward_3s_1kHz": 0.3}


def _time(fn, repeat):
    fn()
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), min(times)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default=str(OUT_ROOT / "bench-foundation"))
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--skip-reference", action="store_true", help="skip the slow reference runs")
    args = ap.parse_args(argv)
    desc = RobotDescription.default()
    fp = create(exact_engine(), desc)  # the foundation: the exact engine and the reference DAE
    t = np.arange(10001) / 1000.0
    q, qd, qdd = S.FourierMotion().evaluate(t)
    rows = {}

    def record(name, fn, repeat):
        med, best = _time(fn, repeat)
        rows[name] = {"median_s": med, "best_s": best, "repeats": repeat, "target_s": TARGETS.get(name)}
        tgt = TARGETS.get(name)
        print(f"{name:45s} median {med * 1e3:9.2f} ms  best {best * 1e3:9.2f} ms"
              + (f"  target {tgt * 1e3:.0f} ms {'met' if med <= tgt else 'MISSED'}" if tgt else ""))

    record("fastpath_inverse_dynamics_10s_1kHz", lambda: fp.inverse_dynamics(q, qd, qdd), args.repeat)
    record("fastpath_regressor_10s_1kHz", lambda: fp.regressor(q, qd, qdd), args.repeat)
    pd = S.paper_pd_scenario()
    record("fastpath_pd_forward_3s_1kHz", lambda: fp.run(pd), args.repeat)
    # the integration alone, without the post-processing into body poses and reactions
    rows["fastpath_pd_forward_3s_1kHz"]["integration_only_s"] = fp.run(pd).diagnostics["wall_time_s"]
    record("fastpath_paper_kinematic_3s_1kHz", lambda: fp.run(S.paper_scenario()), args.repeat)
    if not args.skip_reference:
        ref = create(virtual_data_engine(), desc)
        record("reference_pd_forward_3s_1kHz", lambda: ref.run(pd), 1)
        record("reference_paper_kinematic_3s_1kHz", lambda: ref.run(S.paper_scenario()), 1)
    out = Path(args.out)
    res = {"results": rows, "provenance": provenance()}
    atomic_write_json(out / "bench_foundation.json", res, "bench")
    lines = ["| benchmark | median s | best s | target s |", "|---|---|---|---|"]
    lines += [f"| {k} | {v['median_s']:.4g} | {v['best_s']:.4g} | {v['target_s'] or ''} |" for k, v in rows.items()]
    atomic_write_text(out / "bench_foundation.md", "\n".join(lines) + "\n")
    print(f"written {out / 'bench_foundation.json'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
