"""The application layer: the `deltabench` command line (parser.py, one module per verb in
verbs/) and the main job `deltabench run` (pipeline.py, one module per stage in stages/).

Nothing below this layer imports it: the engines, estimators, reports and benchmarks are
libraries; this package turns them into commands, files and exit codes.
"""
