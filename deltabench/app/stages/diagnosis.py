"""Stage `diagnosis`: hidden viscous friction and a payload, named against the nominal
description and against a baseline estimated on a clean run of the same robot."""

from __future__ import annotations

from deltabench.engines.model.description import RobotDescription
from deltabench.engines.registry import data_engine
from deltabench.reports.report import Section


def _hidden(nominal):
    """Hidden from the workflow: viscous friction on all joints and a payload, the D3S-800's
    sizes, another robot's scaled to it (estimation.virtual.scaled_effect)."""
    from deltabench.estimation.virtual import scaled_effect

    return (scaled_effect(nominal, "viscous_friction", {"b1": 2.0, "b2": 2.2, "b3": 1.8}),
            scaled_effect(nominal, "payload_mass", {"m_payload": 0.3}))


def _diagnoses(ctx, hidden, nominal, engine, dur, out):
    """The two diagnoses of the hidden-effect data: against the nominal, against a baseline."""
    from deltabench.estimation.diagnosis import diagnose
    from deltabench.estimation.excitation import random_motion
    from deltabench.estimation.idim import IDIM
    from deltabench.estimation.virtual import LINK_MASSES_TABLE3, VirtualExperiment, table3_masses

    # the D3S-800 with the paper's estimated link masses; another robot as its description says
    # (Table 3's ratios, a lighter forearm, offset its payload's platform-end mass to within the
    # noise of the quick job's 1 s on the compact delta)
    d3s800 = nominal.is_d3s800
    robot = nominal.with_params(table3_masses(nominal, tuple(LINK_MASSES_TABLE3))) if d3s800 else nominal

    def experiment(truth, seed, name):
        exp = VirtualExperiment(truth, motion=random_motion(seed + 11, geometry=nominal.geometry),
                                duration=dur, engine=engine, seed=seed, name=name)
        with ctx.progress.task(f"virtual data '{name}' on {engine} ({dur:g} s)") as cb:
            return exp.write(out, progress=cb)["measurement"]

    hidden_meas = experiment(robot.with_effects(*hidden), ctx.seed, "hidden_effects")
    clean_meas = experiment(robot, ctx.seed + 1, "clean_baseline_run")
    with ctx.progress.task("diagnosis against the nominal description") as cb:
        cad = diagnose([hidden_meas], nominal, progress=cb,
                       nominal={"kind": "file", "source": nominal.source}).to_json()
    baseline = IDIM(description=nominal).fit([clean_meas])
    with ctx.progress.task("diagnosis against a baseline estimated on a clean run") as cb:
        base = diagnose([hidden_meas], baseline.model(), progress=cb, rigid="held",
                        nominal={"kind": "baseline", "source": clean_meas.path}).to_json()
    return cad, base


def _text(engine, dur, hidden, ok_cad, ok_base, found_cad, found_base, platform_change, nominal) -> list[str]:
    b_hidden = ", ".join(f"{v:g}" for v in hidden[0].parameters.values())
    d3s800 = nominal.is_d3s800
    return [f"Virtual data from the {engine} engine ({dur:g} s, PD drive, quantised encoder, torque noise) of a robot "
            + ("with the paper's estimated masses" if d3s800 else f"as {nominal.name}'s description says")
            + f", hidden viscous friction ({b_hidden} N m s/rad) and a "
            f"{hidden[1].parameters['m_payload']:g} kg payload"
            + ("." if d3s800 else " (each sized to move this robot's torques as the D3S-800's move its own)."),
            "Against the nominal description " + ("(Table 2)" if d3s800 else f"({nominal.name}'s)")
            + " the rigid-body base parameters are re-identified first: the "
            "friction is named as an effect; the payload cannot be told from the platform-end mass, so it shows as "
            "that rigid-body change with payload_mass in 'could also be' "
            + ("(as found)." if ok_cad else f"(FOUND: effects {sorted(found_cad)}, payload-like change "
                                            f"{'yes' if platform_change else 'no'})."),
            "Against a baseline estimated (IDIM, base parameters) on a clean run of the same robot, the rigid body is "
            "held and both are named with their size "
            + ("(as found)." if ok_base else f"(FOUND: {sorted(found_base)})."),
            ]


def run(ctx):
    from deltabench.reports import diagnosis_plots

    # the D3S-800's nominal model is Table 2; another robot's is its own description
    nominal = RobotDescription.paper() if ctx.description.is_d3s800 else ctx.description
    hidden = _hidden(nominal)
    engine = data_engine(ctx.engines)
    # the quick job's 1 s names the D3S-800's hidden effects; a smaller robot's torques, against
    # the same sensors, need the full job's 2 s
    dur = 1.0 if ctx.quick and nominal.is_d3s800 else 2.0
    out = ctx.out / "diagnosis"
    cad, base = _diagnoses(ctx, hidden, nominal, engine, dur, out)
    secs = []
    for res, sub, title in ((cad, "against_nominal", "Diagnosis against the nominal description"),
                            (base, "against_baseline", "Diagnosis against a baseline of this robot")):
        (out / sub).mkdir(parents=True, exist_ok=True)
        secs.append(diagnosis_plots.section(res, diagnosis_plots.figures(res, out / sub), title))
    found_cad = {e["id"] for e in cad["effects"]}
    found_base = {e["id"] for e in base["effects"]}
    platform_change = [c for c in cad["rigid_body_changes"] if "payload_mass" in c["could_also_be"]]
    ok_cad = found_cad == {"viscous_friction"} and bool(platform_change)
    ok_base = found_base == {e.id for e in hidden}
    text = _text(engine, dur, hidden, ok_cad, ok_base, found_cad, found_base, platform_change, nominal)
    sec = Section("Diagnosis: hidden effects, against the nominal model and against a baseline", text,
                  [t for s_ in secs for t in s_.tables], [f for s_ in secs for f in s_.figures],
                  status="ok" if ok_cad and ok_base else "failed")
    sec.text += [f"{s_.title}: {p}" for s_ in secs for p in s_.text[:3]]
    return sec, {"against_nominal": cad, "against_baseline": base, "hidden": [e.to_dict() for e in hidden],
                 "wall_time_s": cad["wall_time_s"] + base["wall_time_s"]}


def headline(res) -> str:
    a = sorted(e["id"] for e in res["against_nominal"]["effects"])
    b = sorted(e["id"] for e in res["against_baseline"]["effects"])
    g = res["against_baseline"]["gap"]
    return (f"against the nominal: effects {a}, "
            f"rigid-body changes {len(res['against_nominal']['rigid_body_changes'])}; "
            f"against a baseline: {b}, gap {g['before']:.3g} -> {g['after']:.3g} N m "
            f"(floor {g['noise_floor']:.3g})")
