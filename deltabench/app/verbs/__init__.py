"""One module per verb of the command line, in the order `deltabench --help` lists them.

Each module has ``add_parser(sub)`` (its sub-parser: options, help, description; it sets
``func``) and ``run(args) -> int`` (the exit code). A new verb is a module here and a line
in ``VERBS``."""

from . import (
    bench,
    cad,
    campaign,
    compare,
    diagnose,
    estimate,
    excite,
    experiment,
    export,
    import_bag,
    info,
    monitor,
    run,
    scaling,
    schema,
    simulate,
    validate,
    virtual_fleet,
)

VERBS = (run, simulate, compare, export, cad, excite, experiment, import_bag, estimate, validate, diagnose, campaign,
         virtual_fleet, monitor, bench, scaling, info, schema)
