"""`deltabench info`: the robot description, the engines and (asked) the base parameters."""

from __future__ import annotations

from ..inputs import description
from ..options import add_description


def add_parser(sub) -> None:
    i = sub.add_parser("info", help="print the robot description and the engines",
                       description="Print the robot description, the home angle and the engines.")
    add_description(i)
    i.add_argument("--base-parameters", action="store_true",
                   help="also print the base parameters: the combinations of standard parameters the motor "
                        "torques depend on (what any estimation can determine)")
    i.set_defaults(func=run)


def _print_base_parameters(desc) -> None:
    from deltabench.engines.model import base_parameters as bp

    b = bp.for_description(desc)
    print(f"{b.count} base parameters of the closed chain (pivoted QR of the regressor over {b.samples} random "
          f"workspace samples, tolerance {b.tolerance:g}; QR diagonal gap {b.r_diagonal[b.count - 1]:.2e} -> "
          f"{b.r_diagonal[b.count]:.2e}):")
    for k in range(b.count):
        terms = [("-" if c < 0 else "+", n if abs(abs(c) - 1) < 1e-9 else f"{abs(c):.6g} {n}")
                 for n, c in b.combination(k).items()]
        comb = " ".join(f"{s} {t}" for s, t in terms).removeprefix("+ ")
        print(f"  {k + 1:2d}. {b.names[k]} [{b.units()[k]}] = {comb}")
    print(f"not in the torques at all: {', '.join(n for n in b.unidentifiable if n in desc.own([n]))}")
    if not desc.geometry.rods:  # against the same robot with rods
        from dataclasses import replace

        with_rods = bp.compute(geometry=replace(desc.geometry, rods=True), gravity=desc.gravity_vector()).count
        print(f"{b.count}, not {with_rods}: {bp.RODLESS_COUNT}")


def run(args) -> int:
    from deltabench.engines.model import kinematics
    from deltabench.engines.registry import available

    desc = description(args)
    print(f"robot: {desc.name} ({desc.source})")
    print(f"geometry: {desc.geometry.to_dict()}")
    print(f"home motor angle: {kinematics.home_angles(desc.geometry)[0] * 180 / 3.141592653589793:.6f} deg")
    for k, b in desc.bodies.items():
        com = ", ".join(f"{c:+.4f}" for c in b.com)
        diag = ", ".join(f"{b.inertia[i][i]:.4e}" for i in range(3))
        print(f"{k:9s} m {b.mass:8.4f} kg  com [{com}] m  I_com diag [{diag}] kg m^2")
    print(f"engines: {', '.join(available())}")
    if args.base_parameters:
        _print_base_parameters(desc)
    return 0
