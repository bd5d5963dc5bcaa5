"""Wall time and real-time factor per engine for the 3 s paper scenario, kinematically driven
and under the sampled PD drive, at each engine's default (test-meeting) settings.

    python benchmarks/bench_engines.py [--out DIR] [--engines ...] [--duration S]
"""

from __future__ import annotations

import argparse
import time
import warnings
from pathlib import Path

from deltabench.engines.model import scenario as S
from deltabench.engines.model.description import RobotDescription
from deltabench.engines.registry import available, create, exact_engine, is_exact, trait, warm
from deltabench.files import OUT_ROOT, atomic_write_json, atomic_write_text
from deltabench.reports.report import provenance


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default=str(OUT_ROOT / "bench-engines"))
    ap.add_argument("--engines", default=",".join(available()))
    ap.add_argument("--duration", type=float, default=3.0)
    args = ap.parse_args(argv)
    warnings.simplefilter("ignore", DeprecationWarning)
    desc = RobotDescription.default()
    from deltabench.engines.harness import compare

    exact = create(exact_engine(), desc)
    refs = {sc.name: exact.run(sc) for sc in (S.paper_scenario(args.duration), S.paper_pd_scenario(args.duration))}
    rows = []
    for name in args.engines.split(","):
        t0 = time.perf_counter()
        eng = create(name, desc)
        build = time.perf_counter() - t0
        warm(eng)  # compiled kernels, caches, once per engine
        for sc in (S.paper_scenario(args.duration), S.paper_pd_scenario(args.duration)):
            t0 = time.perf_counter()
            tr = eng.run(sc)
            wall = time.perf_counter() - t0
            # the engine's own target (issue #4) is for the 3 s paper path
            tgt = trait(name, "paper_path_target_s") if args.duration == 3.0 and sc.name == "paper" else None
            c = compare(refs[sc.name], tr) if not is_exact(name) else {}
            err = {"platform_max_m": c.get("platform_position_m", {}).get("max"),
                   "torque_rms_Nm": c.get("motor_torque_Nm", {}).get("rms"),
                   "motor_force_max_N": c.get("motor_force_N", {}).get("max")}
            rows.append({"engine": name, "scenario": sc.name, "build_s": build, "wall_s": wall,
                         "real_time_factor": sc.duration / wall, "target_s": tgt, "vs_fastpath": err})
            print(f"{name:10s} {sc.name:9s} build {build:6.3f} s  run {wall:8.3f} s  RTF {sc.duration / wall:8.2f}"
                  + (f"  target {tgt} s {'met' if wall <= tgt else 'MISSED'}" if tgt else "")
                  + ("  vs fastpath: " + ", ".join(f"{k} {v:.2e}" for k, v in err.items() if v is not None)
                     if c else ""))
    out = Path(args.out)
    atomic_write_json(out / "bench_engines.json", {"results": rows, "provenance": provenance()}, "bench")
    lines = ["| engine | scenario | build s | run s | real-time factor | target s | platform err m | "
             "torque RMS err N m |",
             "|---|---|---|---|---|---|---|---|"]
    fmt = lambda v: "" if v is None else f"{v:.2e}"  # noqa: E731
    lines += [f"| {r['engine']} | {r['scenario']} | {r['build_s']:.3f} | {r['wall_s']:.3f} | "
              f"{r['real_time_factor']:.2f} | {r['target_s'] or ''} | {fmt(r['vs_fastpath']['platform_max_m'])} | "
              f"{fmt(r['vs_fastpath']['torque_rms_Nm'])} |" for r in rows]
    atomic_write_text(out / "bench_engines.md", "\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
