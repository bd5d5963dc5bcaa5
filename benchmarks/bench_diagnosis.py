"""Diagnosis speed (issue #6 target: one 8 s, 1 kHz file, whole library, fast path <= 30 s)
and a hidden-effect sweep on data from the reference DAE (every effect alone, masses
re-estimated), longer than the tests can afford.

    python -m deltabench.benchmarks.bench_diagnosis [--sweep-s 4] [--no-sweep] [--out DIR]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

from deltabench.engines.model.description import RobotDescription
from deltabench.engines.registry import estimation_engine, virtual_data_engine
from deltabench.estimation.diagnosis import Diagnosis
from deltabench.estimation.virtual import HIDDEN_EFFECTS, hidden_effect_experiment
from deltabench.files import OUT_ROOT, atomic_write_json

TARGET_S = 30.0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sweep-s", type=float, default=4.0, help="length of each reference-engine file")
    ap.add_argument("--no-sweep", action="store_true")
    ap.add_argument("--out", default=str(OUT_ROOT / "bench-diagnosis"))
    a = ap.parse_args(argv)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    nominal = RobotDescription.paper()
    res: dict[str, Any] = {"target_s": TARGET_S, "speed": {}, "sweep": {}}
    for ids in ([], ["viscous_friction", "payload_mass"], ["time_delay"]):
        meas, _ = hidden_effect_experiment(ids, engine=estimation_engine(), duration=8.0, seed=3).run()
        meas.path = f"{estimation_engine()}_8s_{'_'.join(ids) or 'clean'}.csv"
        t0 = time.perf_counter()
        r = Diagnosis(description=nominal).fit([meas])
        wall = time.perf_counter() - t0
        res["speed"]["+".join(ids) or "clean"] = {"wall_s": wall, "found": [e["id"] for e in r.effects],
                                                   "gap": r.gap}
        print(f"8 s file, hidden {ids or 'nothing'}: {wall:.2f} s, found {[e['id'] for e in r.effects]}", flush=True)
    if not a.no_sweep:
        for eff in sorted(HIDDEN_EFFECTS):
            t0 = time.perf_counter()
            meas, _ = hidden_effect_experiment([eff], engine=virtual_data_engine(), duration=a.sweep_s, seed=5).run()
            meas.path = f"{virtual_data_engine()}_{a.sweep_s:g}s_{eff}.csv"
            r = Diagnosis(description=nominal).fit([meas])
            rec = {"found": [(e["id"], e["joints"], e["parameters"]) for e in r.effects],
                   "true": HIDDEN_EFFECTS[eff], "gap": r.gap, "wall_s": time.perf_counter() - t0}
            res["sweep"][eff] = rec
            print(eff, json.dumps(rec["found"]), f"gap {r.gap['before']:.4g} -> {r.gap['after']:.4g} "
                  f"(floor {r.gap['noise_floor']:.4g})", flush=True)
    atomic_write_json(out / "bench_diagnosis.json", res, "bench")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
